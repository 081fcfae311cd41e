"""The push-recovery map: pushes of several sizes at several times across one gait cycle.

Every cell of the map is a full closed-loop run of a base scenario (plant + controller, as
:func:`~biped_codegen.scenarios.run_scenario`) with one extra :class:`~biped_codegen.
disturbances.Push` that only jumps the torso rate: theta3-dot += magnitude (rad/s, positive =
clockwise = the torso pitches forward), theta3 itself unchanged (``dtheta3_deg = 0``). The
runs go in parallel on the project's runner (:mod:`biped_codegen.parallel`: a local Dask
cluster, one process per core, or a cluster by address); a run that raises is recorded with
its error and the others go on.

The gait cycle is taken from a reference run of the base scenario without the push; see
:func:`gait_cycle` for the rule. Units are SI (s, m, rad, rad/s) throughout.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import numbers
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biped_codegen.outputs import json_clean, write_atomic

#: Default push magnitudes, jumps of theta3-dot in rad/s.
DEFAULT_MAGNITUDES: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
#: Default number of push times across the gait cycle.
DEFAULT_PHASES = 8

#: Columns of sweep.csv and of the records (in this order).
CSV_COLUMNS = (
    "phase", "t_push_s", "t_push_applied_s", "push_in", "magnitude_rad_s", "fell",
    "fall_time_s", "fall_reason", "distance_m", "push_step_length_m", "ref_step_length_m",
    "step_change_pct", "step_change_vs_ref_pct", "ended_at_rest", "end_reason", "steps",
    "wall_s", "error", "worker",
)

_CYCLE_RULE = (
    "touchdowns k and k+2 of the reference run (no push), k >= 2 (the first step from standing "
    "is skipped), with both inside its steady window (from the second touchdown until the "
    "speed factor alpha first drops below 0.95, i.e. before the stop); of the k that qualify "
    "the middle one (the earlier of two). Push times t = t_start + phase * T_cycle, t_start "
    "= the first control instant at or after touchdown k, T_cycle = t(k+2) - t(k)."
)


class SweepError(ValueError):
    """A bad sweep argument, or a base scenario whose reference walk has no steady cycle."""


class SweepRunError(RuntimeError):
    """One run of the sweep raised; the message names its parameters (cause chained)."""


# -- gait cycle ------------------------------------------------------------------------------


@dataclass(frozen=True)
class GaitCycle:
    """One gait cycle of the reference run: touchdown ``k`` (1-based) to ``k + 2``."""

    k: int
    t_touchdown_s: float  # touchdown k, s
    t_start_s: float  # first control instant at or after touchdown k, s
    period_s: float  # T_cycle = t(k+2) - t(k), s
    t_end_s: float  # t_start + T_cycle, s

    def time_at(self, phase: float) -> float:
        """Push time (s) at ``phase`` in [0, 1) of the cycle."""
        return self.t_start_s + phase * self.period_s

    def phase_of(self, t: float) -> float:
        """Phase (fraction of the cycle) of time ``t`` (s), measured from ``t_start``."""
        return (t - self.t_start_s) / self.period_s


def gait_cycle(reference: Mapping[str, Any], dt: float, base: str = "base") -> GaitCycle:
    """The gait cycle of a reference run's summary (``dt``: control interval, s).

    Rule: touchdowns k and k+2 (1-based, rear-touchdowns not counted), k >= 2 so the first
    step from standing is skipped, both inside the summary's ``steady_window_s`` (second
    touchdown until alpha < 0.95, before the stop); of the qualifying k the middle one (the
    earlier of two). Raises :class:`SweepError` if the reference fell or has too few steps.
    """
    tds = [float(e["t"]) for e in reference.get("events", []) if e["kind"] == "touchdown"]
    if reference.get("fell"):
        raise SweepError(
            f"base {base!r}: the reference run (no push) fell at t = "
            f"{reference.get('fall_time_s'):.2f} s after {len(tds)} steps; no gait cycle")
    window = reference.get("steady_window_s")
    ks = []
    if window:
        lo, hi = window[0] - 1e-9, window[1] + 1e-9
        ks = [k for k in range(2, len(tds) - 1) if lo <= tds[k - 1] and tds[k + 1] <= hi]
    if not ks:
        raise SweepError(
            f"base {base!r}: the reference run (no push) has {len(tds)} steps (touchdowns at "
            f"{', '.join(f'{t:.2f}' for t in tds) or 'none'} s, steady window "
            f"{window} s); a gait cycle needs touchdowns k and k+2 in the steady walk, k >= 2")
    k = ks[(len(ks) - 1) // 2]
    t_k, t_k2 = tds[k - 1], tds[k + 1]
    t_start = dt * math.ceil(t_k / dt - 1e-9)
    period = t_k2 - t_k
    return GaitCycle(k, t_k, t_start, period, t_start + period)


# -- one run ---------------------------------------------------------------------------------


def first_touchdown_after(events: Iterable[Mapping[str, Any]],
                          t: float) -> Mapping[str, Any] | None:
    """The first (forward) touchdown event after time ``t`` (s), or None. Its ``step`` is the
    step's index, its ``step_length`` the step (m)."""
    for e in events:
        if e["kind"] == "touchdown" and e["t"] > t:
            return e
    return None


