"""The hybrid plant's contact checks: the CoP sign, each violation kind ending a strict run on
its own, the episodes an ideal run counts, lift-off refusals, the impact check, and the speed
with the checks on.

Conventions (``biped_codegen.plant``): Fy is the ground's vertical force on the base foot
(positive up), tau1 the total stance-ankle torque, the CoP -tau1/Fy relative to the ankle,
on the sole iff -toe Fy <= tau1 <= heel Fy. Every run is at most a few hundred milliseconds.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from biped_codegen.joints import joint_torque
from biped_codegen.log import Log
from biped_codegen.params import default_params
from biped_codegen.plant import (
    CONE_FACTOR,
    CONTACT_KINDS,
    COP_MARGIN_M,
    LIFT_MIN_NORMAL_N,
    LIFTOFF_MAX_REAR_LOAD_N,
    PENETRATION_DEPTH_M,
    Plant,
    PlantConfig,
    cop_violation,
    force_violations,
    impact_violation,
)
from biped_codegen.poses import start_pose
from biped_codegen.types import Phase

ZERO = np.zeros(5)
STRICT = PlantConfig(contact_check="strict")
#: A foot the CoP check cannot fault (1 m of heel and toe) and a ground that cannot slip.
BIG_FOOT = replace(default_params(), heel=1.0, toe=1.0)
NO_SLIP = 1e9
#: Heel and toe as issue 13 proposes them.
FOOT = replace(default_params(), heel=0.05, toe=0.20)


def static_dsp(plant: Plant, theta: np.ndarray, lam=(0.0, None)) -> np.ndarray:
    """DSP torques holding theta at rest with the rear-foot force lam (N; lam_y None: half the
    weight)."""
    m, p, tp = plant.model, plant.p_true, plant.true_params
    lam = np.array([lam[0], tp.total_mass * tp.gravity / 2 if lam[1] is None else lam[1]])
    return joint_torque(m.G(theta, p) - m.tip_jacobian(theta, p).T @ lam)


def base_force(plant: Plant, theta, dtheta, u, phase: str) -> np.ndarray:
    """(Fx, Fy) on the base foot at a state with u held, N (the model's own dynamics)."""
    m, p = plant.model, plant.p_true
    if phase == "SSP":
        acc, lam = m.forward_dynamics(theta, dtheta, u, p), np.zeros(2)
    else:
        acc, lam = m.dsp_dynamics(theta, dtheta, u, p)
    return m.base_reaction(theta, dtheta, acc, p, lam)


def with_cop(plant: Plant, theta, u, x_cop: float) -> np.ndarray:
    """u with u1 chosen so that the base foot's CoP is at x_cop (m from the ankle) at rest in
    DSP at theta: Fy is affine in u1, Fy = a + b u1, and -u1 = x_cop Fy."""
    u = np.array(u, dtype=float)
    e1 = np.array([1.0, 0, 0, 0, 0])
    a = base_force(plant, theta, ZERO, u - u[0] * e1, "DSP")[1]
    b = base_force(plant, theta, ZERO, u - u[0] * e1 + e1, "DSP")[1] - a
    u[0] = -x_cop * a / (1.0 + x_cop * b)
    return u


def run(plant: Plant, n: int, u=ZERO) -> None:
    for _ in range(n):
        plant.step(u)
        if plant.fall is not None:
            break


# -- the conventions ---------------------------------------------------------------------------
def test_cop_sign_positive_ankle_torque_tips_forward_and_moves_the_cop_to_the_heel():
    """A positive tau1 drives the stance shank clockwise (theta1'' up, the knee forward) and
    puts the CoP behind the ankle (toward the heel, x < 0); a braking tau1 < 0 puts it toward
    the toe. The logged cop is -tau1/Fy, and the sole check is -toe Fy <= tau1 <= heel Fy."""
    plant = Plant(FOOT, config=PlantConfig(contacts=False))
    m, p = plant.model, plant.p_true
    theta = start_pose()
    u0 = static_dsp(plant, theta)
    du = np.array([20.0, 0, 0, 0, 0])
    ssp0 = m.forward_dynamics(theta, ZERO, u0, p)
    ssp1 = m.forward_dynamics(theta, ZERO, u0 + du, p)
    dsp0, _ = m.dsp_dynamics(theta, ZERO, u0, p)
    dsp1, _ = m.dsp_dynamics(theta, ZERO, u0 + du, p)
    # clockwise on the stance shank; at rest the knee (x = l1 sin theta1) moves forward
    assert ssp1[0] > ssp0[0] and dsp1[0] > dsp0[0] and np.cos(theta[0]) > 0
    for tau1 in (u0[0] + 20.0, u0[0] - 20.0):
        u = u0.copy()
        u[0] = tau1
        plant.reset(theta, ZERO, "DSP")
        plant.step(u)
        a = plant.log.arrays()
        # the row at the interval end: tau1 is u1 (no disturbance), Fy that row's
        assert a["cop"][-1] == pytest.approx(-tau1 / a["reaction"][-1, 1], rel=1e-12)
    # The sign of the check itself: tau1 = +d Fy puts the CoP at -d (behind the ankle).
    fy = 300.0
    assert not cop_violation(0.05 * fy, fy, heel=0.05, toe=0.2)  # at the heel
    assert cop_violation((0.05 + COP_MARGIN_M + 1e-4) * fy, fy, heel=0.05, toe=0.2)
    assert not cop_violation(-0.2 * fy, fy, heel=0.05, toe=0.2)  # braking: at the toe
    assert cop_violation(-(0.2 + COP_MARGIN_M + 1e-4) * fy, fy, heel=0.05, toe=0.2)
    assert cop_violation(1.0, 0.0, 0.05, 0.2) and not cop_violation(0.0, -0.5, 0.05, 0.2)


def test_cop_of_a_positive_ankle_torque_is_behind_the_ankle_in_the_plant():
    """In the running plant: the base foot's CoP from a positive tau1 is negative (heel side)
    and from a braking tau1 positive (toe side), in the log and in the strict check."""
    for sign in (+1.0, -1.0):
        plant = Plant(FOOT, config=replace(STRICT, mu=NO_SLIP))
        theta = start_pose()
        u = with_cop(plant, theta, static_dsp(plant, theta), -sign * 0.03)
        fy = base_force(plant, theta, ZERO, u, "DSP")[1]
        assert np.sign(u[0]) == sign and u[0] / fy == pytest.approx(sign * 0.03)
        plant.reset(theta, ZERO, "DSP")
        plant.step(u)
        cop = plant.log.arrays()["cop"][-1]
        assert plant.fall is None
        assert np.sign(cop) == -sign and abs(cop) == pytest.approx(0.03, abs=0.015)


def test_tolerances_are_the_named_constants():
    assert (LIFT_MIN_NORMAL_N, CONE_FACTOR, COP_MARGIN_M, PENETRATION_DEPTH_M,
            LIFTOFF_MAX_REAR_LOAD_N) == (-1.0, 1.01, 1e-3, 1e-3, 1.0)
    assert CONTACT_KINDS == ("lift", "slip", "cop", "impact", "penetration")
    f = force_violations([0.0, 0.0, 80.0, 81.0, 1.0], [-0.9, -1.1, 100.0, 100.0, 0.0], 0.8)
    assert f["lift"].tolist() == [False, True, False, False, False]
    assert f["slip"].tolist() == [False, False, False, True, True]  # 81 > 1.01 * 0.8 * 100
    assert impact_violation([0.0, -1e-3], 0.8) and not impact_violation([0.8, 1.0], 0.8)
    assert impact_violation([0.9, 1.0], 0.8)


# -- strict: each kind ends the run ------------------------------------------------------------
def check_contact_fall(plant: Plant, kind: str, foot: str) -> float:
    """The run ended as a contact fall naming kind and foot, with its time in the fall, the
    event, first_contact_violation and the last log row; returns that time."""
    fall = plant.fall
    assert fall is not None and fall.reason.startswith(f"contact {kind} at the {foot} foot"), fall
    v = plant.validity
    assert v.first_contact_violation == {"t": fall.t, "kind": kind, "foot": foot}
    assert v.contact_violations[kind] >= 1
    ev = [e for e in plant.log.events if e["kind"] == "fall"]
    assert len(ev) == 1 and ev[0]["contact_kind"] == kind and ev[0]["foot"] == foot
    assert plant.log.arrays()["t"][-1] == fall.t == plant.state.t
    with pytest.raises(RuntimeError, match="fell"):
        plant.step(ZERO)
    return fall.t


def test_strict_ends_the_run_at_a_pulling_force_and_the_log_is_saved_up_to_it(tmp_path):
    """Standing in DSP, then from t = 0.06 s a knee torque pulls the body down faster than
    gravity: the ground would have to pull the base foot (Fy < -1 N). Strict ends the run at
    that sub-step as "contact lift at the base foot" (slip and cop, violated in the same
    sub-step since the unloaded sole transmits nothing, are counted but "lift" is named);
    the log up to it is saved and loads back; ideal goes on and counts the episode."""
    theta = start_pose()
    runs = {}
    for mode in ("strict", "ideal"):
        plant = Plant(BIG_FOOT, config=PlantConfig(contact_check=mode, mu=NO_SLIP))
        u = static_dsp(plant, theta)
        plant.reset(theta, ZERO, "DSP")
        for k in range(5 if mode == "ideal" else 6):
            plant.step(u + (np.array([0.0, -100.0, 0, 0, 0]) if k >= 3 else 0.0))
            if plant.fall is not None:
                break
        runs[mode] = plant
    plant = runs["strict"]
    h = plant.config.h
    t = check_contact_fall(plant, "lift", "base")
    assert t == pytest.approx(0.06 + h, abs=1e-12)
    assert "normal force" in plant.fall.reason
    v = plant.validity
    assert v.contact_violations == {"lift": 1, "slip": 1, "cop": 1, "impact": 0,
                                    "penetration": 0}
    a = plant.log.arrays()
    assert a["reaction"][-1, 1] < LIFT_MIN_NORMAL_N < a["reaction"][-2, 1]
    plant.log.save(tmp_path)
    back = Log.load(tmp_path).arrays()
    assert np.array_equal(back["t"], a["t"]) and back["t"][-1] == t
    ideal = runs["ideal"]
    assert ideal.fall is None and ideal.state.t == pytest.approx(0.1)
    assert ideal.validity.first_contact_violation["t"] == t
    assert ideal.validity.contact_violations["lift"] == 1
    assert ideal.log.arrays()["reaction"][-1, 1] < LIFT_MIN_NORMAL_N  # still pulling


def test_strict_slip_alone():
    """Standing with 30 N of horizontal force at the feet and mu = 0.05: beyond the cone at
    once (30 > 1.01 * 0.05 * ~400 N)."""
    plant = Plant(BIG_FOOT, config=replace(STRICT, mu=0.05))
    theta = start_pose()
    u = static_dsp(plant, theta, lam=(30.0, None))
    plant.reset(theta, ZERO, "DSP")
    run(plant, 3, u)
    assert check_contact_fall(plant, "slip", "base") == pytest.approx(plant.config.h)
    # both feet slip at that sub-step (the base is named first): one episode each
    assert plant.validity.contact_violations["slip"] == 2
    assert {e["foot"] for e in plant.validity.contact_episodes} == {"base", "rear"}
    # the same stance on mu = 0.8 is fine
    ok = Plant(BIG_FOOT, config=STRICT)
    ok.reset(theta, ZERO, "DSP")
    run(ok, 3, u)
    assert ok.fall is None and sum(ok.validity.contact_violations.values()) == 0


def test_strict_cop_alone_past_the_heel_and_past_the_toe():
    """tau1 = 0.06 Fy puts the CoP 6 cm behind the ankle, past a 5 cm heel (and its 1 mm
    margin); -0.21 Fy 21 cm ahead, past a 20 cm toe; -0.15 Fy and 0.045 Fy are on the sole."""
    theta = start_pose()
    for x_cop, falls in ((-0.06, True), (0.21, True), (0.15, False), (-0.045, False)):
        plant = Plant(FOOT, config=replace(STRICT, mu=NO_SLIP))
        u = with_cop(plant, theta, static_dsp(plant, theta), x_cop)
        plant.reset(theta, ZERO, "DSP")
        run(plant, 1, u)
        if falls:
            check_contact_fall(plant, "cop", "base")
        else:
            assert plant.fall is None


def test_strict_penetration_alone():
    """SSP from the start pose with the other foot on the ground behind and no torque: the
    swing tip sinks; 1 mm below the ground it is a violation (before the 3 mm at which the
    plant would set it down)."""
    plant = Plant(BIG_FOOT, config=replace(STRICT, mu=NO_SLIP))
    plant.reset(start_pose(), ZERO, "SSP")
    run(plant, 5)
    check_contact_fall(plant, "penetration", "swing")
    tip = plant.model.points(plant.state.theta, plant.p_true)["swing_tip"][1]
    assert -PENETRATION_DEPTH_M - 1e-3 < tip < -PENETRATION_DEPTH_M


def test_strict_impact_ends_the_run_before_the_impact():
    """A swing foot dropped ahead lands: the pinned base foot would need a negative (pulling)
    impulse to stay down (M dv_com - the landing impulse), so strict ends the run at the
    touchdown with the state before the impact (SSP, no step); ideal lands and counts it."""
    pose = start_pose(hip=(0.0, 0.7), rear_foot=(0.12, 0.03))
    plant = Plant(BIG_FOOT, config=replace(STRICT, mu=NO_SLIP))
    plant.reset(pose, ZERO, "SSP")
    run(plant, 20)
    t = check_contact_fall(plant, "impact", "base")
    assert plant.state.phase is Phase.SSP and plant.state.steps == 0
    assert "impulse" in plant.fall.reason
    tip = plant.model.points(plant.state.theta, plant.p_true)["swing_tip"][1]
    assert abs(tip) < 1e-6  # at the located touchdown
    m, p, s = plant.model, plant.p_true, plant.state
    dth_plus, imp = m.impact_impulse(s.theta, s.dtheta, p)
    dv = m.com_velocity(s.theta, dth_plus, p) - m.com_velocity(s.theta, s.dtheta, p)
    base_imp = plant.true_params.total_mass * dv - imp
    assert base_imp[1] < 0.0
    ideal = Plant(BIG_FOOT, config=PlantConfig(mu=NO_SLIP))
    ideal.reset(pose, ZERO, "SSP")
    run(ideal, 20)
    td = [e for e in ideal.log.events if e["kind"] == "touchdown"]
    assert td and td[0]["t"] == pytest.approx(t, abs=1e-9)
    assert ideal.validity.contact_violations["impact"] >= 1
    assert {"t": td[0]["t"], "kind": "impact", "foot": "base"} in [
        {k: e[k] for k in ("t", "kind", "foot")} for e in ideal.validity.contact_episodes]


# -- ideal: episodes -------------------------------------------------------------------------
def test_ideal_counts_episodes_not_substeps():
    """A CoP past the heel for three intervals, on the sole for one, past it again for one:
    two episodes (the first spans three compiled calls), with their first and last sub-step
    times; the run goes on."""
    theta = start_pose()
    plant = Plant(FOOT, config=PlantConfig(mu=NO_SLIP))
    u = static_dsp(plant, theta)
    bad, good = with_cop(plant, theta, u, -0.1), with_cop(plant, theta, u, 0.05)
    plant.reset(theta, ZERO, "DSP")
    h = plant.config.h
    for uk in (bad, bad, bad, good, bad):
        plant.step(uk)
    assert plant.fall is None
    v = plant.validity
    assert v.contact_violations["cop"] == 2, v.contact_episodes
    cops = [e for e in v.contact_episodes if e["kind"] == "cop"]
    assert cops[0]["t"] == pytest.approx(h) and cops[0]["t_end"] == pytest.approx(0.06)
    assert cops[1]["t"] == pytest.approx(0.08 + h) and cops[1]["t_end"] == pytest.approx(0.1)
    assert v.first_contact_violation == {"t": cops[0]["t"], "kind": "cop", "foot": "base"}
    assert v.max_cop_excursion > 0.04


# -- lift-off ----------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["ideal", "strict"])
def test_liftoff_refused_while_the_rear_foot_is_loaded(mode):
    """A lift-off request with 50 N on the rear foot: strict refuses it (DSP goes on, the
    refusal is counted and logged); ideal lifts. Both record the load. With 0.5 N on the rear
    foot strict lifts too."""
    theta = start_pose()
    plant = Plant(BIG_FOOT, config=PlantConfig(contact_check=mode, mu=NO_SLIP))
    u = static_dsp(plant, theta, lam=(0.0, 50.0))
    plant.reset(theta, ZERO, "DSP")
    plant.step(u)
    meas = plant.step(u, lift_off=True)
    v = plant.validity
    assert v.max_liftoff_rear_load == pytest.approx(50.0, abs=0.5)
    if mode == "strict":
        assert meas.phase is Phase.DSP and plant.state.rear_x is not None
        assert v.liftoff_refusals == 1
        (ev,) = [e for e in plant.log.events if e["kind"] == "lift-off-refused"]
        assert ev["rear_load"] == pytest.approx(50.0, abs=0.5)
        assert not [e for e in plant.log.events if e["kind"] == "lift-off"]
        plant.step(u, lift_off=True)
        assert v.liftoff_refusals == 2 and plant.fall is None
    else:
        assert meas.phase is Phase.SSP and v.liftoff_refusals == 0
    light = Plant(BIG_FOOT, config=PlantConfig(contact_check=mode, mu=NO_SLIP))
    u = static_dsp(light, theta, lam=(0.0, 0.5))
    light.reset(theta, ZERO, "DSP")
    assert light.step(u, lift_off=True).phase is Phase.SSP
    assert light.validity.liftoff_refusals == 0


# -- the configuration -------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("contact_check", "lenient", "plant.contact_check"),
        ("engine", "bullet", "plant.engine"),
        ("delay_s", -0.001, "plant.delay_s"),
        ("delay_s", 0.0001, "plant.delay_s: must be a whole number of sub-steps"),
        ("mu", -0.1, "plant.mu"),
        ("mujoco_timestep", 0.0, "plant.mujoco_timestep"),
        ("mujoco_timestep", 0.05, "plant.mujoco_timestep"),
        ("foot_mass", 0.0, "plant.foot_mass"),
        ("foot_mass", float("nan"), "plant.foot_mass"),
    ],
)
def test_config_rejects_bad_values_by_key(key, value, match):
    with pytest.raises(ValueError, match=match):
        PlantConfig(**{key: value})


