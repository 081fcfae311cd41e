"""Results of a run: the summary (an interface: its keys are named in the issues), the log,
and atomic saving of an output directory."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biped_codegen.log import Log
from biped_codegen.outputs import json_clean, write_atomic, write_folder_atomic


def _steady_window(t, alpha_vals, touchdowns) -> tuple[float, float] | None:
    """From the second touchdown until alpha first drops below 0.95 after it."""
    if len(touchdowns) < 2:
        return None
    t0 = touchdowns[1]
    after = np.nonzero((t > t0) & (alpha_vals < 0.95))[0]
    t1 = float(t[after[0]]) if after.size else float(t[-1])
    return (t0, t1) if t1 > t0 else None


def summarize(sc, plant, ctrl, end_reason: str, rest_since: float | None, wall: float) -> dict:
    """The run's summary.json content (SI units; angles in degrees at this edge, except the
    ``last_finite_state`` of a diverged run, in rad and rad/s).

    Needs ``sc.name``, ``sc.description``, ``sc.controller`` (``paper`` for alpha,
    ``solver.method``, ``architecture``), ``plant.log``, ``plant.validity``, ``plant.fall``,
    ``ctrl.stats`` and ``ctrl.timing()``."""
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged run's last row: to None
        return _summarize(sc, plant, ctrl, end_reason, rest_since, wall)


def _summarize(sc, plant, ctrl, end_reason: str, rest_since: float | None, wall: float) -> dict:
    from biped_codegen.control.support import alpha

    a = plant.log.arrays()
    t = a["t"]
    com_x = a["com"][:, 0]
    alpha_vals = np.asarray(alpha(com_x - com_x[0], sc.controller.paper)).ravel()
    tds = [e for e in plant.log.events if e["kind"] == "touchdown"]
    td_times = [e["t"] for e in tds]
    window = _steady_window(t, alpha_vals, td_times)
    steady = None
    if window is not None:
        i0, i1 = np.searchsorted(t, window[0]), np.searchsorted(t, window[1])
        i1 = min(i1, len(t) - 1)
        if t[i1] > t[i0]:
            steady = float((com_x[i1] - com_x[i0]) / (t[i1] - t[i0]))
    steady_steps = [e["step_length"] for e in tds
                    if window is not None and window[0] <= e["t"] <= window[1]]
    v = plant.validity
    timing = ctrl.timing()
    summary: dict[str, Any] = {
        "scenario": sc.name,
        "description": sc.description,
        "fell": plant.fall is not None,
        "fall_reason": plant.fall.reason if plant.fall else None,
        "fall_time_s": plant.fall.t if plant.fall else None,
        "end_reason": end_reason,
        "ended_at_rest": end_reason == "rest",
        "rest_since_s": rest_since,
        "distance_m": float(com_x[-1] - com_x[0]),
        "final_com_speed_mps": float(a["dcom"][-1, 0]),
        "steady_speed_mps": steady,
        "steady_window_s": list(window) if window else None,
        "steps": len(tds),
        "step_lengths_m": [float(e["step_length"]) for e in tds],
        "steady_step_lengths_m": [float(s) for s in steady_steps],
        "duration_s": float(t[-1]),
        "max_abs_torque_nm": float(np.abs(a["u"]).max()),
        "torque_saturated_fraction": float(np.mean(np.any(np.abs(a["u"]) >= 299.999, axis=1))),
        "torso_deg": [float(np.degrees(a["theta"][:, 2].min())),
                      float(np.degrees(a["theta"][:, 2].max()))],
        "hip_height_m": [float(a["hip"][:, 1].min()), float(a["hip"][:, 1].max())],
        "min_vertical_reaction_n": v.min_vertical_reaction,
        "min_vertical_reaction_touchdown_interval_n": v.min_vertical_reaction_touchdown,
        "max_friction_ratio": v.max_friction_ratio,
        "max_cop_excursion_m": v.max_cop_excursion,
        "scuff_substeps": v.scuff_samples,
        "min_swing_tip_height_m": v.min_swing_tip_height,
        "impact_faults": v.impact_faults,
        **_contact_figures(plant),
        "solver_failures": ctrl.stats["failures"],
        "solver_max_iter": ctrl.stats["max_iter"],
        "solves": ctrl.stats["solves"],
        "inner_loop_clipped": ctrl.stats["inner_clipped"],
        "inner_loop_projected": ctrl.stats.get("inner_projected", 0),
        "inner_projection_failures": ctrl.stats.get("projection_failures", 0),
        "control_step_ms": timing["control_step"],
        "nmpc_ms": {k: val for k, val in timing.items() if k != "control_step"},
        "solver": sc.controller.solver.method,
        "architecture": sc.controller.architecture,
        "wall_s": wall,
        "events": [e for e in plant.log.events if e["kind"] != "disturbance"],
    }
    last = plant.fall.last_finite_state if plant.fall else None
    if last is not None:  # a diverged run: where it was last finite
        summary["last_finite_state"] = {"t_s": last.t, "phase": last.phase.name,
                                        "theta_rad": last.theta.tolist(),
                                        "dtheta_rad_s": last.dtheta.tolist()}
    summary.update(_observer_figures(a, td_times))
    obs = getattr(ctrl, "observer", None)  # observer.impulse_rate's held intervals
    summary["observer_impulse_times_s"] = None if obs is None else list(obs.impulse_times)
    summary.update(_push_figures(plant.log.events, tds, steady_steps))
    summary.update(_torque_content(a))
    return json_clean(summary)


def _contact_figures(plant) -> dict:
    """The contact checks' figures, the same for every plant (``plant.config`` gives the
    engine, the check mode and the delay; a stand-in without a config reads as the defaults):
    episodes per kind, the first violation {t (s), kind, foot}, every episode's
    {t, t_end (s), kind, foot} in time order, the largest slide of a loaded foot (m), the rear
    foot's largest load at a lift-off request (N) and the refused requests."""
    v = plant.validity
    cfg = getattr(plant, "config", None)
    return {
        "plant": getattr(cfg, "engine", "hybrid"),
        "contact_check": getattr(cfg, "contact_check", "ideal"),
        "delay_s": float(getattr(cfg, "delay_s", 0.0)),
        "contact_violations": dict(v.contact_violations),
        "first_contact_violation": (dict(v.first_contact_violation)
                                    if v.first_contact_violation else None),
        "contact_violation_episodes": sorted((dict(e) for e in v.contact_episodes),
                                             key=lambda e: e["t"]),
        "max_foot_slip_m": v.max_foot_slip,
        "max_liftoff_rear_load_n": v.max_liftoff_rear_load,
        "liftoff_refusals": v.liftoff_refusals,
        # MuJoCo's soft contact and real feet (None on the hybrid plant: pinned, flat feet)
        "max_penetration_m": getattr(v, "max_penetration", None),
        "max_loaded_foot_pitch_deg": getattr(v, "max_loaded_foot_pitch_deg", None),
        **_impact_figures(plant.log.events, cfg),
    }