def _first_step_after(events: Iterable[Mapping[str, Any]], t: float) -> float | None:
    """Step length (m) of the first touchdown after time ``t`` (s), or None."""
    e = first_touchdown_after(events, t)
    return None if e is None else float(e["step_length"])


def _support_at(events: Sequence[Mapping[str, Any]], t: float) -> str:
    """'DSP' or 'SSP' at time ``t`` (s): after a touchdown until the next lift-off, DSP."""
    before = [e for e in events if e["t"] <= t and e["kind"] in ("touchdown", "lift-off")]
    return "DSP" if before and before[-1]["kind"] == "touchdown" else "SSP"


def pct_change(value: float | None, ref: float | None) -> float | None:
    """100 (value - ref) / ref (%), or None when either is None or ref is 0."""
    if value is None or ref is None or ref == 0:
        return None
    return 100.0 * (value - ref) / ref


def _record(summary: Mapping[str, Any], reference: Mapping[str, Any], phase: float,
            t_push: float, magnitude: float, dt: float, mean_steady: float) -> dict[str, Any]:
    """One row of the map from a pushed run's summary."""
    events = summary["events"]
    ours = [e for e in events if e["kind"] == "push"
            and t_push - dt - 1e-9 < e["t"] <= t_push + 1e-9
            and abs(e["delta_dtheta"][2] - magnitude) < 1e-12]
    if not ours:
        raise SweepRunError(f"push {magnitude:g} rad/s at t = {t_push:.3f} s was never applied "
                            f"(the run ended at {summary['duration_s']:.2f} s)")
    applied = float(ours[-1]["t"])
    if summary.get("push_time_s") is not None and abs(summary["push_time_s"] - applied) < 1e-9:
        step = summary.get("push_step_length_m")  # the runner's figure, when the push is ours
        push_in = summary.get("push_phase")
    else:  # the base has a push of its own before ours
        step = _first_step_after(events, applied)
        push_in = _support_at(events, applied)
    ref_step = _first_step_after(reference["events"], applied)
    return {
        "phase": phase,
        "t_push_s": t_push,
        "t_push_applied_s": applied,
        "push_in": push_in,
        "magnitude_rad_s": magnitude,
        "fell": bool(summary["fell"]),
        "fall_time_s": summary.get("fall_time_s"),
        "fall_reason": summary.get("fall_reason"),
        "distance_m": summary["distance_m"],
        "push_step_length_m": step,
        "ref_step_length_m": ref_step,
        "step_change_pct": pct_change(step, mean_steady),
        "step_change_vs_ref_pct": pct_change(step, ref_step),
        "ended_at_rest": bool(summary["ended_at_rest"]),
        "end_reason": summary["end_reason"],
        "steps": summary["steps"],
        "wall_s": summary["wall_s"],
        "error": None,
        "worker": None,
        "touchdowns_s": [e["t"] for e in events if e["kind"] == "touchdown"],
    }


def _failed_record(phase: float, t_push: float, magnitude: float, error: str,
                   worker: str | None) -> dict[str, Any]:
    """The row of a run that raised (or whose push was never applied): the error, no result."""
    row: dict[str, Any] = dict.fromkeys(CSV_COLUMNS)
    row.update(phase=phase, t_push_s=t_push, magnitude_rad_s=magnitude, error=error,
               worker=worker, touchdowns_s=[])
    return row


