"""Monte Carlo robustness: random draws around the paper's case 1, and the survival rate with
its 95 % Wilson interval.

Each draw takes values uniform in ranges (:data:`DEFAULT_RANGES`, or a TOML table) and puts
them into the base scenario's disturbances: the ParameterMismatch scales, the JointFriction
coefficients, the ConstantTorque, and (base ``push``) the Push time and rate jump, the 5 deg
angle jump kept; a base with MeasurementNoise (``noise``) gets a fresh noise seed. A factor
whose disturbance the base does not have is not drawn. Draws are made on the client from
``numpy.random.default_rng(seed)``, one after the other, so the same seed gives the same draws
and the same results whatever the number of workers.

Survival: no fall and |distance - 1.2 m| <= 0.1 m. A run that raised counts in n as not
survived (and not at rest). Units: SI (s, m, N m, rad/s).

Paired (``paired=True``, a base with a Push): each draw also runs without its push (the same
scenario, seed included, minus the Push disturbance; :func:`paired_scenario`), as extra jobs of
the same batch. The step closed by the first touchdown after the push is compared with the step
of the same index of the paired run (:func:`compare_steps`); a draw is "shortened" when that
step is at least 10 % shorter. ``shortened`` is its rate among the surviving draws (95 %
Wilson); a survivor whose step cannot be compared counts as not shortened.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biped_codegen.outputs import json_clean, write_atomic, write_folder_atomic
from biped_codegen.overrides import apply_overrides, for_json, to_toml
from biped_codegen.sweep import first_touchdown_after, pct_change

#: Target distance (m) and the tolerance (m) of survival.
TARGET_DISTANCE_M, DISTANCE_TOL_M = 1.2, 0.1
#: z of a two-sided 95 % interval.
Z95 = 1.959963984540054

#: factor -> (disturbance type, field, unit, default range).
FACTORS: dict[str, tuple[str, str, str, tuple[float, float]]] = {
    "mass_scale": ("ParameterMismatch", "mass_scale", "", (1.3, 1.7)),
    "inertia_scale": ("ParameterMismatch", "inertia_scale", "", (1.3, 1.7)),
    "com_scale": ("ParameterMismatch", "com_scale", "", (1.3, 1.7)),
    "coulomb_nm": ("JointFriction", "k1", "N m", (30.0, 60.0)),
    "viscous_nms": ("JointFriction", "k2", "N m s/rad", (3.0, 9.0)),
    "torque_nm": ("ConstantTorque", "torque", "N m", (15.0, 40.0)),
    "push_time_s": ("Push", "t", "s", (1.5, 3.0)),
    "push_rate_rad_s": ("Push", "ddtheta3", "rad/s", (0.5, 1.5)),
}
DEFAULT_RANGES: dict[str, tuple[float, float]] = {k: v[3] for k, v in FACTORS.items()}
#: The drawn noise seed (top-level ``seed``) of a base with MeasurementNoise.
NOISE_SEED = "noise_seed"

CSV_COLUMNS = ("index", "survived", "fell", "distance_m", "ended_at_rest", "fall_time_s",
               "fall_reason", "error", "worker")
#: Extra columns (and run-entry keys) of a paired report.
PAIRED_COLUMNS = ("push_applied_s", "push_step", "push_step_length_m", "paired_step_length_m",
                  "step_change_pct", "shortened", "paired_fell", "paired_distance_m",
                  "paired_error")
#: A step at least this much shorter (%) than the paired run's is "shortened".
SHORTENED_PCT = 10.0


class MonteCarloError(ValueError):
    """Bad Monte Carlo arguments (n, seed, ranges, base, overrides); the message names them."""


# -- statistics ------------------------------------------------------------------------------


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of ``k`` successes in ``n`` trials (default 95 %)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z / den * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def rate(k: int, n: int) -> dict[str, float | int | None]:
    """{count, n, rate, ci_low, ci_high} (95 % Wilson); None values when n = 0."""
    lo, hi = wilson(k, n)
    return {"count": k, "n": n, "rate": k / n if n else None,
            "ci_low": lo if n else None, "ci_high": hi if n else None}


def survived(entry: Mapping[str, Any]) -> bool:
    """No error, no fall, and the distance within 0.1 m of 1.2 m."""
    d = entry.get("distance_m")
    return (entry.get("error") is None and entry.get("fell") is False and d is not None
            and abs(d - TARGET_DISTANCE_M) <= DISTANCE_TOL_M + 1e-12)


#: Where a run that did not survive ended, by the CoM's distance d travelled (m): at the
#: start |d| < 0.05, walking backward d <= -0.05, on the way to the goal, or at the stop
#: d >= the goal less 0.2 m.
WHERE_START_M, WHERE_STOP_M = 0.05, TARGET_DISTANCE_M - 0.2


def failure_class(entry: Mapping[str, Any]) -> tuple[str, str] | None:
    """(where, how) a run that did not survive ended, None for a survivor: where is "start",
    "backward", "walking" or "stop" (:data:`WHERE_START_M`, :data:`WHERE_STOP_M`; "-" without
    a distance); how is the fall reason without its numbers ("contact slip at the rear
    foot"), "stood outside 1.2 +- 0.1 m" for a run that did not fall, or "raised"."""
    if entry.get("survived"):
        return None
    if entry.get("error") is not None:
        return "-", "raised"
    d = entry.get("distance_m")
    where = ("-" if d is None else "backward" if d <= -WHERE_START_M
             else "start" if abs(d) < WHERE_START_M else "stop" if d >= WHERE_STOP_M
             else "walking")
    if not entry.get("fell"):
        return where, f"stood outside {TARGET_DISTANCE_M:g} +- {DISTANCE_TOL_M:g} m"
    return where, str(entry.get("fall_reason") or "fell").split(" (")[0].strip()


def failure_counts(runs: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The runs that did not survive, counted by :func:`failure_class`, most frequent
    first (ties by where, then how): [{"where", "how", "count"}, ...]."""
    counts: dict[tuple[str, str], int] = {}
    for r in runs:
        c = failure_class(r)
        if c is not None:
            counts[c] = counts.get(c, 0) + 1
    return [{"where": w, "how": h, "count": n}
            for (w, h), n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))]


# -- draws -----------------------------------------------------------------------------------


def read_ranges(path: str | Path) -> dict[str, tuple[float, float]]:
    """Ranges from a TOML file: factor = [low, high], at top level or in a ``[ranges]`` table.
    Raises :class:`MonteCarloError` naming the file and key."""
    from biped_codegen.params import read_toml

    data = read_toml(Path(path), MonteCarloError, "ranges file")
    table = data.get("ranges", data)
    if not isinstance(table, dict):
        raise MonteCarloError(f"{path}: ranges must be a table")
    return check_ranges(table, str(path))


def check_ranges(table: Mapping[str, Any], where: str = "ranges") -> dict[str, tuple[float,
                                                                                      float]]:
    """Validated {factor: (low, high)}: known factors, two finite numbers, low <= high."""
    out = {}
    for key, pair in table.items():
        if key not in FACTORS:
            raise MonteCarloError(f"{where}: {key}: unknown factor (known: "
                                  f"{', '.join(FACTORS)})")
        ok = (isinstance(pair, list | tuple) and len(pair) == 2
              and all(isinstance(v, int | float) and not isinstance(v, bool)
                      and math.isfinite(v) for v in pair))
        if not ok or pair[0] > pair[1]:
            raise MonteCarloError(f"{where}: {key}: expected [low, high] with finite low <= "
                                  f"high, got {pair!r}")
        out[key] = (float(pair[0]), float(pair[1]))
    return out


def _types(scenario: Mapping[str, Any]) -> set[str]:
    return {d.get("type") for d in scenario.get("disturbances", [])}


def factors_for(scenario: Mapping[str, Any], ranges: Mapping[str, tuple[float, float]],
                explicit: Sequence[str] = ()) -> dict[str, tuple[float, float]]:
    """The factors drawn for ``scenario``: those whose disturbance it has, in FACTORS order.
    A factor in ``explicit`` (given by the user) that does not apply raises."""
    have = _types(scenario)
    for key in explicit:
        if FACTORS[key][0] not in have:
            raise MonteCarloError(f"ranges: {key}: the base has no {FACTORS[key][0]} "
                                  f"disturbance to draw it into")
    return {k: ranges[k] for k in FACTORS if k in ranges and FACTORS[k][0] in have}


def draw(seed: int, n: int, factors: Mapping[str, tuple[float, float]],
         noise_seed: bool = False) -> list[dict[str, float | int]]:
    """``n`` draws, each {factor: value} uniform in its range (in FACTORS order), plus
    ``noise_seed`` (an integer) when asked; from ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    order = [k for k in FACTORS if k in factors]
    out: list[dict[str, float | int]] = []
    for _ in range(n):
        d: dict[str, float | int] = {k: float(rng.uniform(*factors[k])) for k in order}
        if noise_seed:
            d[NOISE_SEED] = int(rng.integers(0, 2**31 - 1))
        out.append(d)
    return out


def scenario_for(base: Mapping[str, Any], values: Mapping[str, float | int]) -> dict[str, Any]:
    """The base scenario dict with one draw's values put into its disturbances."""
    import copy

    sc = copy.deepcopy(dict(base))
    for d in sc.get("disturbances", []):
        for key, v in values.items():
            if key in FACTORS and FACTORS[key][0] == d.get("type"):
                d[FACTORS[key][1]] = v
    if NOISE_SEED in values:
        sc["seed"] = int(values[NOISE_SEED])
    return sc


def paired_scenario(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """``scenario`` without its Push disturbance(s): the same draw, disturbances and seed."""
    import copy

    sc = copy.deepcopy(dict(scenario))
    sc["disturbances"] = [d for d in sc.get("disturbances", []) if d.get("type") != "Push"]
    return sc


# -- the paired comparison -------------------------------------------------------------------


def compare_steps(pushed: Mapping[str, Any] | None,
                  paired: Mapping[str, Any] | None) -> dict[str, Any]:
    """The step closed by the first touchdown after the first push of ``pushed`` (a run
    summary) against the step of the same index in ``paired`` (the unpushed run's summary):
    the PAIRED_COLUMNS from push_applied_s (the push event's time) to shortened; None where a
    figure is missing (no push, no touchdown after it, the paired run never took that step,
    or a run raised)."""
    out: dict[str, Any] = dict.fromkeys(PAIRED_COLUMNS[:6])
    events = (pushed or {}).get("events") or []
    pushes = [e for e in events if e["kind"] == "push"]
    if not pushes:
        return out
    out["push_applied_s"] = float(pushes[0]["t"])
    td = first_touchdown_after(events, out["push_applied_s"])
    if td is None:
        return out
    out["push_step"] = int(td["step"])
    out["push_step_length_m"] = float(td["step_length"])
    same = [e for e in (paired or {}).get("events") or []
            if e["kind"] == "touchdown" and int(e["step"]) == out["push_step"]]
    if same:
        out["paired_step_length_m"] = float(same[0]["step_length"])
        out["step_change_pct"] = pct_change(out["push_step_length_m"],
                                            out["paired_step_length_m"])
    if out["step_change_pct"] is not None:
        out["shortened"] = bool(out["step_change_pct"] <= -SHORTENED_PCT + 1e-9)
    return out


def shortened_rate(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Rate of "shortened >= 10 %" among the surviving ``runs`` (95 % Wilson), with
    ``compared``: how many survivors had both steps (the others count as not shortened)."""
    alive = [r for r in runs if r["survived"]]
    out = rate(sum(r.get("shortened") is True for r in alive), len(alive))
    out["compared"] = sum(r.get("step_change_pct") is not None for r in alive)
    out["threshold_pct"] = -SHORTENED_PCT
    return out


# -- the report ------------------------------------------------------------------------------


def _entry(i: int, values: Mapping[str, Any], scenario: Mapping[str, Any], summary: Any,
           error: str | None, worker: str | None) -> dict[str, Any]:
    s = summary or {}
    e = {"index": i, "draw": dict(values), "scenario": scenario,
         "fell": s.get("fell") if error is None else None,
         "distance_m": s.get("distance_m"),
         "ended_at_rest": bool(s.get("ended_at_rest")) if error is None else False,
         "fall_time_s": s.get("fall_time_s"), "fall_reason": s.get("fall_reason"),
         "error": error, "worker": worker}
    e["survived"] = survived(e)
    return e


@dataclass
class MonteCarloResult:
    """A finished Monte Carlo report (see :meth:`to_json` for the fields)."""

    base: str
    n: int
    seed: int
    ranges: dict[str, tuple[float, float]]  # the factors drawn
    overrides: dict[str, Any]  # --set, dotted keys
    runs: list[dict[str, Any]]
    scheduler: str | None  # address, None for a local cluster
    workers: int
    wall_s: float
    paired: bool = False  # each draw also run without its push

    @property
    def factors(self) -> list[str]:
        """Names of the drawn values (ranges, then the noise seed if drawn)."""
        return list(self.runs[0]["draw"]) if self.runs else list(self.ranges)

    def survival(self) -> dict[str, Any]:
        """Survival count, rate and 95 % Wilson interval over n."""
        return rate(sum(r["survived"] for r in self.runs), self.n)

    def at_rest(self) -> dict[str, Any]:
        """Ended-at-rest count, rate and 95 % Wilson interval over n."""
        return rate(sum(bool(r["ended_at_rest"]) for r in self.runs), self.n)

    def shortened(self) -> dict[str, Any] | None:
        """Shortened-step rate among survivors (:func:`shortened_rate`); None if not paired."""
        return shortened_rate(self.runs) if self.paired else None

    @property
    def columns(self) -> tuple[str, ...]:
        """Outcome columns of the CSV (after index and the draw)."""
        return (*CSV_COLUMNS[1:], *(PAIRED_COLUMNS if self.paired else ()))

    def to_json(self) -> dict[str, Any]:
        """Plain data of montecarlo.json."""
        return {
            "base": self.base, "n": self.n, "seed": self.seed,
            "scheduler": self.scheduler or "local", "workers": self.workers,
            "ranges": {k: list(v) for k, v in self.ranges.items()},
            "units": {k: FACTORS[k][2] for k in self.ranges},
            "overrides": for_json(self.overrides),
            "survival_rule": f"no fall and |distance - {TARGET_DISTANCE_M} m| <= "
                             f"{DISTANCE_TOL_M} m; a run that raised is not survived",
            "survival": self.survival(), "at_rest": self.at_rest(),
            "paired": self.paired,
            **({"shortened_rule": f"the step closed by the first touchdown after the push is "
                                  f">= {SHORTENED_PCT:g} % shorter than the step of the same "
                                  f"index of the paired run (same draw, no push); among "
                                  f"survivors, a step not compared counts as not shortened",
                "shortened": self.shortened(),
                "paired_errors": sum(r.get("paired_error") is not None for r in self.runs)}
               if self.paired else {}),
            "errors": sum(r["error"] is not None for r in self.runs),
            "failures_rule": f"where by the distance d travelled: start |d| < "
                             f"{WHERE_START_M:g} m, backward d <= -{WHERE_START_M:g} m, stop "
                             f"d >= {WHERE_STOP_M:g} m, else walking; how by the fall reason",
            "failures": failure_counts(self.runs),
            "wall_s": self.wall_s,
            "runs": [{**r, "scenario": for_json(r["scenario"]),
                      **({"paired_scenario": for_json(r["paired_scenario"])}
                         if "paired_scenario" in r else {})} for r in self.runs],
        }

    def table(self) -> str:
        """Rates with their intervals, and the failures."""
        def line(name: str, r: Mapping[str, Any]) -> str:
            if not r["n"]:
                return f"  {name}: no runs"
            return (f"  {name}: {r['count']}/{r['n']} = {100 * r['rate']:.0f} % "
                    f"(95 % Wilson {100 * r['ci_low']:.0f}-{100 * r['ci_high']:.0f} %)")
        out = [f"montecarlo {self.base}: n {self.n}, seed {self.seed}, "
               f"factors {', '.join(self.factors) or '-'}",
               line("survival", self.survival()), line("at rest", self.at_rest())]
        short = self.shortened()
        if short is not None:
            out.append(line(f"shortened >= {SHORTENED_PCT:g} % (of survivors)", short)
                       + f", {short['compared']} compared")
        fails = failure_counts(self.runs)
        if fails:
            shown = ", ".join(f"{f['where']}: {f['how']} {f['count']}" for f in fails[:6])
            more = sum(f["count"] for f in fails[6:])
            out.append(f"  not survived: {shown}" + (f", other {more}" if more else ""))
        errs = [r for r in self.runs if r["error"] is not None]
        if errs:
            out.append(f"  {len(errs)} runs raised, e.g. run {errs[0]['index']} on "
                       f"{errs[0]['worker']}: {errs[0]['error']}")
        return "\n".join(out)

    def csv_text(self) -> str:
        """montecarlo.csv: one row per draw (index, drawn values, outcome)."""
        text = io.StringIO()
        w = csv.writer(text)
        head = ["index", *self.factors, *self.columns]
        w.writerow(head)
        for r in self.runs:
            row = {**r, **r["draw"]}
            w.writerow(["" if row.get(k) is None else row[k] for k in head])
        return text.getvalue()

    def save(self, folder: str | Path) -> list[Path]:
        """Write montecarlo.json, montecarlo.csv, survival.png and scenarios/run-NNNN.toml
        (each re-runnable with ``biped simulate --config``) into ``folder``, atomically."""
        folder = Path(folder)
        names = ["montecarlo.json", "montecarlo.csv", "survival.png"]

        def fill(tmp: Path) -> None:
            (tmp / "scenarios").mkdir()
            for r in self.runs:
                name = f"run-{r['index']:04d}.toml"
                try:
                    text = to_toml(r["scenario"])
                except ValueError as exc:  # (a None in the base): JSON only
                    r["scenario_file"] = None
                    r["scenario_file_note"] = str(exc)
                    continue
                write_atomic(tmp / "scenarios" / name, text.encode())
                r["scenario_file"] = f"scenarios/{name}"
                if r.get("paired_scenario") is not None:
                    name = f"run-{r['index']:04d}-paired.toml"
                    write_atomic(tmp / "scenarios" / name,
                                 to_toml(r["paired_scenario"]).encode())
                    r["paired_scenario_file"] = f"scenarios/{name}"
            write_atomic(tmp / "montecarlo.json", (json.dumps(
                json_clean(self.to_json()), indent=1, allow_nan=False) + "\n").encode())
            write_atomic(tmp / "montecarlo.csv", self.csv_text().encode())
            from biped_codegen.plots import save_figure

            save_figure(survival_figure(self), tmp / "survival.png")

        write_folder_atomic(folder, fill, keep_existing=False)
        return [folder / n for n in names]


def survival_figure(result: MonteCarloResult) -> Any:
    """Survival against each drawn factor (matplotlib Figure, Agg): each run a dot at 1
    (survived) or 0, jittered, and the survival rate in equal-count bins."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = result.factors or ["(none)"]
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig = Figure(figsize=(3.6 * cols, 2.6 * rows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    ok = np.array([r["survived"] for r in result.runs], dtype=float)
    jitter = np.random.default_rng(0).uniform(-0.06, 0.06, len(ok))
    for j, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, j + 1)
        x = np.array([r["draw"].get(name, np.nan) for r in result.runs], dtype=float)
        if len(x):
            ax.scatter(x, ok + jitter, s=9, c=np.where(ok > 0.5, "#1b7837", "#b2182b"),
                       alpha=0.6, lw=0)
            bins = max(1, min(5, len(x) // 10))
            order = np.argsort(x)
            for chunk in np.array_split(order, bins):
                if len(chunk):
                    ax.plot([x[chunk].min(), x[chunk].max()], [ok[chunk].mean()] * 2,
                            color="k", lw=2)
        unit = FACTORS[name][2] if name in FACTORS else ""
        ax.set_xlabel(f"{name}" + (f" ({unit})" if unit else ""), fontsize=8)
        ax.set_ylim(-0.15, 1.15)
        ax.set_yticks([0, 0.5, 1], ["fell/off", "0.5", "survived"], fontsize=7)
        ax.tick_params(labelsize=7)
    s = result.survival()
    title = f"Monte Carlo {result.base}: n = {result.n}, seed {result.seed}"
    if s["n"]:
        title += (f", survival {100 * s['rate']:.0f} % "
                  f"(95 % CI {100 * s['ci_low']:.0f}-{100 * s['ci_high']:.0f} %)")
    fig.suptitle(title + "\nbars: survival rate in equal-count bins", fontsize=9)
    return fig


def run_montecarlo(base: str, n: int, seed: int, ranges: Mapping[str, Any] | None = None,
                   overrides: Mapping[str, Any] | None = None, scheduler: str | None = None,
                   workers: int | None = None,
                   progress: Callable[[str], None] | None = None,
                   paired: bool = False, journal: Path | None = None) -> MonteCarloResult:
    """``n`` closed-loop runs of ``base`` (a named scenario) with draws from ``seed``, on the
    parallel runner (:func:`biped_codegen.parallel.run_jobs`). ``ranges`` replaces the default
    range of the factors it names; ``overrides`` ({dotted key: value}) apply to every run
    before the draws. ``paired``: each draw also runs without its push (extra jobs of the same
    batch; a base without a Push raises). ``journal``: a file that keeps each run's outcome
    and resumes an interrupted report (see :func:`~biped_codegen.parallel.run_jobs`). Every
    scenario is resolved before any run: a bad one
    raises :class:`MonteCarloError` naming the key; a bad cluster :class:`ClusterError`."""
    from biped_codegen.compiled import load_model
    from biped_codegen.parallel import run_jobs, run_summary
    from biped_codegen.scenarios import SCENARIOS, ScenarioError, get_scenario

    if base not in SCENARIOS:
        raise MonteCarloError(f"--base: unknown scenario {base!r}; known: "
                              f"{', '.join(SCENARIOS)}")
    for name, v in (("--n", n), ("--seed", seed)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "--n" else 0):
            raise MonteCarloError(f"{name}: must be an integer >= {1 if name == '--n' else 0}, "
                                  f"got {v!r}")
    given = check_ranges(ranges or {})
    overrides = dict(overrides or {})
    try:
        base_sc = apply_overrides({**SCENARIOS[base], "name": base}, overrides)
    except ValueError as exc:
        raise MonteCarloError(f"--set {exc}") from None
    factors = factors_for(base_sc, {**DEFAULT_RANGES, **given}, list(given))
    noise = "MeasurementNoise" in _types(base_sc)
    if not factors and not noise:
        raise MonteCarloError(f"--base {base}: it has none of the disturbances drawn "
                              f"({', '.join(sorted({v[0] for v in FACTORS.values()}))})")
    if paired and "Push" not in _types(base_sc):
        raise MonteCarloError(f"--paired: the base {base} has no Push disturbance to remove "
                              f"(e.g. --base push)")
    draws = draw(seed, n, factors, noise)
    scenarios, twins = [], []
    for i, values in enumerate(draws):
        sc = scenario_for(base_sc, values)
        sc["name"] = f"{base}-mc{seed}-{i:04d}"
        scs = [sc]
        if paired:
            twins.append(paired_scenario(sc))
            twins[-1]["name"] = f"{sc['name']}-paired"
            scs.append(twins[-1])
        for one in scs:
            try:
                get_scenario(one)
            except ScenarioError as exc:
                raise MonteCarloError(f"draw {i}: invalid scenario: {exc}") from None
            except (ValueError, TypeError) as exc:  # a bad value the scenario does not name
                raise MonteCarloError(f"draw {i}: invalid scenario ({type(exc).__name__}: "
                                      f"{exc}; overrides {overrides})") from None
        scenarios.append(sc)
    load_model()  # the client's own library first: LibraryError (make codegen) if missing
    t0 = time.perf_counter()
    batch = run_jobs(run_summary, [*scenarios, *twins], scheduler=scheduler, workers=workers,
                     progress=progress, label="runs", journal=journal)
    pushed, unpushed = batch.outcomes[:n], batch.outcomes[n:]
    runs = [_entry(i, v, sc, o.value, o.error, o.worker)
            for i, (v, sc, o) in enumerate(zip(draws, scenarios, pushed, strict=True))]
    for r, twin, o in zip(runs if paired else [], twins, unpushed, strict=True):
        r.update(compare_steps(pushed[r["index"]].value, o.value))
        r.update(paired_fell=(o.value or {}).get("fell") if o.error is None else None,
                 paired_distance_m=(o.value or {}).get("distance_m"), paired_error=o.error,
                 paired_worker=o.worker, paired_scenario=twin)
    return MonteCarloResult(base, n, seed, factors, overrides, runs, batch.scheduler,
                            batch.workers, time.perf_counter() - t0, paired)
