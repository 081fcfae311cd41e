"""Two reports of the robustness issue (issue 14): how far the default controller sits from the
edge of what works, and what each departure from the paper buys.

**Neighbourhood** (:func:`run_neighbourhood`, ``biped neighbourhood``): each tuned setting of
the default controller (:data:`TUNED`) moved by -10 % and +10 %, one at a time, and the runs
``nominal``, ``slow-disturbance``, ``push`` and ``noise`` at each neighbour (plus the defaults
once), each scored by its acceptance lines: :func:`~biped_codegen.robustness.nominal_lines`,
:func:`~biped_codegen.robustness.case1_lines`, :func:`~biped_codegen.robustness.push_lines`
and :func:`noise_lines` (no fall, 1.2 +- 0.1 m, at rest). A setting whose value has no +-10 %
neighbour (infinite: off; zero; not a number; a neighbour outside its range) is skipped with
the reason, not run.

**Departures** (:func:`run_departures`, ``biped departures``): for each departure from the paper
(:func:`departure_rows`: the fields where ``Departures()`` and ``Departures.paper()`` differ,
the two torso terms as one departure), ``n`` Monte-Carlo draws of ``slow-disturbance`` and of
``push`` (the draws and ranges of :mod:`biped_codegen.montecarlo`) with that one departure at
its paper value, and the defaults on the same draws. Survival (no fall, |distance - 1.2 m| <=
0.1 m) and at-rest rates with 95 % Wilson intervals. The same seed gives the same draws for
every row: the rows are a paired comparison, and the discordant pairs against the defaults are
counted (with an exact McNemar p-value).

Both run on the one Dask runner (:func:`biped_codegen.parallel.run_jobs`). Units: SI (m, s,
N, N m, rad); settings in their config units.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from biped_codegen.outputs import json_clean, write_atomic, write_folder_atomic
from biped_codegen.overrides import apply_overrides, for_json
from biped_codegen.robustness import case1_lines, nominal_lines, push_lines


class RegionsError(ValueError):
    """Bad arguments for a neighbourhood or departures report; the message names the option."""


# -- the tuned settings --------------------------------------------------------------------

#: The tuned settings of the default controller (dotted scenario keys) and why each is in:
#: the departures with a number, and the weights (and the one soft scale) a session chose.
TUNED: dict[str, str] = {
    "controller.departures.w_torso_angle": "departure: torso regulation, per rad^2",
    "controller.departures.w_torso_rate": "departure: torso regulation, per (rad/s)^2",
    "controller.departures.swing_speed_cap": "departure: CoM speed cap of eqs. 17-18, m/s",
    "controller.departures.w_torque_rate": "departure: torque-rate weight, per (N m)^2",
    "controller.departures.lift_reward": "departure: lift reward behind the stance foot",
    "controller.departures.set_down_weight": "departure: set-down weight once stopping",
    "controller.departures.past_step_weight": "departure: past-step weight",
    "controller.departures.past_step_fraction": "departure: where the past-step weight "
                                                "starts, of L",
    "controller.departures.landing_depth": "departure: planned landing depth, m",
    "controller.departures.min_normal_force": "departure: soft minimum base-foot reaction, N",
    "controller.estimate.filter_s": "the estimate's low-pass time constant, s (paper: 0)",
    "controller.weights.w_stance_speed": "weight w2^St, per (m/s)^2 (chosen: 500, not 1e3)",
    "controller.weights.w_stance_energy": "weight w1^St, per (N m)^2 (the paper gives none)",
    "controller.weights.w_swing_energy": "weight w1^Sw, per (N m)^2 (the paper gives none)",
    "controller.weights.w_torso_energy": "weight of eq. 21, per (N m)^2 (the paper gives none)",
    "controller.soft.scale_speed": "soft scale of the speed rows, m/s (chosen: 0.2, from "
                                   "0.01; in effect a weight)",
}

#: Numeric-looking settings left out, and why.
EXCLUDED: dict[str, str] = {
    "controller.departures.hip_band": "a pair (0.69, 0.72) m whose tuned number is the lower "
    "edge: -10 % (0.621 m) is below Table 2's 0.68 m, +10 % (0.759 m) is above its upper edge "
    "(an empty band, refused)",
    "controller.departures.liftoff_rule, capture_point_landing, land_when_stopping":
    "a choice and two switches: no +-10 %",
    "controller.soft.rho, scale_angle, scale_torso, scale_height, scale_com, scale_force, "
    "gate_width": "soft-constraint numerics, not recorded as tuned",
    "controller.paper.*": "the paper's constants (eta, epsilon: its unstated values; "
    "first_step_length: the initial feet distance)",
    "controller.estimate.measurement_filter": "off in the default controller (only the noise "
    "scenarios' sensor filter)",
    "controller.solver.*, controller.contact.*": "solver numerics; the contact rows are off",
    "observer.c": "not a controller setting (set from eq. 35's bound)",
}

#: The neighbours' relative change.
STEP = 0.10
#: The scenarios of the neighbourhood, in order.
NEIGHBOURHOOD_SCENARIOS = ("nominal", "slow-disturbance", "push", "noise")


def noise_lines(s: Mapping[str, Any]) -> dict[str, bool]:
    """The noise case's lines: survived (no fall, 1.20 +- 0.10 m) and at rest."""
    d = s.get("distance_m")
    ok = bool(not s["fell"] and d is not None and math.isfinite(d) and abs(d - 1.20) <= 0.10)
    return {"survived": ok, "rest": bool(s["ended_at_rest"])}