# -- speed -------------------------------------------------------------------------------------
def _standing_rate(plant: Plant, u: np.ndarray, theta: np.ndarray) -> float:
    """Simulated seconds per wall second over 0.5 s of DSP standing (one run of 25 steps)."""
    plant.reset(theta, ZERO, "DSP")
    t0 = time.perf_counter()
    for _ in range(25):
        plant.step(u)
    return 0.5 / (time.perf_counter() - t0)


def test_strict_checks_cost_little_and_the_plant_beats_real_time():
    """0.5 s of DSP standing, strict (every check ends the run) against ideal (checks counted),
    interleaved and best of five each, so that a loaded machine slows both alike: strict costs
    at most 1.5x ideal. The absolute floor (5x real time) only catches a regression of an
    order of magnitude; the figures themselves are ``make bench``'s (50x there)."""
    theta = start_pose()
    strict = Plant(BIG_FOOT, config=replace(STRICT, mu=NO_SLIP))
    ideal = Plant(BIG_FOOT, config=PlantConfig(mu=NO_SLIP))
    u = static_dsp(strict, theta)
    for plant in (strict, ideal):  # warm up
        plant.reset(theta, ZERO, "DSP")
        plant.step(u)
    best = {"strict": 0.0, "ideal": 0.0}
    for _ in range(5):
        for name, plant in (("strict", strict), ("ideal", ideal)):
            best[name] = max(best[name], _standing_rate(plant, u, theta))
    assert strict.fall is None and sum(strict.validity.contact_violations.values()) == 0
    assert best["ideal"] / best["strict"] <= 1.5, best
    assert best["strict"] >= 5.0, f"{best['strict']:.1f}x real time"
