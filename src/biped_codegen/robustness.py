"""Families of runs around the issue's scenarios, and how many of them keep each acceptance line.

One run per scenario says little about a closed loop whose outcome flips with small changes
(README, "How sensitive the closed loop is"). A family is the nominal walk, case 1 and 11
perturbed versions of it (mass/inertia/CoM scale 1.4-1.6, Coulomb friction 40-60 N m, constant
torque 25 or 35 N m, 48 plant sub-steps), and the push on case 1 and on its versions with
scale 1.45 and 1.55: 16 closed-loop runs on the parallel runner (:mod:`biped_codegen.parallel`:
a local Dask cluster over the cores, or a cluster by address), all with the same scenario
overrides (dotted keys, e.g. ``controller.departures.w_torso_angle``). The acceptance lines are
those of the walking and robustness issues. A run that raises is kept as a row with its error
(every line missed).
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from biped_codegen.outputs import write_atomic
from biped_codegen.overrides import apply_overrides, for_json
from biped_codegen.params import default_limits

GROUPS = ("nominal", "case1", "push")


class FamilyError(ValueError):
    """Bad arguments for a family run."""


# -- the acceptance lines, on a run's summary ---------------------------------------------------
def _distance_ok(s: Mapping[str, Any], tol: float) -> bool:
    return (not s["fell"]) and abs(s["distance_m"] - 1.20) <= tol


#: The walking issue's allowances on Table 2: hip height 5 mm, torso 0.5 deg either way.
ALLOWANCE_HIP_M, ALLOWANCE_TORSO_DEG = 0.005, 0.5
#: Vertical reactions may dip this far below 0 (N): the strict contact check's tolerance.
REACTION_TOLERANCE_N = 1.0


def _constraints_ok(s: Mapping[str, Any], printed: bool = False) -> bool:
    """Hip height and torso within Table 2 (``printed``: as printed; else with the walking
    issue's allowances), torques within the limits, vertical reactions >= -1 N, <= 1 %
    failed solves."""
    lim = default_limits()
    dh, dt = (0.0, 0.0) if printed else (ALLOWANCE_HIP_M, ALLOWANCE_TORSO_DEG)
    lo, hi = s["hip_height_m"]
    t_lo, t_hi = s["torso_deg"]
    torso = [math.degrees(x) for x in lim.torso]
    reaction = s.get("min_vertical_reaction_n")
    return bool(lo >= lim.hip_height[0] - dh and hi <= lim.hip_height[1] + dh
                and t_lo >= torso[0] - dt and t_hi <= torso[1] + dt
                and s["max_abs_torque_nm"] <= lim.torque[1] + 1e-9
                and (reaction is None or reaction >= -REACTION_TOLERANCE_N)
                and s["solver_failures"] <= 0.01 * s["solves"])


def nominal_lines(s: Mapping[str, Any]) -> dict[str, bool]:
    """The walking issue's lines: walk (no fall, 1.20 +- 0.05 m), rest, speed and settling
    (0.30 +- 0.03 m/s, >= 3 steps, last two steady steps within 10 %), constraints (with the
    walking issue's allowances, and as printed in Table 2: the contact issue's reading)."""
    v = s.get("steady_speed_mps")
    steady = s.get("steady_step_lengths_m") or []
    settle = len(steady) >= 2 and abs(steady[-1] - steady[-2]) <= 0.10 * max(steady[-2:])
    return {"walk": _distance_ok(s, 0.05), "rest": bool(s["ended_at_rest"]),
            "speed_and_settling": bool(v is not None and abs(v - 0.30) <= 0.03
                                       and s["steps"] >= 3 and settle),
            "constraints": _constraints_ok(s),
            "constraints_as_printed": _constraints_ok(s, printed=True)}


def case1_lines(s: Mapping[str, Any]) -> dict[str, bool]:
    """Case 1's lines: walk (no fall, 1.20 +- 0.05 m), rest, the nominal's constraints (both
    readings), and the observer's RMS error <= 25 % of the true disturbance's RMS."""
    err, truth = s.get("observer_rms_error_nm"), s.get("observer_rms_truth_nm")
    observer = err is not None and truth is not None and truth > 0 and err <= 0.25 * truth
    return {"walk": _distance_ok(s, 0.05), "rest": bool(s["ended_at_rest"]),
            "constraints": _constraints_ok(s),
            "constraints_as_printed": _constraints_ok(s, printed=True),
            "observer": bool(observer)}


def push_lines(s: Mapping[str, Any]) -> dict[str, bool]:
    """The push's lines: survived (no fall, 1.20 +- 0.10 m), and the step closed by the first
    touchdown after the push at least 10 % shorter than the mean steady step."""
    step, mean = s.get("push_step_length_m"), s.get("mean_steady_step_length_m")
    survived = _distance_ok(s, 0.10)
    return {"survived": survived,
            "shorter_step": bool(survived and step is not None and mean
                                 and step <= 0.9 * mean)}


_LINES = {"nominal": nominal_lines, "case1": case1_lines, "push": push_lines}


# -- the members ---------------------------------------------------------------------------------
def _case1_version(base: str, scale: float | None = None, k1: float | None = None,
                   torque: float | None = None, substeps: int | None = None) -> dict[str, Any]:
    from biped_codegen.scenarios import SCENARIOS

    sc = copy.deepcopy(SCENARIOS[base])
    for d in sc["disturbances"]:
        if d["type"] == "ParameterMismatch" and scale is not None:
            d.update(mass_scale=scale, inertia_scale=scale, com_scale=scale)
        if d["type"] == "JointFriction" and k1 is not None:
            d["k1"] = k1
        if d["type"] == "ConstantTorque" and torque is not None:
            d["torque"] = torque
    if substeps is not None:
        sc.setdefault("plant", {})["substeps"] = substeps
    return sc


def members() -> list[tuple[str, str, dict[str, Any]]]:
    """(group, label, scenario dict) of the family, in order."""
    from biped_codegen.scenarios import SCENARIOS

    out: list[tuple[str, str, dict[str, Any]]] = [
        ("nominal", "nominal", copy.deepcopy(SCENARIOS["nominal"]))]
    for x in (1.4, 1.45, 1.5, 1.55, 1.6):
        label = "case 1" if x == 1.5 else f"case 1, mass/inertia/CoM x{x:g}"
        out.append(("case1", label, _case1_version("slow-disturbance", scale=x)))
    for k1 in (40.0, 45.0, 55.0, 60.0):
        out.append(("case1", f"case 1, Coulomb {k1:g} N m",
                    _case1_version("slow-disturbance", k1=k1)))
    for tq in (25.0, 35.0):
        out.append(("case1", f"case 1, constant {tq:g} N m",
                    _case1_version("slow-disturbance", torque=tq)))
    out.append(("case1", "case 1, 48 plant sub-steps",
                _case1_version("slow-disturbance", substeps=48)))
    for x in (1.5, 1.45, 1.55):
        label = "push" if x == 1.5 else f"push, mass/inertia/CoM x{x:g}"
        out.append(("push", label, _case1_version("push", scale=x)))
    return out


def _run(job: tuple[str, dict[str, Any]]) -> dict[str, Any]:
    """Job function: the summary of one member's run."""
    from biped_codegen.parallel import run_summary

    name, scenario = job
    return run_summary({**scenario, "name": name})


_KEPT = ("fell", "fall_reason", "fall_time_s", "distance_m", "ended_at_rest", "steps",
         "step_lengths_m", "torso_deg", "hip_height_m", "min_vertical_reaction_n",
         "observer_rms_error_nm", "observer_rms_truth_nm", "push_step_length_m",
         "mean_steady_step_length_m", "steady_speed_mps")

#: What the lines see of a run that raised: every line missed.
_FAILED = {"fell": True, "distance_m": math.nan, "ended_at_rest": False, "steps": 0,
           "steady_step_lengths_m": [], "hip_height_m": [math.nan, math.nan],
           "torso_deg": [math.nan, math.nan], "max_abs_torque_nm": math.nan,
           "solver_failures": 0, "solves": 0}


def _finite_or_none(value: Any) -> Any:
    """A summary value for JSON: non-finite floats (an RMS over no sample) become None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def _override_for_json(value: Any) -> Any:
    """An override for JSON: a non-finite float as the text --set reads back ("Infinity",
    "-Infinity", "NaN"); the rest unchanged."""
    return for_json(value)


@dataclass
class FamilyResult:
    """The rows of a family run: group, label, lines (name -> kept), summary values, and
    ``error``/``worker`` (the run's error or None, the worker's address). ``overrides`` are
    the dotted scenario keys set on every run."""

    overrides: dict[str, Any]
    rows: list[dict[str, Any]]
    workers: int
    wall_s: float
    scheduler: str | None = None

    def counts(self) -> dict[str, dict[str, tuple[int, int]]]:
        """Per group, per line: (runs that keep it, runs)."""
        out: dict[str, dict[str, tuple[int, int]]] = {}
        for group in GROUPS:
            rows = [r for r in self.rows if r["group"] == group]
            if not rows:
                continue
            names = list(rows[0]["lines"])
            out[group] = {n: (sum(r["lines"][n] for r in rows), len(rows)) for n in names}
            out[group]["all"] = (sum(all(r["lines"].values()) for r in rows), len(rows))
        return out

    def table(self) -> str:
        """One line per run, then the counts."""
        lines = [f"  overrides: {self.overrides or '(none)'}"]
        width = max(len(r["label"]) for r in self.rows)
        for r in self.rows:
            s = r["summary"]
            missed = [n for n, ok in r["lines"].items() if not ok]
            if r.get("error") is not None:
                what = "raised"
            else:
                what = (f"fell at {s['fall_time_s']:.2f} s" if s["fell"]
                        else f"{s['distance_m']:.3f} m")
            tail = f"error: {r['error']}" if r.get("error") is not None else (
                "all lines" if not missed else "misses " + ", ".join(missed))
            lines.append(f"  {r['label']:<{width}}  {what:<16} {tail}")
        for group, c in self.counts().items():
            parts = ", ".join(f"{n} {k}/{m}" for n, (k, m) in c.items())
            lines.append(f"  {group}: {parts}")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        """Plain data of family.json."""
        counts = {g: {n: list(v) for n, v in c.items()} for g, c in self.counts().items()}
        return {"overrides": {k: _override_for_json(v) for k, v in self.overrides.items()},
                "workers": self.workers, "scheduler": self.scheduler or "local",
                "wall_s": self.wall_s, "counts": counts, "rows": self.rows}

    def save(self, folder: str | Path) -> Path:
        """Write ``family.json`` into ``folder`` (created, atomically); returns its path."""
        path = Path(folder) / "family.json"
        write_atomic(path, (json.dumps(self.to_json(), indent=2, allow_nan=False)
                            + "\n").encode())
        return path


def run_family(
    overrides: Mapping[str, Any] | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    only: Sequence[str] | None = None,
    t_max: float | None = None,
    scheduler: str | None = None,
    journal: Path | None = None,
) -> FamilyResult:
    """Run the family with ``overrides`` ({dotted scenario key: value}, e.g.
    ``{"controller.departures.w_torso_angle": 1000.0}``, as ``--set``) on top of each
    member's scenario, on the parallel runner: a local cluster of ``workers`` processes
    (default: all cores) or the cluster at ``scheduler``. ``only`` keeps the members whose
    label is listed; ``t_max`` (s) caps each run (default: the scenarios'). Every member's
    scenario is resolved before any run: a bad override raises :class:`FamilyError` naming
    the key. ``journal`` keeps each run's outcome and resumes an interrupted report (see
    :func:`~biped_codegen.parallel.run_jobs`)."""
    from biped_codegen.parallel import run_jobs
    from biped_codegen.scenarios import ScenarioError, get_scenario

    overrides = dict(overrides or {})
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise FamilyError(f"workers: must be an integer >= 1, got {workers!r}")
    if t_max is not None and not (math.isfinite(t_max) and t_max > 0):
        raise FamilyError(f"t_max: must be finite and > 0 (s), got {t_max!r}")
    chosen = members()
    if only is not None:
        known = {label for _, label, _ in chosen}
        unknown = [x for x in only if x not in known]
        if unknown:
            raise FamilyError(f"only: unknown members {unknown}; known: {sorted(known)}")
        chosen = [m for m in chosen if m[1] in only]
        if not chosen:
            raise FamilyError("only: no member chosen")
    jobs = []
    for _, label, sc in chosen:
        if t_max is not None:
            sc["t_max"] = t_max
        try:
            sc = apply_overrides(sc, overrides)
            get_scenario({**sc, "name": label})
        except ScenarioError as exc:
            raise FamilyError(f"--set: {exc} (member {label!r})") from None
        except (ValueError, TypeError) as exc:  # a path through a non-table, a bad value
            raise FamilyError(f"--set {exc} (overrides {overrides})") from None
        jobs.append((label, sc))
    say = progress or (lambda _line: None)
    t0 = time.perf_counter()
    say(f"family: {len(jobs)} runs ...")
    batch = run_jobs(_run, jobs, scheduler=scheduler, workers=workers, progress=say,
                     label="runs", journal=journal)
    rows = []
    for (group, label, _), out in zip(chosen, batch.outcomes, strict=True):
        s = out.value if out.ok else None
        rows.append({"group": group, "label": label,
                     "lines": _LINES[group](s if s is not None else _FAILED),
                     "summary": {k: _finite_or_none((s or {}).get(k)) for k in _KEPT},
                     "error": out.error, "worker": out.worker})
    return FamilyResult(overrides, rows, batch.workers, time.perf_counter() - t0,
                        batch.scheduler)