# -- result ----------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """A finished sweep: the reference run, its gait cycle and one record per pushed run.

    ``records`` are dicts with the keys of :data:`CSV_COLUMNS` (plus ``touchdowns_s``), sorted
    by phase, then magnitude; a run that raised has its ``error`` and None results.
    ``worker`` is the address of the worker that ran it. ``step_change_pct`` is the step
    closed by the first touchdown after the push relative to the reference's mean steady step
    (%); ``step_change_vs_ref_pct`` relative to the same step of the reference run.
    """

    base: str
    cycle: GaitCycle
    reference: dict[str, Any]  # summary of the reference run (no push)
    magnitudes: tuple[float, ...]  # rad/s
    phases: tuple[float, ...]  # fractions of the cycle
    records: list[dict[str, Any]]
    workers: int
    wall_s: float  # whole sweep, reference included, s
    dt: float  # control interval, s

    @property
    def mean_steady_step_m(self) -> float:
        """Mean steady step length of the reference run, m."""
        return float(np.mean(self.reference["steady_step_lengths_m"]))

    def largest_survived_by_phase(self) -> dict[float, float | None]:
        """Phase -> the largest magnitude (rad/s) whose run did not fall (None: all fell or
        raised)."""
        out: dict[float, float | None] = {}
        for ph in self.phases:
            ok = [r["magnitude_rad_s"] for r in self.records
                  if r["phase"] == ph and r["fell"] is False]
            out[ph] = max(ok) if ok else None
        return out

    def record(self, phase: float, magnitude: float) -> dict[str, Any]:
        """The record of one cell."""
        for r in self.records:
            if r["phase"] == phase and r["magnitude_rad_s"] == magnitude:
                return r
        raise KeyError((phase, magnitude))

    def to_json(self) -> dict[str, Any]:
        """Plain data of sweep.json."""
        ref = self.reference
        c = self.cycle
        tds = [e for e in ref["events"] if e["kind"] == "touchdown"]
        return {
            "base": self.base,
            "push": {"type": "Push", "dtheta3_deg": 0.0,
                     "ddtheta3": "magnitude (rad/s, jump of theta3-dot only)"},
            "magnitudes_rad_s": list(self.magnitudes),
            "phases": list(self.phases),
            "gait_cycle": {
                "rule": _CYCLE_RULE,
                "k": c.k,
                "touchdown_k_s": c.t_touchdown_s,
                "touchdown_k_plus_2_s": c.t_touchdown_s + c.period_s,
                "t_start_s": c.t_start_s,
                "t_end_s": c.t_end_s,
                "period_s": c.period_s,
                "events_in_cycle": [
                    {"t": e["t"], "kind": e["kind"], "phase": c.phase_of(e["t"])}
                    for e in ref["events"]
                    if e["kind"] in ("touchdown", "lift-off")
                    and c.t_touchdown_s - 1e-9 <= e["t"] <= c.t_touchdown_s + c.period_s + 1e-9
                ],
            },
            "reference": {
                "fell": ref["fell"],
                "distance_m": ref["distance_m"],
                "ended_at_rest": ref["ended_at_rest"],
                "duration_s": ref["duration_s"],
                "touchdowns_s": [e["t"] for e in tds],
                "step_lengths_m": ref["step_lengths_m"],
                "steady_window_s": ref["steady_window_s"],
                "steady_step_lengths_m": ref["steady_step_lengths_m"],
                "mean_steady_step_length_m": self.mean_steady_step_m,
            },
            "runs": self.records,
            "largest_survived_by_phase": [
                {"phase": ph, "t_push_s": c.time_at(ph), "largest_survived_rad_s": m}
                for ph, m in self.largest_survived_by_phase().items()
            ],
            "workers": self.workers,
            "wall_s": self.wall_s,
        }

    def save(self, folder: str | Path) -> list[Path]:
        """Write sweep.csv, sweep.json and push_map.png into ``folder`` (each atomically)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        text = io.StringIO()
        w = csv.writer(text)
        w.writerow(CSV_COLUMNS)
        for r in self.records:
            w.writerow(["" if r[k] is None else r[k] for k in CSV_COLUMNS])
        write_atomic(folder / "sweep.csv", text.getvalue().encode())
        write_atomic(folder / "sweep.json",
                     (json.dumps(json_clean(self.to_json()), indent=1) + "\n").encode())
        from biped_codegen.plots import save_figure

        png = save_figure(push_map_figure(self), folder / "push_map.png")
        return [folder / "sweep.csv", folder / "sweep.json", png]

    def table(self) -> str:
        """The markdown table and the largest push survived at each phase."""
        return sweep_table(self)


