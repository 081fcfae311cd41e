"""Each fall criterion of the plant on its own, and a diverged run's summary and saved output.

Every run switches all fall criteria off but the one under test (thresholds out of reach), so
the fall's reason can only be that one; the criterion's quantity is then recomputed from the
compiled model at the fall state (crossed) and at the sensor sample before it (not crossed),
and (where the criterion has a threshold) the same run with it out of reach too does not fall.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from biped_codegen.control import ControllerConfig
from biped_codegen.disturbances import Push
from biped_codegen.joints import joint_torque
from biped_codegen.log import Log
from biped_codegen.params import default_params
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.results import Result, summarize

ZERO = np.zeros(5)
#: Every fall criterion out of reach.
OFF = PlantConfig(fall_hip_height=-10.0, fall_torso_deg=1e4, fall_scuff_depth=10.0,
                  negative_force_time=1e3)
DROP_BEHIND = {"hip": (0.0, 0.7), "rear_foot": (-0.12, 0.03)}


def simulate(config: PlantConfig, theta, dtheta, phase: str, n: int = 40) -> tuple[Plant, list]:
    plant = Plant(config=config)
    ms = [plant.reset(theta, dtheta, phase)]
    for _ in range(n):
        ms.append(plant.step(ZERO))
        if plant.fall is not None:
            break
    return plant, ms


def points(plant: Plant, theta) -> dict:
    return plant.model.points(np.asarray(theta), plant.p_true)


def check_fall(plant: Plant, ms: list, reason: str) -> tuple[np.ndarray, np.ndarray]:
    """The one fall, with the given reason, where the run stopped; returns the theta of the
    fall state and of the sensor sample before it."""
    fall = plant.fall
    assert fall is not None and fall.reason == reason, fall
    assert fall.last_finite_state is None
    falls = [e for e in plant.log.events if e["kind"] == "fall"]
    assert len(falls) == 1 and falls[0]["t"] == fall.t and falls[0]["reason"] == reason
    assert plant.state.t == fall.t and ms[-1].t == fall.t
    samples = np.concatenate([m.samples.theta for m in ms])
    times = np.concatenate([m.samples.t for m in ms])
    assert times[-1] == fall.t and times[-2] < fall.t
    return plant.state.theta, samples[-2]


def test_hip_below_its_height():
    """DSP without torque sinks; the fall comes when the hip passes 2 cm below its start."""
    theta0 = start_pose()
    plant0 = Plant()
    limit = float(points(plant0, theta0)["hip"][1]) - 0.02
    cfg = replace(OFF, fall_hip_height=limit)
    plant, ms = simulate(cfg, theta0, ZERO, "DSP")
    at, before = check_fall(plant, ms, f"hip below {limit} m")
    assert points(plant, at)["hip"][1] < limit <= points(plant, before)["hip"][1]
    plant, _ = simulate(OFF, theta0, ZERO, "DSP", n=len(ms))
    assert plant.fall is None


def test_torso_tilted_past_its_angle():
    """DSP with the torso swinging at 3 rad/s (the rear foot stays at rest: theta3 does not
    move it); the fall comes as |theta3| passes 10 deg."""
    theta0 = start_pose()
    dtheta = np.array([0.0, 0.0, 3.0, 0.0, 0.0])
    cfg = replace(OFF, fall_torso_deg=10.0)
    plant, ms = simulate(cfg, theta0, dtheta, "DSP")
    at, before = check_fall(plant, ms, "torso tilted past 10.0 deg")
    assert abs(at[2]) > math.radians(10.0) >= abs(before[2])
    plant, _ = simulate(OFF, theta0, dtheta, "DSP", n=len(ms))
    assert plant.fall is None


def test_a_link_point_touches_the_ground():
    """SSP without torque collapses; with the other criteria off it goes on until a knee,
    the hip or the torso top reaches the ground."""
    theta0 = start_pose()
    plant, ms = simulate(OFF, theta0, ZERO, "SSP")
    at, before = check_fall(plant, ms, "a link point touched the ground")

    def lowest(theta):
        p = points(plant, theta)
        return min(p[k][1] for k in ("knee1", "hip", "torso_top", "knee2"))

    assert lowest(at) < 0.0 <= lowest(before)  # (no threshold to move: the ground is 0)


def test_swing_foot_through_the_ground():
    """Contacts off: a swing foot dropped behind the base foot sinks through the ground; the
    fall comes as it passes 2 cm below it."""
    theta0 = start_pose(**DROP_BEHIND)
    cfg = replace(OFF, contacts=False, fall_scuff_depth=0.02)
    plant, ms = simulate(cfg, theta0, ZERO, "SSP")
    at, before = check_fall(plant, ms, "swing foot more than 0.02 m below the ground")
    assert points(plant, at)["swing_tip"][1] < -0.02 <= points(plant, before)["swing_tip"][1]
    assert plant.validity.scuff_samples > 0
    plant, _ = simulate(replace(OFF, contacts=False), theta0, ZERO, "SSP", n=len(ms))
    assert plant.fall is None


def test_contact_force_negative_for_too_long():
    """The timer on its own: with ``reaction_slack`` = -1e5 N every reaction counts as
    negative, so a DSP at rest falls once negative_force_time (0.05 s) has run out."""
    cfg = replace(OFF, negative_force_time=0.05, reaction_slack=-1e5)
    plant, ms = simulate(cfg, start_pose(), ZERO, "DSP")
    check_fall(plant, ms, "contact force negative for > 0.05 s")
    h = plant.config.h
    assert 0.05 < plant.fall.t <= 0.05 + h + 1e-12
    cfg = replace(cfg, negative_force_time=0.1)  # the same run, a longer allowance
    plant, _ = simulate(cfg, start_pose(), ZERO, "DSP", n=len(ms))
    assert plant.fall is None


# -- diverged --------------------------------------------------------------------------------
def _stand_ins():
    sc = SimpleNamespace(name="diverged", description="a 1e9 rad/s push",
                         controller=ControllerConfig(), raw={"name": "diverged"})
    ctrl = SimpleNamespace(stats={"failures": 0, "max_iter": 0, "solves": 0,
                                  "inner_clipped": 0},
                           timing=lambda: {"control_step": {"median": 1.0}})
    return sc, ctrl


def test_diverged_run_is_summarized_and_saved(tmp_path):
    """A push of 1e9 rad/s: the run ends as a fall "diverged"; its summary names the reason,
    the time and the last finite state, is plain JSON (no NaN), and the run saves with its
    log."""
    plant = Plant(disturbances=[Push(t=0.04, dtheta3_deg=0.0, ddtheta3=1e9)])
    plant.reset(start_pose(), ZERO, "DSP")
    for _ in range(10):
        plant.step(ZERO)
        if plant.fall is not None:
            break
    assert plant.fall.reason == "diverged"
    sc, ctrl = _stand_ins()
    summary = summarize(sc, plant, ctrl, "fall", None, 0.0)
    text = json.dumps(summary, allow_nan=False)
    assert summary["fell"] is True and summary["fall_reason"] == "diverged"
    assert summary["fall_time_s"] == plant.fall.t and summary["end_reason"] == "fall"
    last = summary["last_finite_state"]
    assert last["t_s"] == plant.fall.t and last["phase"] in ("SSP", "DSP")
    assert last["theta_rad"] == plant.fall.last_finite_state.theta.tolist()
    assert last["dtheta_rad_s"] == plant.fall.last_finite_state.dtheta.tolist()
    assert all(math.isfinite(v) for v in last["theta_rad"] + last["dtheta_rad_s"])
    ev = next(e for e in summary["events"] if e["kind"] == "fall")
    assert ev["reason"] == "diverged" and ev["non_finite_at"] > plant.fall.t
    folder = Result(sc, summary, plant.log).save(tmp_path / "run")
    assert json.loads((folder / "summary.json").read_text()) == json.loads(text)
    log = Log.load(folder)
    assert len(log) == len(plant.log) and log.arrays()["t"][-1] == plant.fall.t
    assert np.all(np.isfinite(log.arrays()["theta"]))


@pytest.mark.parametrize("falls", [True, False])
def test_divergence_ends_the_run_with_or_without_the_fall_criteria(falls):
    plant = Plant(config=PlantConfig(contacts=False, falls=falls))
    plant.reset(start_pose(), ZERO, "SSP")
    plant.step(np.full(5, 1e300))
    assert plant.fall is not None and plant.fall.reason == "diverged"


def test_strict_contact_fall_is_summarized_and_saved(tmp_path):
    """Strict: the base foot pulled (a knee torque accelerates the body down faster than
    gravity from t = 0.06 s) ends the run; the summary names the kind, the foot and the time
    (fall and first_contact_violation), carries the contact figures, and the run saves with
    its log up to the fall."""
    theta = start_pose()
    plant = Plant(replace(default_params(), heel=1.0, toe=1.0),
                  config=PlantConfig(contact_check="strict", mu=1e9))
    m, p, tp = plant.model, plant.p_true, plant.true_params
    lam = np.array([0.0, tp.total_mass * tp.gravity / 2])  # standing, half on each foot
    u = joint_torque(m.G(theta, p) - m.tip_jacobian(theta, p).T @ lam)
    plant.reset(theta, ZERO, "DSP")
    for k in range(6):
        plant.step(u + (np.array([0.0, -100.0, 0, 0, 0]) if k >= 3 else 0.0))
        if plant.fall is not None:
            break
    sc, ctrl = _stand_ins()
    summary = summarize(sc, plant, ctrl, "fall", None, 0.0)
    text = json.dumps(summary, allow_nan=False)
    assert summary["fell"] and summary["fall_reason"].startswith("contact lift at the base foot")
    t = summary["fall_time_s"]
    assert summary["first_contact_violation"] == {"t": t, "kind": "lift", "foot": "base"}
    assert summary["plant"] == "hybrid" and summary["contact_check"] == "strict"
    assert summary["contact_violations"]["lift"] == 1 and summary["delay_s"] == 0.0
    assert summary["max_foot_slip_m"] == 0.0 and summary["liftoff_refusals"] == 0
    folder = Result(sc, summary, plant.log).save(tmp_path / "run")
    assert json.loads((folder / "summary.json").read_text()) == json.loads(text)
    log = Log.load(folder)
    assert len(log) == len(plant.log) and log.arrays()["t"][-1] == t