def _impact_figures(events: list[dict], cfg) -> dict:
    """The hybrid plant's impacts (``plant.impact``; None on MuJoCo): the model, how many
    took each case ("pinned"; unilateral: "held", of them "slow_release", and "released"),
    the released rear touchdowns that swapped the legs (``steps`` counts forward touchdowns
    only; the plant's own step counter grows at these too), and every impact's impulses
    {t (s), kind, case, landing_impulse_ns, and when unilateral base_impulse_ns,
    pinned_base_impulse_ns (what holding the old base foot takes), base_velocity_mps}."""
    if getattr(cfg, "engine", "hybrid") != "hybrid":
        return {"impact_model": None, "impact_cases": None, "rear_touchdowns_relabelled": None,
                "impacts": None}
    model = getattr(cfg, "impact", "pinned")
    cases: dict[str, int] = {}
    impacts = []
    for e in events:
        if e["kind"] not in ("touchdown", "rear-touchdown"):
            continue
        case = e.get("impact_case", "pinned")
        cases[case] = cases.get(case, 0) + 1
        if e.get("slow_release"):
            cases["slow_release"] = cases.get("slow_release", 0) + 1
        row = {"t": e["t"], "kind": e["kind"], "case": case,
               "landing_impulse_ns": e.get("impulse")}
        if case != "pinned":
            row.update(base_impulse_ns=e.get("base_impulse"),
                       pinned_base_impulse_ns=e.get("pinned_base_impulse", e.get("base_impulse")),
                       base_velocity_mps=e.get("base_velocity"),
                       slow_release=bool(e.get("slow_release", False)))
        impacts.append(row)
    return {
        "impact_model": model,
        "impact_cases": cases,
        "rear_touchdowns_relabelled": sum(1 for e in events if e["kind"] == "rear-touchdown"
                                          and e.get("relabelled")),
        "impacts": impacts,
    }