#: Scenario -> its acceptance lines.
LINES: dict[str, Callable[[Mapping[str, Any]], dict[str, bool]]] = {
    "nominal": nominal_lines, "slow-disturbance": case1_lines, "push": push_lines,
    "noise": noise_lines,
}

#: What the lines see of a run that raised: every line missed.
FAILED_SUMMARY: dict[str, Any] = {
    "fell": True, "distance_m": math.nan, "ended_at_rest": False, "steps": 0,
    "steady_step_lengths_m": [], "hip_height_m": [math.nan, math.nan],
    "torso_deg": [math.nan, math.nan], "max_abs_torque_nm": math.nan, "solver_failures": 0,
    "solves": 0}

#: Summary fields a job returns: what every line reads, and the report's key figures.
KEPT = ("fell", "fall_reason", "fall_time_s", "end_reason", "ended_at_rest", "distance_m",
        "steps", "step_lengths_m", "steady_step_lengths_m", "steady_speed_mps", "duration_s",
        "hip_height_m", "torso_deg", "max_abs_torque_nm", "min_vertical_reaction_n",
        "solver_failures", "solves", "observer_rms_error_nm", "observer_rms_truth_nm",
        "push_step_length_m", "mean_steady_step_length_m")


def run_kept(job: tuple[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Job function (on a worker): the :data:`KEPT` fields of one run of ``job`` = (name,
    scenario dict)."""
    from biped_codegen.parallel import run_summary

    name, scenario = job
    s = run_summary({**scenario, "name": name})
    return {k: s.get(k) for k in KEPT}


@dataclass(frozen=True)
class Neighbour:
    """One run's setting: ``setting`` (dotted key; None for the defaults) at ``value`` =
    ``default * (1 + factor)``."""

    setting: str | None
    factor: float  # -STEP, +STEP; 0 for the defaults
    default: Any
    value: Any

    @property
    def label(self) -> str:
        """``defaults`` or ``w_torso_angle -10 %``."""
        if self.setting is None:
            return "defaults"
        return f"{short(self.setting)} {100 * self.factor:+.0f} %"


def short(key: str) -> str:
    """The last part of a dotted key."""
    return key.rsplit(".", 1)[-1]


def setting_value(scenario: Any, key: str) -> Any:
    """The value of ``key`` (``controller.GROUP.FIELD``) in a resolved scenario's controller."""
    parts = key.split(".")
    if len(parts) != 3 or parts[0] != "controller":
        raise RegionsError(f"{key}: expected controller.GROUP.FIELD")
    group = getattr(scenario.controller, parts[1], None)
    if group is None or parts[2] not in {f.name for f in fields(group)}:
        raise RegionsError(f"{key}: no such controller setting")
    return getattr(group, parts[2])


def resolve_settings(only: Sequence[str] | None) -> list[str]:
    """The settings to vary: all of :data:`TUNED`, or those named by ``only`` (dotted keys or
    their last part). Raises :class:`RegionsError` naming ``--only``."""
    if only is None:
        return list(TUNED)
    out = []
    for name in only:
        hits = [k for k in TUNED if name in (k, short(k))]
        if not hits:
            raise RegionsError(f"--only: unknown setting {name!r}; known: "
                               f"{', '.join(short(k) for k in TUNED)}")
        out.extend(h for h in hits if h not in out)
    if not out:
        raise RegionsError("--only: no setting chosen")
    return out


def neighbours(defaults: Mapping[str, Any], step: float = STEP,
               check: Callable[[str, float], None] | None = None
               ) -> tuple[list[Neighbour], dict[str, str]]:
    """The runs' settings: the defaults once, then each setting of ``defaults`` ({dotted key:
    its default value}) at ``default * (1 - step)`` and ``default * (1 + step)``, one at a
    time, in order. A setting without a neighbour is left out and returned with the reason:
    not a number (None, a switch, a pair), infinite (an "off" value such as
    ``min_normal_force = -inf``: +-10 % of it is itself), zero (+-10 % is still 0), or a
    neighbour that ``check(key, value)`` refuses (raising ValueError: outside its range)."""
    runs = [Neighbour(None, 0.0, None, None)]
    skipped: dict[str, str] = {}
    for key, d in defaults.items():
        if isinstance(d, bool) or not isinstance(d, int | float):
            skipped[key] = f"not a number ({d!r}): no +-{100 * step:g} % neighbour"
            continue
        if not math.isfinite(d):
            skipped[key] = (f"{d!r} (off in this configuration): +-{100 * step:g} % of it is "
                            f"the same value")
            continue
        if d == 0:
            skipped[key] = f"0: +-{100 * step:g} % of it is still 0"
            continue
        mine = []
        for factor in (-step, step):
            value = float(d) * (1.0 + factor)
            try:
                if check is not None:
                    check(key, value)
            except ValueError as exc:
                skipped[key] = f"the {100 * factor:+g} % neighbour {value!r} is refused: {exc}"
                break
            mine.append(Neighbour(key, factor, d, value))
        else:
            runs.extend(mine)
    return runs, skipped


def _scenarios(names: Sequence[str], overrides: Mapping[str, Any], t_max: float | None,
               allowed: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The named scenarios as dicts with the user's overrides, resolved once to check them."""
    from biped_codegen.scenarios import SCENARIOS, ScenarioError, get_scenario

    out = {}
    for name in names:
        if name not in allowed:
            raise RegionsError(f"--scenario: {name!r} is not one of {', '.join(allowed)}")
        sc = copy.deepcopy({**SCENARIOS[name], "name": name})
        if t_max is not None:
            sc["t_max"] = t_max
        try:
            sc = apply_overrides(sc, overrides)
            get_scenario(sc)
        except ScenarioError as exc:
            raise RegionsError(f"--set: {exc} (scenario {name})") from None
        except (ValueError, TypeError) as exc:
            raise RegionsError(f"--set {exc} (scenario {name})") from None
        out[name] = sc
    if not out:
        raise RegionsError("--scenario: no scenario chosen")
    return out


def _check_workers(workers: int | None) -> None:
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise RegionsError(f"--workers: must be an integer >= 1, got {workers!r}")


def _check_t_max(t_max: float | None) -> None:
    if t_max is not None and not (isinstance(t_max, int | float) and math.isfinite(t_max)
                                  and t_max > 0):
        raise RegionsError(f"t_max: must be finite and > 0 (s), got {t_max!r}")


def _entry_summary(value: Mapping[str, Any] | None) -> dict[str, Any]:
    return {k: (value or {}).get(k) for k in KEPT}


# -- the neighbourhood report --------------------------------------------------------------


@dataclass
class NeighbourhoodResult:
    """The neighbourhood runs: one entry per (neighbour, scenario) with its ``lines``."""

    settings: list[str]  # varied, in order
    skipped: dict[str, str]  # setting -> why it has no neighbour
    scenarios: list[str]
    overrides: dict[str, Any]
    runs: list[dict[str, Any]]
    workers: int
    scheduler: str | None
    wall_s: float
    step: float = STEP

    def to_json(self) -> dict[str, Any]:
        """Plain data of neighbourhood.json."""
        return {"step": self.step, "scenarios": self.scenarios,
                "settings": [{"setting": k, "why": TUNED.get(k, "")} for k in self.settings],
                "skipped": self.skipped, "excluded": EXCLUDED,
                "lines": {"nominal": "robustness.nominal_lines",
                          "slow-disturbance": "robustness.case1_lines",
                          "push": "robustness.push_lines",
                          "noise": "regions.noise_lines: no fall, 1.20 +- 0.10 m; at rest"},
                "overrides": for_json(self.overrides), "workers": self.workers,
                "scheduler": self.scheduler or "local", "wall_s": self.wall_s,
                "errors": sum(r["error"] is not None for r in self.runs),
                "runs": [{**r, "default": for_json(r["default"]),
                          "value": for_json(r["value"])} for r in self.runs]}

    def markdown(self) -> str:
        """The tables (see :func:`neighbourhood_markdown`)."""
        return neighbourhood_markdown(self.runs, self.scenarios, self.skipped,
                                      wall_s=self.wall_s, workers=self.workers)

    def table(self) -> str:
        """What the command prints: the markdown."""
        return self.markdown()

    def save(self, folder: str | Path) -> list[Path]:
        """Write neighbourhood.json and neighbourhood.md into ``folder`` (atomically)."""
        return _save_report(folder, "neighbourhood", self.to_json(), self.markdown())


def _short_line(name: str) -> str:
    return {"speed_and_settling": "speed", "constraints_as_printed": "printed",
            "constraints": "constr.", "shorter_step": "shorter step"}.get(name, name)


def _mark(ok: bool) -> str:
    return "✓" if ok else "✗"


def _value_text(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _outcome_text(r: Mapping[str, Any]) -> str:
    if r.get("error") is not None:
        return "raised"
    s = r["summary"]
    if s.get("fell"):
        return f"fell {s['fall_time_s']:.2f} s"
    d = s.get("distance_m")
    return f"{d:.3f} m" + (", rest" if s.get("ended_at_rest") else "")


def neighbourhood_markdown(runs: Sequence[Mapping[str, Any]], scenarios: Sequence[str],
                           skipped: Mapping[str, str] | None = None,
                           wall_s: float | None = None, workers: int | None = None) -> str:
    """The neighbourhood's markdown: the lines table (rows: the defaults, then setting x
    {-10 %, +10 %}; columns: each scenario's lines and "all"), the outcomes table, and in
    words where a line holds only at the default. ``runs``: entries with ``setting``,
    ``factor``, ``value``, ``scenario``, ``lines``, ``summary`` and ``error``."""
    by = {(r["setting"], r["factor"], r["scenario"]): r for r in runs}
    order: list[tuple[str | None, float]] = []
    for r in runs:
        if (r["setting"], r["factor"]) not in order:
            order.append((r["setting"], r["factor"]))
    order.sort(key=lambda sf: sf[0] is not None)  # the defaults first, then as run
    names = {sc: next((list(r["lines"]) for r in runs if r["scenario"] == sc), [])
             for sc in scenarios}

    def row_label(setting: str | None, factor: float) -> tuple[str, str]:
        if setting is None:
            return "**defaults**", ""
        return f"`{short(setting)}`", f"{100 * factor:+.0f} %"

    def value_of(setting: str | None, factor: float) -> str:
        vals = {_value_text(by[k]["value"]) for k in by if k[:2] == (setting, factor)}
        return vals.pop() if len(vals) == 1 else "per scenario"

    head = ["setting", "change", "value"]
    for sc in scenarios:
        head += [f"{sc}: {_short_line(n)}" for n in names[sc]]
    head.append("all")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for setting, factor in order:
        cells = [*row_label(setting, factor), value_of(setting, factor)]
        every = True
        for sc in scenarios:
            r = by.get((setting, factor, sc))
            for n in names[sc]:
                ok = bool(r and r["lines"].get(n))
                every &= ok
                cells.append(_mark(ok) if r else "—")
        cells.append("**yes**" if every else "no")
        out.append("| " + " | ".join(cells) + " |")
    out += ["", "| setting | change | " + " | ".join(scenarios) + " |",
            "|" + "---|" * (2 + len(scenarios))]
    for setting, factor in order:
        cells = list(row_label(setting, factor))
        cells += [_outcome_text(by[(setting, factor, sc)]) if (setting, factor, sc) in by
                  else "—" for sc in scenarios]
        out.append("| " + " | ".join(cells) + " |")
    out += ["", *fragile_lines(runs, scenarios)]
    if skipped:
        out += ["", "Settings without a neighbour (not run):"]
        out += [f"- `{k}`: {why}" for k, why in skipped.items()]
    if wall_s is not None:
        out += ["", f"{len(runs)} runs in {wall_s:.0f} s"
                + (f" on {workers} workers" if workers else "") + "."]
    return "\n".join(out) + "\n"


def fragile_lines(runs: Sequence[Mapping[str, Any]], scenarios: Sequence[str]) -> list[str]:
    """In words: the lines missed at the defaults; for each line kept at the defaults, the
    neighbours that miss it, and the settings at which it holds only at the default (both
    neighbours miss it)."""
    default = {r["scenario"]: r for r in runs if r["setting"] is None}
    text = []
    missed_at_default = [f"{sc}: {n}" for sc in scenarios if sc in default
                         for n, ok in default[sc]["lines"].items() if not ok]
    text.append("Missed at the defaults already: "
                + (", ".join(missed_at_default) if missed_at_default else "none") + ".")
    only: list[str] = []
    broken: list[str] = []
    for sc in scenarios:
        if sc not in default:
            continue
        for n, ok in default[sc]["lines"].items():
            if not ok:
                continue
            misses = [r for r in runs if r["scenario"] == sc and r["setting"] is not None
                      and not r["lines"].get(n)]
            if not misses:
                continue
            who = sorted({(r["setting"], r["factor"]) for r in misses})
            broken.append(f"- {sc}: {n} is missed at "
                          + ", ".join(f"{short(s)} {100 * f:+.0f} %" for s, f in who))
            per_setting = Counter(s for s, _ in who)
            for s, k in per_setting.items():
                if k == 2:
                    only.append(f"{sc}: {n} at `{short(s)}`")
    if broken:
        text += ["", "Lines kept at the defaults that a neighbour misses:", *broken]
    else:
        text += ["", "Every line kept at the defaults is kept at every neighbour."]
    text += ["", "Holds only at the default (missed at both -10 % and +10 % of one setting): "
             + ("; ".join(only) if only else "none") + "."]
    return text


@dataclass
class NeighbourhoodPlan:
    """The runs of a neighbourhood, resolved before any run: ``jobs`` ((name, scenario dict),
    as :func:`run_kept` takes them) and, for each, ``meta`` (its :class:`Neighbour`, the
    scenario's name)."""

    settings: list[str]  # varied, in order (those with a neighbour)
    skipped: dict[str, str]  # setting -> why it has no neighbour
    scenarios: list[str]
    points: list[Neighbour]  # the defaults, then each setting at -step, +step
    jobs: list[tuple[str, dict[str, Any]]]
    meta: list[tuple[Neighbour, str]]


def plan_neighbourhood(only: Sequence[str] | None = None,
                       scenarios: Sequence[str] | None = None,
                       overrides: Mapping[str, Any] | None = None,
                       t_max: float | None = None, step: float = STEP) -> NeighbourhoodPlan:
    """The neighbourhood's runs (see :func:`run_neighbourhood`); every scenario resolved, bad
    input raising :class:`RegionsError` naming the option."""
    from biped_codegen.scenarios import ScenarioError, get_scenario

    _check_t_max(t_max)
    if isinstance(step, bool) or not (isinstance(step, float | int) and 0 < step < 1):
        raise RegionsError(f"step: must be in (0, 1), got {step!r}")
    overrides = dict(overrides or {})
    settings = resolve_settings(only)
    # (a --set of a varied setting moves its default: its neighbours are taken around it)
    chosen = list(scenarios) if scenarios is not None else list(NEIGHBOURHOOD_SCENARIOS)
    bases = _scenarios(chosen, overrides, t_max, NEIGHBOURHOOD_SCENARIOS)
    # one default per setting over the scenarios (one value per row of the table)
    resolved = {name: get_scenario(sc) for name, sc in bases.items()}
    defaults: dict[str, Any] = {}
    for key in settings:
        seen = {name: setting_value(r, key) for name, r in resolved.items()}
        vals = list(seen.values())
        if any(v != vals[0] for v in vals[1:]):
            raise RegionsError(f"{key}: the scenarios' defaults differ ({seen}); run them "
                               f"separately (--scenario)")
        defaults[key] = vals[0]
    probe = next(iter(bases.values()))

    def check(key: str, value: float) -> None:
        try:
            get_scenario(apply_overrides(probe, {key: value}))
        except ScenarioError as exc:
            raise ValueError(str(exc)) from None

    points, skipped = neighbours(defaults, step, check)
    jobs, meta = [], []
    for nb in points:
        for name, sc in bases.items():
            one = apply_overrides(sc, {nb.setting: nb.value}) if nb.setting else sc
            tag = "defaults" if nb.setting is None else \
                f"{short(nb.setting)}{100 * nb.factor:+.0f}pct"
            jobs.append((f"{name}-{tag}", one))
            meta.append((nb, name))
    return NeighbourhoodPlan([k for k in settings if k not in skipped], skipped, chosen,
                             points, jobs, meta)


def run_neighbourhood(
    only: Sequence[str] | None = None,
    scenarios: Sequence[str] | None = None,
    overrides: Mapping[str, Any] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
    t_max: float | None = None,
    step: float = STEP,
    journal: Path | None = None,
) -> NeighbourhoodResult:
    """Run the neighbourhood: the defaults once and each tuned setting (:data:`TUNED`, or
    ``only``) at -``step`` and +``step`` (relative), one at a time, on each of ``scenarios``
    (default :data:`NEIGHBOURHOOD_SCENARIOS`), with ``overrides`` ({dotted key: value}, as
    ``--set``) on every run first: the neighbours are taken around the values they give.
    ``t_max`` (s) caps each run; ``journal`` keeps each run's outcome and resumes an interrupted
    report (see :func:`~biped_codegen.parallel.run_jobs`). Every scenario is resolved before
    any run; bad input raises
    :class:`RegionsError` naming the option, a bad cluster
    :class:`~biped_codegen.parallel.ClusterError`."""
    from biped_codegen.compiled import load_model
    from biped_codegen.parallel import run_jobs

    _check_workers(workers)
    plan = plan_neighbourhood(only, scenarios, overrides, t_max, step)
    load_model()  # the client's library first: LibraryError (make codegen) if missing
    say = progress or (lambda _line: None)
    say(f"neighbourhood: the defaults and {len(plan.settings)} settings x 2 on "
        f"{len(plan.scenarios)} scenarios = {len(plan.jobs)} runs ({len(plan.skipped)} "
        f"settings without a neighbour)")
    t0 = time.perf_counter()
    batch = run_jobs(run_kept, plan.jobs, scheduler=scheduler, workers=workers, progress=say,
                     label="runs", journal=journal)
    runs = []
    for (nb, name), o in zip(plan.meta, batch.outcomes, strict=True):
        s = o.value if o.ok else None
        lines = LINES[name](s if s is not None else FAILED_SUMMARY)
        runs.append({"setting": nb.setting, "factor": nb.factor, "default": nb.default,
                     "value": nb.value, "scenario": name, "lines": lines,
                     "all": all(lines.values()), "summary": _entry_summary(s),
                     "error": o.error, "worker": o.worker})
    return NeighbourhoodResult(plan.settings, plan.skipped, plan.scenarios,
                               dict(overrides or {}), runs, batch.workers, batch.scheduler,
                               time.perf_counter() - t0, step)


# -- the departures report -----------------------------------------------------------------

#: Departures made of several fields (the rest are one field each).
GROUPED: dict[str, tuple[str, ...]] = {"torso regulation": ("w_torso_angle", "w_torso_rate")}
#: Readable names of the one-field departures.
LABELS: dict[str, str] = {
    "liftoff_rule": "lift-off rule", "lift_reward": "lift reward",
    "set_down_weight": "set-down weight", "stay_stopped": "stay stopped",
    "past_step_weight": "past-step weight",
    "swing_speed_cap": "swing speed cap", "landing_depth": "landing depth",
    "min_normal_force": "min normal force", "hip_band": "hip band",
    "w_torque_rate": "torque rate"}
#: The scenarios drawn around, in order.
DEPARTURE_SCENARIOS = ("slow-disturbance", "push")


def departure_rows() -> list[tuple[str, dict[str, Any]]]:
    """(name, {dotted key: paper value}) of each departure: the fields where ``Departures()``
    and ``Departures.paper()`` differ, in field order, those of :data:`GROUPED` as one."""
    from biped_codegen.control.config import Departures

    mine, paper = Departures(), Departures.paper()
    differ = [f.name for f in fields(Departures)
              if getattr(mine, f.name) != getattr(paper, f.name)]
    owner = {f: name for name, fs in GROUPED.items() for f in fs}
    rows: dict[str, dict[str, Any]] = {}
    for f in differ:
        name = owner.get(f, LABELS.get(f, f))
        rows.setdefault(name, {})[f"controller.departures.{f}"] = getattr(paper, f)
    return list(rows.items())


def resolve_departures(only: Sequence[str] | None) -> list[tuple[str, dict[str, Any]]]:
    """All of :func:`departure_rows`, or those named by ``only`` (a name or one of its field
    names). Raises :class:`RegionsError` naming ``--only``."""
    rows = departure_rows()
    if only is None:
        return rows
    out = []
    for name in only:
        hits = [r for r in rows if name == r[0] or name in {short(k) for k in r[1]}]
        if not hits:
            raise RegionsError(f"--only: unknown departure {name!r}; known: "
                               f"{', '.join(r[0] for r in rows)} (or a field name)")
        out.extend(h for h in hits if h not in out)
    return out


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of ``b`` and ``c`` discordant pairs (binomial, 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _rates(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    from biped_codegen.montecarlo import rate

    n = len(runs)
    reasons = Counter(r["fall_reason"] for r in runs if r["fell"] and r["fall_reason"])
    return {"survival": rate(sum(r["survived"] for r in runs), n),
            "at_rest": rate(sum(bool(r["ended_at_rest"]) for r in runs), n),
            "falls": sum(bool(r["fell"]) for r in runs),
            "errors": sum(r["error"] is not None for r in runs),
            "fall_reasons": dict(reasons.most_common())}


def _paired(mine: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
            key: str) -> dict[str, Any]:
    lost = sum(bool(a[key]) and not bool(b[key]) for a, b in zip(ref, mine, strict=True))
    gained = sum(bool(b[key]) and not bool(a[key]) for a, b in zip(ref, mine, strict=True))
    return {"lost": lost, "gained": gained, "mcnemar_p": mcnemar_p(lost, gained)}


@dataclass
class DeparturesResult:
    """The departures report: per row (the defaults, then each departure off) and scenario,
    the runs on the same ``n`` draws."""

    n: int
    seed: int
    rows: list[tuple[str, dict[str, Any]]]  # (name, {dotted key: paper value}); defaults: {}
    scenarios: list[str]
    draws: dict[str, list[dict[str, Any]]]  # scenario -> the draws
    ranges: dict[str, dict[str, tuple[float, float]]]  # scenario -> factor ranges
    runs: dict[tuple[str, str], list[dict[str, Any]]]  # (row, scenario) -> runs, draw order
    overrides: dict[str, Any]
    workers: int
    scheduler: str | None
    wall_s: float

    def stats(self) -> dict[str, dict[str, Any]]:
        """Row -> scenario -> rates (95 % Wilson) and, for a departure row, the discordant
        pairs against the defaults (``lost``: survived/at rest with the defaults, not
        without the departure; ``gained``: the reverse)."""
        out: dict[str, dict[str, Any]] = {}
        for name, _ in self.rows:
            out[name] = {}
            for sc in self.scenarios:
                runs = self.runs[(name, sc)]
                st = _rates(runs)
                if name != "defaults":
                    ref = self.runs[("defaults", sc)]
                    st["vs_defaults"] = {"survival": _paired(runs, ref, "survived"),
                                         "at_rest": _paired(runs, ref, "ended_at_rest")}
                out[name][sc] = st
        return out

    def to_json(self) -> dict[str, Any]:
        """Plain data of departures.json."""
        from biped_codegen.montecarlo import DISTANCE_TOL_M, TARGET_DISTANCE_M

        return {
            "n": self.n, "seed": self.seed, "scenarios": self.scenarios,
            "paired": "every row runs the same draws (same seed): draw i of a scenario is the "
                      "same robot and disturbance in every row",
            "survival_rule": f"no fall and |distance - {TARGET_DISTANCE_M} m| <= "
                             f"{DISTANCE_TOL_M} m; a run that raised is not survived",
            "rows": [{"name": n, "paper_values": for_json(v)} for n, v in self.rows],
            "ranges": {sc: {k: list(v) for k, v in r.items()} for sc, r in self.ranges.items()},
            "draws": self.draws, "overrides": for_json(self.overrides),
            "workers": self.workers, "scheduler": self.scheduler or "local",
            "wall_s": self.wall_s, "stats": self.stats(),
            "runs": {f"{row} | {sc}": rs for (row, sc), rs in self.runs.items()},
        }

    def markdown(self) -> str:
        """The tables (see :func:`departures_markdown`)."""
        return departures_markdown(self.stats(), self.rows, self.scenarios, self.n,
                                   self.seed, self.wall_s, self.workers)

    def table(self) -> str:
        """What the command prints: the markdown."""
        return self.markdown()

    def save(self, folder: str | Path) -> list[Path]:
        """Write departures.json and departures.md into ``folder`` (atomically)."""
        return _save_report(folder, "departures", self.to_json(), self.markdown())


def _rate_text(r: Mapping[str, Any]) -> str:
    if not r["n"]:
        return "—"
    return (f"{r['count']}/{r['n']} = {100 * r['rate']:.0f} % "
            f"({100 * r['ci_low']:.0f}–{100 * r['ci_high']:.0f} %)")


def _values_text(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{short(k)} = {'None' if v is None else _value_text(v)}"
                     for k, v in values.items())


def departures_markdown(stats: Mapping[str, Mapping[str, Any]],
                        rows: Sequence[tuple[str, Mapping[str, Any]]],
                        scenarios: Sequence[str], n: int, seed: int,
                        wall_s: float | None = None, workers: int | None = None) -> str:
    """The departures' markdown: rates with 95 % Wilson intervals (rows: the defaults, then
    "without <departure>"; columns: each scenario's survival and at rest), then the
    discordant pairs against the defaults."""
    head = ["row"]
    for sc in scenarios:
        head += [f"{sc} survival", f"{sc} at rest"]
    out = [f"n = {n} draws per scenario, seed {seed}: the same draws in every row (a paired "
           f"comparison). Rates with 95 % Wilson intervals.", "",
           "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, values in rows:
        label = "**defaults**" if name == "defaults" else \
            f"without {name} ({_values_text(values)})"
        cells = [label]
        for sc in scenarios:
            st = stats[name][sc]
            cells += [_rate_text(st["survival"]), _rate_text(st["at_rest"])]
        out.append("| " + " | ".join(cells) + " |")
    head2 = ["row"] + [f"{sc} {what}" for sc in scenarios
                       for what in ("survival lost/gained (p)", "at rest lost/gained (p)")]
    out += ["", "Paired against the defaults: draws lost (kept with the defaults, not without "
            "the departure) / gained, exact McNemar p.", "",
            "| " + " | ".join(head2) + " |", "|" + "---|" * len(head2)]
    for name, _ in rows:
        if name == "defaults":
            continue
        cells = [f"without {name}"]
        for sc in scenarios:
            vs = stats[name][sc]["vs_defaults"]
            cells += [f"{v['lost']}/{v['gained']} ({v['mcnemar_p']:.2g})"
                      for v in (vs["survival"], vs["at_rest"])]
        out.append("| " + " | ".join(cells) + " |")
    if wall_s is not None:
        total = len(rows) * len(scenarios) * n
        out += ["", f"{total} runs in {wall_s:.0f} s"
                + (f" on {workers} workers" if workers else "") + "."]
    return "\n".join(out) + "\n"


@dataclass
class DeparturesPlan:
    """The runs of a departures report, resolved before any run: ``jobs`` ((name, scenario
    dict)) and, for each, ``meta`` (row name, scenario name, draw index, the draw)."""

    n: int
    seed: int
    rows: list[tuple[str, dict[str, Any]]]  # ("defaults", {}), then each departure
    scenarios: list[str]
    draws: dict[str, list[dict[str, Any]]]
    ranges: dict[str, dict[str, tuple[float, float]]]
    jobs: list[tuple[str, dict[str, Any]]]
    meta: list[tuple[str, str, int, dict[str, Any]]]


def plan_departures(n: int, seed: int, only: Sequence[str] | None = None,
                    overrides: Mapping[str, Any] | None = None,
                    scenarios: Sequence[str] | None = None,
                    t_max: float | None = None) -> DeparturesPlan:
    """The departures report's runs (see :func:`run_departures`); every scenario resolved,
    bad input raising :class:`RegionsError` naming the option."""
    from biped_codegen.montecarlo import DEFAULT_RANGES, draw, factors_for, scenario_for
    from biped_codegen.scenarios import ScenarioError, get_scenario

    for name, v, lo in (("--n", n, 1), ("--seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise RegionsError(f"{name}: must be an integer >= {lo}, got {v!r}")
    _check_t_max(t_max)
    overrides = dict(overrides or {})
    rows: list[tuple[str, dict[str, Any]]] = [("defaults", {}), *resolve_departures(only)]
    chosen = list(scenarios) if scenarios is not None else list(DEPARTURE_SCENARIOS)
    bases = _scenarios(chosen, overrides, t_max, DEPARTURE_SCENARIOS)
    draws, ranges, jobs, meta = {}, {}, [], []
    for sc_name, base in bases.items():
        factors = factors_for(base, DEFAULT_RANGES)
        # (montecarlo's _types is private: the same test, written out)
        noise = "MeasurementNoise" in {d.get("type") for d in base.get("disturbances", [])}
        draws[sc_name] = draw(seed, n, factors, noise)
        ranges[sc_name] = dict(factors)
        for row, values in rows:
            for i, d in enumerate(draws[sc_name]):
                one = apply_overrides(scenario_for(base, d), values)
                one["name"] = f"{sc_name}-dep{seed}-{i:04d}"
                try:
                    get_scenario(one)
                except ScenarioError as exc:
                    raise RegionsError(f"row {row!r}, draw {i}: invalid scenario: "
                                       f"{exc}") from None
                tag = "defaults" if row == "defaults" else "without-" + row.replace(" ", "-")
                jobs.append((f"{one['name']}-{tag}", one))
                meta.append((row, sc_name, i, d))
    return DeparturesPlan(n, seed, rows, chosen, draws, ranges, jobs, meta)


def run_departures(
    n: int,
    seed: int,
    only: Sequence[str] | None = None,
    overrides: Mapping[str, Any] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
    scenarios: Sequence[str] | None = None,
    t_max: float | None = None,
    journal: Path | None = None,
) -> DeparturesResult:
    """Run the departures report: ``n`` draws from ``seed`` (montecarlo's draws and default
    ranges) of each of ``scenarios`` (default :data:`DEPARTURE_SCENARIOS`), with the defaults
    and with each departure (:func:`departure_rows`, or ``only``) at its paper value, all
    with ``overrides`` first. The same draws in every row. ``t_max`` (s) caps each run;
    ``journal`` keeps each run's outcome and resumes an interrupted report. Bad
    input raises :class:`RegionsError` naming the option, before any run."""
    from biped_codegen.compiled import load_model
    from biped_codegen.montecarlo import survived
    from biped_codegen.parallel import run_jobs

    _check_workers(workers)
    plan = plan_departures(n, seed, only, overrides, scenarios, t_max)
    load_model()  # the client's library first: LibraryError (make codegen) if missing
    say = progress or (lambda _line: None)
    say(f"departures: {len(plan.rows)} rows x {len(plan.scenarios)} scenarios x {n} draws = "
        f"{len(plan.jobs)} runs")
    t0 = time.perf_counter()
    batch = run_jobs(run_kept, plan.jobs, scheduler=scheduler, workers=workers, progress=say,
                     label="runs", journal=journal)
    runs: dict[tuple[str, str], list[dict[str, Any]]] = {
        (row, sc): [] for row, _ in plan.rows for sc in plan.scenarios}
    for (row, sc, i, d), o in zip(plan.meta, batch.outcomes, strict=True):
        s = o.value or {}
        e = {"index": i, "draw": d, "fell": s.get("fell") if o.ok else None,
             "distance_m": s.get("distance_m"),
             "ended_at_rest": bool(s.get("ended_at_rest")) if o.ok else False,
             "fall_time_s": s.get("fall_time_s"), "fall_reason": s.get("fall_reason"),
             "steps": s.get("steps"), "duration_s": s.get("duration_s"),
             "error": o.error, "worker": o.worker}
        e["survived"] = survived(e)
        runs[(row, sc)].append(e)
    return DeparturesResult(n, seed, plan.rows, plan.scenarios, plan.draws, plan.ranges, runs,
                            dict(overrides or {}), batch.workers, batch.scheduler,
                            time.perf_counter() - t0)


__all__ = ["DEPARTURE_SCENARIOS", "EXCLUDED", "LINES", "NEIGHBOURHOOD_SCENARIOS", "STEP",
           "TUNED", "DeparturesPlan", "DeparturesResult", "Neighbour", "NeighbourhoodPlan",
           "NeighbourhoodResult", "RegionsError", "departure_rows", "departures_markdown",
           "fragile_lines", "mcnemar_p", "neighbourhood_markdown", "neighbours", "noise_lines",
           "plan_departures", "plan_neighbourhood", "resolve_departures", "resolve_settings",
           "run_departures", "run_kept", "run_neighbourhood", "setting_value"]


def _save_report(folder: str | Path, stem: str, data: dict, markdown: str) -> list[Path]:
    """Write ``stem``.json (``data``) and ``stem``.md (``markdown``) into ``folder``, the
    folder replaced in one atomic step; returns the two paths."""
    folder = Path(folder)
    names = [f"{stem}.json", f"{stem}.md"]

    def fill(tmp: Path) -> None:
        write_atomic(tmp / names[0], (json.dumps(json_clean(data), indent=1, allow_nan=False)
                                      + "\n").encode())
        write_atomic(tmp / names[1], markdown.encode())

    write_folder_atomic(folder, fill)
    return [folder / n for n in names]