# -- text and figure -------------------------------------------------------------------------


def _f(value: Any, spec: str) -> str:
    return "-" if value is None else f"{value:{spec}}"


def largest_survived_text(result: SweepResult) -> str:
    """One line per phase: the largest push survived (and a smaller one that fell, if any)."""
    c = result.cycle
    lines = [f"largest push survived at each phase ({result.base}, cycle touchdown "
             f"{c.k} -> {c.k + 2}, t = {c.t_start_s:.2f} .. {c.t_end_s:.2f} s, "
             f"T = {c.period_s:.3f} s):"]
    for ph, best in result.largest_survived_by_phase().items():
        rows = [r for r in result.records if r["phase"] == ph]
        where = next((r["push_in"] for r in rows if r["push_in"]), "-")
        what = "none (all fell)" if best is None else f"{best:g} rad/s"
        fell_below = [r["magnitude_rad_s"] for r in rows
                      if r["fell"] and best is not None and r["magnitude_rad_s"] < best]
        if fell_below:
            what += f" (but {', '.join(f'{m:g}' for m in fell_below)} rad/s fell)"
        errors = [r["magnitude_rad_s"] for r in rows if r["error"] is not None]
        if errors:
            what += f" ({', '.join(f'{m:g}' for m in errors)} rad/s raised)"
        if best is not None and best == max(result.magnitudes):
            what += " (the largest tried)"
        lines.append(f"  phase {ph:.3f} (t = {c.time_at(ph):.3f} s, {where}): {what}")
    return "\n".join(lines)