def _observer_figures(a: dict, td_times: list[float]) -> dict:
    """RMS of (estimate - true disturbance) and of the truth, N m, over single support only
    (in DSP the part along J^T is carried by the ground and cannot be observed), excluding
    0.1 s after each impact."""
    if "estimate" not in a:
        return {}
    t = a["t"]
    keep = a["phase"] == 0
    for td in td_times:
        keep &= ~((t >= td) & (t < td + 0.1))
    keep &= np.all(np.isfinite(a["estimate"]), axis=1)
    if not keep.any():
        return {"observer_rms_error_nm": None, "observer_rms_truth_nm": None}
    err = a["estimate"][keep] - a["disturbance"][keep]
    return {
        "observer_rms_error_nm": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "observer_rms_truth_nm": float(np.sqrt(np.mean(np.sum(a["disturbance"][keep] ** 2,
                                                              axis=1)))),
    }


def _push_figures(events: list[dict], tds: list[dict], steady_steps: list[float]) -> dict:
    """For a run with a push: its phase and the step closed by the first touchdown after it."""
    pushes = [e for e in events if e["kind"] == "push"]
    if not pushes:
        return {}
    tp = pushes[0]["t"]
    after = [e for e in tds if e["t"] > tp]
    before = [e for e in events if e["t"] <= tp and e["kind"] in ("touchdown", "lift-off")]
    phase = "DSP" if before and before[-1]["kind"] == "touchdown" else "SSP"
    return {
        "push_time_s": tp,
        "push_phase": phase,
        "push_step_length_m": after[0]["step_length"] if after else None,
        "mean_steady_step_length_m": float(np.mean(steady_steps)) if steady_steps else None,
    }


def _torque_content(a: dict) -> dict:
    """Torque RMS (N m) and its RMS above 10 Hz (N m), per joint, from the 50 Hz log."""
    u = a["u"]
    if len(u) < 8:
        return {}
    dt = float(np.median(np.diff(a["t"])))
    spec = np.fft.rfft(u - u.mean(axis=0), axis=0)
    freq = np.fft.rfftfreq(len(u), dt)
    high = spec.copy()
    high[freq <= 10.0] = 0.0
    u_high = np.fft.irfft(high, n=len(u), axis=0)
    return {
        "torque_rms_nm": np.sqrt(np.mean(u**2, axis=0)).tolist(),
        "torque_rms_above_10hz_nm": np.sqrt(np.mean(u_high**2, axis=0)).tolist(),
    }


@dataclass
class Result:
    """A finished run: ``scenario``, ``summary`` (dict) and the plant's ``log``."""

    scenario: Any
    summary: dict
    log: Log

    def save(self, folder: str | Path) -> Path:
        """Write summary.json, log.npz, log.csv (and scenario.json) into ``folder``
        atomically: the folder is built beside it and renamed into place; files of an
        existing folder that are not rewritten (figures) are kept."""

        def fill(tmp: Path) -> None:
            self.log.save(tmp)
            write_atomic(tmp / "scenario.json",
                         json.dumps(json_clean(self.scenario.raw), indent=1).encode())
            write_atomic(tmp / "summary.json", json.dumps(self.summary, indent=1).encode())

        return write_folder_atomic(folder, fill)


def load_summary(folder: str | Path) -> dict:
    """summary.json of a saved run."""
    return json.loads((Path(folder) / "summary.json").read_text())