def sweep_table(result: SweepResult) -> str:
    """Markdown table of every run, then :func:`largest_survived_text`."""
    head = ("phase", "push at (s)", "in", "push (rad/s)", "result", "distance (m)",
            "push step (m)", "vs mean steady (%)", "vs same step unpushed (%)", "end")
    rows = []
    for r in result.records:
        if r["error"] is not None:
            res = f"error: {r['error']}"[:60]
        else:
            res = f"fell at {r['fall_time_s']:.2f} s" if r["fell"] else "survived"
        rows.append((f"{r['phase']:.3f}", _f(r["t_push_applied_s"], ".2f"),
                     str(r["push_in"] or "-"), f"{r['magnitude_rad_s']:g}", res,
                     _f(r["distance_m"], ".3f"),
                     _f(r["push_step_length_m"], ".3f"), _f(r["step_change_pct"], "+.1f"),
                     _f(r["step_change_vs_ref_pct"], "+.1f"),
                     str(r["end_reason"] or "-")))
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
    fmt = "| " + " | ".join(f"{{:<{w}}}" for w in widths) + " |"
    lines = [fmt.format(*head), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    lines += [fmt.format(*row) for row in rows]
    ref = result.reference
    lines += ["", f"reference ({result.base}, no push): distance {ref['distance_m']:.3f} m, "
              f"{ref['steps']} steps, mean steady step {result.mean_steady_step_m:.3f} m, "
              f"{'ended at rest' if ref['ended_at_rest'] else ref['end_reason']}", "",
              largest_survived_text(result)]
    return "\n".join(lines)


def push_map_figure(result: SweepResult):
    """The map (matplotlib Figure, Agg): x phase in the cycle, y push magnitude (rad/s),
    green survived / red fell / grey raised, each cell annotated with the step-length change
    in % of the reference's mean steady step (or "fell", "error")."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    phases = np.asarray(result.phases)
    mags = list(result.magnitudes)
    d = 1.0 / len(phases)
    fell = np.full((len(mags), len(phases)), np.nan)
    fig = Figure(figsize=(max(6.0, 1.0 + 0.9 * len(phases)), max(3.5, 1.8 + 0.55 * len(mags))),
                 layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for r in result.records:
        i, j = mags.index(r["magnitude_rad_s"]), int(np.argmin(np.abs(phases - r["phase"])))
        fell[i, j] = 2.0 if r["error"] is not None else (1.0 if r["fell"] else 0.0)
        label = "error" if r["error"] is not None else "fell" if r["fell"] else (
            "-" if r["step_change_pct"] is None else f"{r['step_change_pct']:+.0f} %")
        ax.text(phases[j], i, label, ha="center", va="center", fontsize=8,
                bbox={"fc": "white", "alpha": 0.5, "lw": 0, "pad": 1.5}, zorder=3)
    cmap = ListedColormap(["#a6dba0", "#f4a582", "#bdbdbd"])  # survived, fell, raised
    x_edges = np.append(phases - d / 2, phases[-1] + d / 2)
    y_edges = np.arange(len(mags) + 1) - 0.5
    ax.pcolormesh(x_edges, y_edges, np.ma.masked_invalid(fell), cmap=cmap, vmin=0, vmax=2,
                  edgecolors="white", linewidth=1.5)
    c = result.cycle
    marks: list[tuple[float, str]] = []  # reference events inside the map, merged if close
    for e in result.to_json()["gait_cycle"]["events_in_cycle"]:
        ph, tag = e["phase"], "TD" if e["kind"] == "touchdown" else "LO"
        if not x_edges[0] < ph < x_edges[-1]:
            continue
        if marks and abs(marks[-1][0] - ph) < 0.01:
            marks[-1] = (marks[-1][0], marks[-1][1] + "+" + tag)
        else:
            marks.append((ph, tag))
    close = [b[0] - a[0] < 0.06 for a, b in zip(marks, marks[1:], strict=False)]
    for i, (ph, tag) in enumerate(marks):
        ax.axvline(ph, color="0.3", ls="-" if tag.startswith("TD") else ":", lw=0.9)
        # two close labels sit left and right of their lines instead of on top of each other
        ha, dx = ("right", -2) if i < len(close) and close[i] else (
            ("left", 2) if i > 0 and close[i - 1] else ("center", 0))
        ax.annotate(tag, (ph, len(mags) - 0.5), xytext=(dx, 1), textcoords="offset points",
                    fontsize=7, va="bottom", ha=ha, color="0.3", annotation_clip=False)
    ax.set_xticks(phases, [f"{p:.3g}" for p in phases])
    ax.set_yticks(range(len(mags)), [f"{m:g}" for m in mags])
    ax.set_xlim(x_edges[0], x_edges[-1])
    ax.set_ylim(-0.5, len(mags) - 0.5)
    ax.set_xlabel(f"push phase in the gait cycle\n(0: touchdown {c.k}, t = {c.t_start_s:.2f} s;"
                  f" 1: touchdown {c.k + 2}; T = {c.period_s:.2f} s)", fontsize=9)
    ax.set_ylabel("push: jump of θ3-dot (rad/s)")
    ax.set_title(f"push-recovery map, {result.base}\n% : next step after the push vs the mean "
                 f"steady step ({result.mean_steady_step_m:.3f} m)", fontsize=9, pad=12)
    handles = [Patch(color=cmap(0), label="survived"), Patch(color=cmap(1), label="fell")]
    if any(r["error"] is not None for r in result.records):
        handles.append(Patch(color=cmap(2), label="raised"))
    ax.legend(handles=handles,
              loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8,
              title="TD touchdown, LO lift-off\n(reference run)", title_fontsize=7)
    return fig


# -- the sweep -------------------------------------------------------------------------------


def _magnitudes(values: Iterable[float]) -> tuple[float, ...]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError) as exc:
        raise SweepError(f"magnitudes: must be numbers (rad/s): {exc}") from None
    if not out:
        raise SweepError("magnitudes: at least one is needed")
    bad = [v for v in out if not (math.isfinite(v) and v > 0)]
    if bad:
        raise SweepError(f"magnitudes: must be finite and > 0 (rad/s), got {bad}")
    return tuple(sorted(set(out)))


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise SweepError(f"{name}: must be an integer >= 1, got {value!r}")
    return int(value)


def _base_scenario(base: str | Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    from biped_codegen.scenarios import SCENARIOS

    if isinstance(base, str):
        if base not in SCENARIOS:
            raise SweepError(f"base: unknown scenario {base!r}; known: {', '.join(SCENARIOS)}")
        return base, copy.deepcopy(SCENARIOS[base])
    if isinstance(base, Mapping):
        data = copy.deepcopy(dict(base))
        return str(data.pop("name", "custom")), data
    raise SweepError(f"base: a scenario name or dict, got {type(base).__name__}")


def push_sweep(
    base: str | Mapping[str, Any] = "nominal",
    magnitudes: Iterable[float] = DEFAULT_MAGNITUDES,
    phases: int = DEFAULT_PHASES,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    scheduler: str | None = None,
    journal: Path | None = None,
) -> SweepResult:
    """Run the push-recovery map of ``base`` (a name in SCENARIOS or a scenario dict).

    First the base without a push (the reference, in this process) gives the gait cycle
    (:func:`gait_cycle`); then every ``magnitudes`` (theta3-dot jumps, rad/s, > 0) x
    ``phases`` (push times t = t_start + phase T_cycle, phase in linspace(0, 1, phases,
    endpoint=False)) runs in closed loop on the parallel runner: a local cluster of
    ``workers`` processes (default: all cores), or the cluster at ``scheduler``
    (:mod:`biped_codegen.parallel`). ``progress`` receives text lines (a bar as runs
    complete). Raises :class:`SweepError` (a ValueError) on bad arguments or a base without a
    steady cycle, :class:`~biped_codegen.parallel.ClusterError` when the cluster cannot run;
    a run that raises becomes a record with its ``error``. ``journal`` keeps each pushed run's
    outcome and resumes an interrupted sweep (see :func:`~biped_codegen.parallel.run_jobs`;
    the reference runs again, and gives the same push times).
    """
    from biped_codegen.parallel import BackgroundClient
    from biped_codegen.scenarios import get_scenario

    name, data = _base_scenario(base)
    mags = _magnitudes(magnitudes)
    n_phases = _positive_int(phases, "phases")
    n_workers = _positive_int(workers if workers is not None else (os.cpu_count() or 1),
                              "workers")
    get_scenario({**data, "name": name})  # ScenarioError (a ValueError) if invalid
    # the cluster starts while this process makes the reference run
    with BackgroundClient(scheduler, min(n_workers, len(mags) * n_phases)) as cluster:
        return _sweep(name, data, mags, n_phases, n_workers, scheduler, progress, cluster,
                      journal)


def _sweep(name: str, data: dict[str, Any], mags: tuple[float, ...], n_phases: int,
           n_workers: int, scheduler: str | None, progress: Callable[[str], None] | None,
           cluster: Any, journal: Path | None = None) -> SweepResult:
    """The reference run here, then the pushed runs on ``cluster`` (a BackgroundClient)."""
    from biped_codegen.parallel import run_jobs, run_summary
    from biped_codegen.scenarios import get_scenario, run_scenario

    sc = get_scenario({**data, "name": name})
    dt = sc.plant.dt
    say = progress or (lambda _line: None)
    wall0 = time.perf_counter()
    say(f"push-sweep {name}: reference run (no push) ...")
    reference = run_scenario(sc).summary
    cycle = gait_cycle(reference, dt, name)
    if not reference.get("steady_step_lengths_m"):
        raise SweepError(f"base {name!r}: the reference run has no steady steps")
    mean_steady = float(np.mean(reference["steady_step_lengths_m"]))
    say(f"push-sweep {name}: reference {reference['distance_m']:.3f} m, {reference['steps']} "
        f"steps in {time.perf_counter() - wall0:.1f} s; cycle touchdown {cycle.k} -> "
        f"{cycle.k + 2}, t = {cycle.t_start_s:.3f} .. {cycle.t_end_s:.3f} s")

    phase_values = tuple(float(p) for p in np.linspace(0.0, 1.0, n_phases, endpoint=False))
    jobs = [(ph, cycle.time_at(ph), m) for ph in phase_values for m in mags]
    scenarios = []
    for _ph, t_push, m in jobs:
        run = copy.deepcopy(data)
        run["name"] = f"{name}+push({m:g} rad/s at {t_push:.3f} s)"
        run["disturbances"] = [*run.get("disturbances", []), {
            "type": "Push", "t": t_push, "dtheta3_deg": 0.0, "ddtheta3": m}]
        scenarios.append(run)
    batch = run_jobs(run_summary, scenarios, scheduler=scheduler, workers=n_workers,
                     progress=say, label="runs", client=cluster.client(), journal=journal)
    records: list[dict[str, Any]] = []
    for (ph, t_push, m), out in zip(jobs, batch.outcomes, strict=True):
        if out.ok:
            try:
                rec = _record(out.value, reference, ph, t_push, m, dt, mean_steady)
                rec["worker"] = out.worker
            except SweepRunError as exc:
                rec = _failed_record(ph, t_push, m, f"SweepRunError: {exc}", out.worker)
        else:
            rec = _failed_record(ph, t_push, m, str(out.error), out.worker)
        records.append(rec)
    records.sort(key=lambda r: (r["phase"], r["magnitude_rad_s"]))
    return SweepResult(name, cycle, reference, mags, phase_values, records, batch.workers,
                       time.perf_counter() - wall0, dt)
