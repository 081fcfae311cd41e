"""The hybrid plant: energy, touchdown, DSP statics, determinism, falls, input checks,
disturbances, the log and the sensor samples.

Conventions (see ``biped_codegen.plant``): theta1..theta5 absolute link angles from the upward
vertical, clockwise positive; actuator torques u act on phi = R theta, Q = R^T u; in DSP the
leading foot is the base and the rear foot the constrained swing tip, lambda the ground force
on it. Every scenario is a few hundred milliseconds of simulated time, so the file runs in a
few seconds.
"""

from __future__ import annotations

import csv
import math
import re

import numpy as np
import pytest

from biped_codegen.disturbances import (
    ConstantTorque,
    JointFriction,
    MeasurementNoise,
    ParameterMismatch,
    Push,
)
from biped_codegen.log import COLUMNS, Log
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.relabel import relabel
from biped_codegen.types import Phase

R = np.eye(5) - np.eye(5, k=-1)  # phi = R theta
FREE = PlantConfig(contacts=False, falls=False)  # no events, no fall stops
ZERO = np.zeros(5)
#: "Some initial velocity" for the passive runs, rad/s.
DTH0 = np.array([0.5, -0.3, 0.2, 0.8, -0.4])
#: Swing foot 3 cm above the ground, 12 cm ahead of the base, hip above the base foot.
DROP_POSE = {"hip": (0.0, 0.7), "rear_foot": (0.12, 0.03)}


def run(plant: Plant, n: int, u=ZERO, stop_at_fall: bool = True) -> list:
    """n control intervals with u held; stops early at a fall."""
    out = []
    for _ in range(n):
        out.append(plant.step(u))
        if stop_at_fall and plant.fall is not None:
            break
    return out


def energy(plant: Plant, theta, dtheta) -> tuple[np.ndarray, np.ndarray]:
    """(K, V) of the true plant, as arrays."""
    k, v = plant.model.energy(np.atleast_2d(theta), np.atleast_2d(dtheta), plant.p_true)
    return np.atleast_1d(k), np.atleast_1d(v)


def sample_arrays(measurements) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, theta, dtheta) of all sensor samples of the given measurements, in order."""
    t = np.concatenate([m.samples.t for m in measurements])
    th = np.concatenate([m.samples.theta for m in measurements])
    dth = np.concatenate([m.samples.dtheta for m in measurements])
    return t, th, dth


def dsp_tip_errors(plant: Plant, theta, dtheta, contact) -> tuple[float, float]:
    """Worst rear-foot position error (m) and velocity (m/s) over DSP states."""
    m, p = plant.model, plant.p_true
    tip = m.points(theta, p)["swing_tip"]
    jac = m.tip_jacobian(theta, p)
    vel = np.einsum("nij,nj->ni", jac, dtheta)
    return (float(np.abs(tip - contact).max()), float(np.abs(vel).max()))


def assert_logs_identical(a: Log, b: Log) -> None:
    aa, bb = a.arrays(), b.arrays()
    assert aa.keys() == bb.keys()
    for k in aa:
        assert aa[k].dtype == bb[k].dtype, k
        assert np.array_equal(aa[k], bb[k], equal_nan=True), f"log column {k!r} differs"
    assert a.events == b.events


def assert_samples_identical(ms_a, ms_b) -> None:
    assert len(ms_a) == len(ms_b)
    for x, y in zip(ms_a, ms_b, strict=True):
        assert x.t == y.t
        for name in ("t", "theta", "dtheta", "u", "phase", "steps"):
            assert np.array_equal(getattr(x.samples, name), getattr(y.samples, name)), name


# -- energy ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "start",
    [
        pytest.param((start_pose(), DTH0), id="start-pose"),
        pytest.param((np.array([0.05, 0.05, 0.0, math.pi, math.pi]), DTH0), id="upright"),
    ],
)
def test_passive_energy_is_conserved(start):
    """No friction, no contacts: |E - E0| <= 1e-7 max K over 1 s (default RK4, h = 0.5 ms),
    on the log rows and on every sensor sample."""
    theta0, dtheta0 = start
    plant = Plant(config=FREE)
    plant.reset(theta0, dtheta0, "SSP")
    ms = run(plant, 50)
    assert plant.state.t == pytest.approx(1.0)
    a = plant.log.arrays()
    k_log, v_log = energy(plant, a["theta"], a["dtheta"])
    _, th_s, dth_s = sample_arrays(ms)
    k_s, v_s = energy(plant, th_s, dth_s)
    e0 = k_log[0] + v_log[0]
    k_max = max(k_log.max(), k_s.max())
    drift_log = float(np.abs(k_log + v_log - e0).max()) / k_max
    drift_samples = float(np.abs(k_s + v_s - e0).max()) / k_max
    assert drift_log <= 1e-7, f"log rows: |dE| / max K = {drift_log:.3e} (max K {k_max:.1f} J)"
    assert drift_samples <= 1e-7, (
        f"samples: |dE| / max K = {drift_samples:.3e} (max K {k_max:.1f} J)"
    )


@pytest.mark.parametrize(
    "friction",
    [
        JointFriction(k1=0.0, k2=6.0),
        JointFriction(k1=50.0, k2=6.0),
        JointFriction(k1=50.0, k2=6.0, space="generalized"),
    ],
    ids=["viscous", "coulomb+viscous", "coulomb+viscous-absolute"],
)
def test_friction_never_adds_energy(friction):
    """With joint friction K + V never rises by more than 1e-9 |E| between sensor samples."""
    plant = Plant(disturbances=[friction], config=FREE)
    plant.reset(start_pose(), DTH0, "SSP")
    ms = run(plant, 50)
    _, th_s, dth_s = sample_arrays(ms)
    k0, v0 = energy(plant, start_pose(), DTH0)
    k, v = energy(plant, th_s, dth_s)
    e = np.concatenate((k0 + v0, k + v))
    scale = float(np.abs(e).max())
    rise = float(np.diff(e).max())
    assert rise <= 1e-9 * scale, f"energy rose by {rise:.3e} J between samples (|E| {scale:.1f})"
    assert e[-1] < e[0]  # and it really dissipates


# -- touchdown ---------------------------------------------------------------------------------
def _independent_touchdown(plant: Plant, theta0: np.ndarray) -> tuple[float, np.ndarray]:
    """Touchdown time and pre-impact state by stepping the compiled ssp_step at the plant's h
    (u = 0) up to the crossing step, then bisecting the step size on the tip height."""
    m, p, fric, h = plant.model, plant.p_true, plant.fric, plant.config.h
    step = m.fn("ssp_step")

    def advance(x, tau):
        return step(x, ZERO, p, fric, np.array([tau]))[0]

    def tip_y(x):
        return float(m.points(x[:5], p)["swing_tip"][1])

    x = np.concatenate((theta0, ZERO))
    n = 0
    while tip_y(advance(x, h)) > 0.0:
        x = advance(x, h)
        n += 1
        assert n < 2000, "no touchdown within 1 s"
    lo, hi = 0.0, h
    while hi - lo > 1e-12:
        mid = 0.5 * (lo + hi)
        if tip_y(advance(x, mid)) > 0.0:
            lo = mid
        else:
            hi = mid
    return n * h + hi, advance(x, hi)


def test_dropped_swing_leg_touchdown_impact_and_dsp():
    theta0 = start_pose(**DROP_POSE)
    plant = Plant()
    m, p = plant.model, plant.p_true
    seen = {}
    touchdown = plant._touchdown

    def spy():  # record the state just before and after the impact + relabelling
        seen["pre"] = plant.state
        touchdown()
        seen["post"] = plant.state

    plant._touchdown = spy
    plant.reset(theta0, ZERO, "SSP")
    ms = []
    while plant.fall is None and plant.state.t < 0.3:
        ms.append(plant.step(ZERO))
    events = [e for e in plant.log.events if e["kind"] == "touchdown"]
    assert len(events) == 1, plant.log.events
    ev = events[0]

    # Event time against an independent bisection on the compiled swing-tip height.
    t_ref, x_ref = _independent_touchdown(plant, theta0)
    assert abs(ev["t"] - t_ref) <= 1e-6, f"touchdown at {ev['t']!r}, bisection {t_ref!r}"
    pre, post = seen["pre"], seen["post"]
    assert pre.t == ev["t"] and pre.phase is Phase.SSP
    assert np.abs(np.concatenate((pre.theta, pre.dtheta)) - x_ref).max() <= 1e-6

    # Impact (eq. 5) in the old labels: J theta'+ = 0, and the plant used exactly that.
    dth_plus = m.impact(pre.theta, pre.dtheta, p)
    assert np.abs(m.tip_jacobian(pre.theta, p) @ dth_plus).max() <= 1e-12
    swap = relabel(pre.theta, dth_plus)
    assert np.allclose(post.theta, swap.theta, rtol=0, atol=1e-12)
    assert np.allclose(post.dtheta, swap.dtheta, rtol=0, atol=1e-12)
    assert post.phase is Phase.DSP and post.steps == 1
    assert post.base_x == pytest.approx(ev["step_length"]) and post.rear_x == 0.0
    # Kinetic energy did not rise across the impact.
    assert ev["kinetic_loss"] >= 0.0
    k_pre, _ = energy(plant, pre.theta, pre.dtheta)
    k_post, _ = energy(plant, post.theta, post.dtheta)
    assert ev["kinetic_loss"] == pytest.approx(float(k_pre[0] - k_post[0]), abs=1e-9)

    # The following DSP: the rear foot (the new swing tip) stays where it landed.
    contact = np.array([post.rear_x - post.base_x, 0.0])
    a = plant.log.arrays()
    dsp = a["phase"] == 1
    assert dsp.sum() >= 5, "the DSP after the touchdown is too short to check"
    assert np.all(a["steps"][dsp] == 1)
    pos_err, vel_err = dsp_tip_errors(plant, a["theta"][dsp], a["dtheta"][dsp], contact)
    assert pos_err <= 1e-6, f"rear foot drifted {pos_err:.3e} m (log rows)"
    assert vel_err <= 1e-6, f"rear foot moves at {vel_err:.3e} m/s (log rows)"
    world_drift = np.abs(a["swing_tip"][dsp] - [post.rear_x, 0.0]).max()
    assert world_drift <= 1e-6
    assert np.all(a["rear_x"][dsp] == post.rear_x)
    after = [mm for mm in ms if mm.phase is Phase.DSP]
    _, th_s, dth_s = sample_arrays(after)
    pos_err, vel_err = dsp_tip_errors(plant, th_s, dth_s, contact)
    assert pos_err <= 1e-6, f"rear foot drifted {pos_err:.3e} m (samples)"
    assert vel_err <= 1e-6, f"rear foot moves at {vel_err:.3e} m/s (samples)"


# -- DSP statics -------------------------------------------------------------------------------
def _static_dsp_torque(plant: Plant, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, lambda*) with half the weight on each foot: G = R^T u + J^T lambda*."""
    m, p = plant.model, plant.p_true
    weight = plant.true_params.total_mass * plant.true_params.gravity
    lam = np.array([0.0, weight / 2.0])
    u = np.linalg.solve(R.T, m.G(theta, p) - m.tip_jacobian(theta, p).T @ lam)
    return u, lam


def test_dsp_held_still_by_static_torques():
    theta0 = start_pose()
    plant = Plant()
    u, lam = _static_dsp_torque(plant, theta0)
    plant.reset(theta0, ZERO, "DSP")
    ms = run(plant, 50, u)
    assert plant.fall is None and plant.state.t == pytest.approx(1.0)
    a = plant.log.arrays()
    assert np.all(a["phase"] == 1) and plant.log.events == []
    _, th_s, dth_s = sample_arrays(ms)
    assert len(th_s) == 1000
    rate = max(np.abs(a["dtheta"]).max(), np.abs(dth_s).max())
    assert rate <= 1e-6, f"max |theta'| = {rate:.3e} rad/s"
    # Rows after the first step (the reset row is logged with u = 0, nothing applied yet).
    rows = a["reaction"][1:]
    np.testing.assert_allclose(rows[:, 2:4], np.tile(lam, (len(rows), 1)), rtol=0, atol=1e-6)
    np.testing.assert_allclose(rows[:, 0:2], np.tile(lam, (len(rows), 1)), rtol=0, atol=1e-6)
    contact = np.array([plant.state.rear_x - plant.state.base_x, 0.0])
    pos_err, vel_err = dsp_tip_errors(plant, th_s, dth_s, contact)
    assert pos_err <= 1e-6 and vel_err <= 1e-6, (pos_err, vel_err)


def test_dsp_without_torque_sinks_and_reports_reactions():
    plant = Plant()
    plant.reset(start_pose(), ZERO, "DSP")
    ms = run(plant, 10)
    assert len(ms) == 10 and all(mm.phase is Phase.DSP for mm in ms)
    a = plant.log.arrays()
    assert np.all(np.diff(a["hip"][:, 1]) < 0.0), a["hip"][:, 1]
    assert a["hip"][-1, 1] < a["hip"][0, 1] - 0.05
    reaction = a["reaction"]
    assert np.all(np.isfinite(reaction))
    assert np.all(reaction[:, 1] > 10.0) and np.all(reaction[:, 3] > 10.0)
    contact = np.array([plant.state.rear_x - plant.state.base_x, 0.0])
    _, th_s, dth_s = sample_arrays(ms)
    pos_err, vel_err = dsp_tip_errors(plant, th_s, dth_s, contact)
    assert pos_err <= 1e-6 and vel_err <= 1e-6, (pos_err, vel_err)


# -- determinism and noise ---------------------------------------------------------------------
def _disturbed_run(seed: int, noise: bool = True):
    dist = [ParameterMismatch(), JointFriction(), ConstantTorque(5.0)]
    if noise:
        dist.append(MeasurementNoise())
    plant = Plant(disturbances=dist, seed=seed)
    ms = [plant.reset(start_pose(**DROP_POSE), ZERO, "SSP")]
    ms += run(plant, 15, np.array([20.0, -10.0, 5.0, 0.0, 0.0]))
    return plant, ms


def test_same_seed_gives_bit_identical_runs():
    p1, ms1 = _disturbed_run(seed=7)
    p2, ms2 = _disturbed_run(seed=7)
    assert {e["kind"] for e in p1.log.events} >= {"disturbance", "touchdown"}
    assert_logs_identical(p1.log, p2.log)
    assert_samples_identical(ms1, ms2)


def test_noise_seed_changes_theta3_only_in_the_measurement():
    p1, ms1 = _disturbed_run(seed=7)
    p2, ms2 = _disturbed_run(seed=8)
    p0, ms0 = _disturbed_run(seed=7, noise=False)
    # The plant's truth does not depend on the noise at all.
    for p in (p1, p2):
        a, a0 = p.log.arrays(), p0.log.arrays()
        for k in a:
            assert np.array_equal(a[k], a0[k], equal_nan=True), k
        assert np.array_equal(p.state.theta, p0.state.theta)
        assert np.array_equal(p.state.dtheta, p0.state.dtheta)
    th1 = np.concatenate([m.samples.theta for m in ms1])
    th2 = np.concatenate([m.samples.theta for m in ms2])
    th0 = np.concatenate([m.samples.theta for m in ms0])
    dth1 = np.concatenate([m.samples.dtheta for m in ms1])
    dth0 = np.concatenate([m.samples.dtheta for m in ms0])
    assert np.all(th1[:, 2] != th2[:, 2]), "a different seed must change the measured theta3"
    assert np.all(th1[:, 2] != th0[:, 2]) and np.all(dth1[:, 2] != dth0[:, 2])
    others = [0, 1, 3, 4]
    assert np.array_equal(th1[:, others], th0[:, others])
    assert np.array_equal(dth1[:, others], dth0[:, others])
    # The noise has roughly the configured spread (0.1 rad, 0.32 rad/s).
    assert 0.07 < np.std(th1[:, 2] - th0[:, 2]) < 0.13
    assert 0.22 < np.std(dth1[:, 2] - dth0[:, 2]) < 0.42
    # The last measurement reads the noisy sample, the state stays true.
    assert ms1[-1].theta[2] != p1.state.theta[2]
    assert ms1[-1].theta[2] == ms1[-1].samples.theta[-1, 2]


# -- falls -------------------------------------------------------------------------------------
def test_leaning_forward_falls_and_stops():
    plant = Plant()
    plant.reset(start_pose(hip=(0.15, 0.68), rear_foot=(-0.1, 0.05)), ZERO, "SSP")
    ms = run(plant, 50)
    fall = plant.fall
    assert fall is not None and fall.reason and 0.0 < fall.t < 1.0
    falls = [e for e in plant.log.events if e["kind"] == "fall"]
    assert len(falls) == 1 and falls[0]["t"] == fall.t and falls[0]["reason"] == fall.reason
    assert plant.state.t == fall.t and ms[-1].t == fall.t
    assert plant.log.arrays()["t"][-1] == fall.t
    last = ms[-1].samples
    assert last.t[-1] == fall.t and np.all(np.diff(last.t) > 0)
    state = plant.state
    with pytest.raises(RuntimeError, match="fell"):
        plant.step(ZERO)
    assert plant.state.t == state.t and np.array_equal(plant.state.theta, state.theta)


# -- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("theta", "dtheta", "phase", "match"),
    [
        pytest.param(start_pose(rear_foot=(-0.1, 0.01)), ZERO, "DSP", "height", id="dsp-tip-up"),
        pytest.param(
            start_pose(hip=(0.05, 0.7), rear_foot=(0.1, 0.0)), ZERO, "DSP", "< 0",
            id="dsp-rear-ahead",
        ),
        pytest.param(start_pose(), np.ones(5), "DSP", "rest", id="dsp-rear-moving"),
        pytest.param(
            np.array([math.pi, math.pi, 0.0, math.pi, math.pi]), ZERO, "SSP", "below the ground",
            id="link-below-ground",
        ),
        pytest.param(
            start_pose(rear_foot=(-0.1, -0.02)), ZERO, "SSP", "swing tip", id="ssp-tip-below"
        ),
        pytest.param(start_pose(), ZERO, "TSP", "phase", id="bad-phase"),
        pytest.param(start_pose()[:4], ZERO, "SSP", "shape", id="theta-shape"),
        pytest.param(start_pose(), np.full(5, np.nan), "SSP", "NaN", id="dtheta-nan"),
    ],
)
def test_reset_rejects_bad_initial_states(theta, dtheta, phase, match):
    plant = Plant()
    with pytest.raises(ValueError, match=match) as info:
        plant.reset(theta, dtheta, phase)
    assert str(info.value)


@pytest.mark.parametrize(
    "u",
    [np.zeros(4), np.zeros((5, 1)), np.zeros(6), [0.0, 0.0, np.nan, 0.0, 0.0],
     [np.inf, 0.0, 0.0, 0.0, 0.0]],
    ids=["len4", "5x1", "len6", "nan", "inf"],
)
def test_step_rejects_bad_torques(u):
    plant = Plant()
    plant.reset(start_pose(), ZERO, "DSP")
    before = plant.state
    with pytest.raises(ValueError, match="u"):
        plant.step(u)
    after = plant.state
    assert after.t == before.t and np.array_equal(after.theta, before.theta)
    plant.step(ZERO)  # still usable


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        Plant().step(ZERO)


def test_non_finite_dynamics_end_as_a_diverged_fall():
    """Finite but absurd torques (1e300 N m) overflow inside the first RK4 sub-step: no
    exception, the run ends as a fall "diverged" at the last finite state (the start), also
    with the fall criteria off."""
    plant = Plant(config=FREE)
    theta0 = start_pose()
    plant.reset(theta0, ZERO, "SSP")
    meas = plant.step(np.full(5, 1e300))
    fall = plant.fall
    assert fall is not None and fall.reason == "diverged" and fall.t == 0.0
    last = fall.last_finite_state
    assert last.t == 0.0 and np.array_equal(last.theta, theta0)
    assert np.array_equal(last.dtheta, ZERO)
    ev = [e for e in plant.log.events if e["kind"] == "fall"]
    assert len(ev) == 1 and ev[0]["reason"] == "diverged"
    assert ev[0]["non_finite_at"] == pytest.approx(plant.config.h)
    assert meas.t == 0.0 and np.array_equal(meas.theta, theta0)
    assert np.array_equal(plant.state.theta, theta0)
    assert np.all(np.isfinite(plant.log.arrays()["theta"]))
    with pytest.raises(RuntimeError, match="diverged"):
        plant.step(ZERO)


def test_diverged_fall_reports_the_last_finite_state(tmp_path):
    """1e8 N m stays finite for some sub-steps, then overflows: the fall's time and state are
    the last finite sub-step's, checked against the compiled single step; the samples and the
    log hold finite states only and the log saves and loads."""
    u = np.full(5, 1e8)
    plant = Plant(config=FREE)
    theta0 = start_pose()
    plant.reset(theta0, ZERO, "SSP")
    meas = plant.step(u)
    # Independent: the compiled single step at the plant's h.
    m, h = plant.model, plant.config.h
    step = m.fn("ssp_step")
    x = np.concatenate((theta0, ZERO))
    k = 0
    while True:
        x_next = step(x, u, plant.p_true, plant.fric, np.array([h]))[0]
        k += 1
        if not np.all(np.isfinite(x_next)):
            break
        x = x_next
    assert k >= 3, "this torque should stay finite for at least two sub-steps"
    fall = plant.fall
    assert fall.reason == "diverged" and fall.t == pytest.approx((k - 1) * h)
    ev = next(e for e in plant.log.events if e["kind"] == "fall")
    assert ev["non_finite_at"] == pytest.approx(k * h)
    last = fall.last_finite_state
    np.testing.assert_allclose(last.theta, x[:5], rtol=1e-12, err_msg="last finite theta")
    np.testing.assert_allclose(last.dtheta, x[5:], rtol=1e-12, err_msg="last finite dtheta")
    assert plant.state.t == fall.t and meas.t == fall.t
    s = meas.samples
    assert np.all(np.isfinite(s.theta)) and np.all(np.isfinite(s.dtheta)) and s.t[-1] == fall.t
    a = plant.log.arrays()
    assert a["t"][-1] == fall.t and np.array_equal(a["theta"][-1], last.theta)
    plant.log.save(tmp_path)
    assert_logs_identical(plant.log, Log.load(tmp_path))


def test_push_of_1e9_rad_per_s_diverges_with_contacts_and_falls_on():
    """The issue's example: a 1e9 rad/s push in DSP ends as "diverged" (its state overflows
    in the first interval after it), not as one of the fall criteria or an exception."""
    theta0 = start_pose()
    plant = Plant(disturbances=[Push(t=0.04, dtheta3_deg=0.0, ddtheta3=1e9)])
    u, _ = _static_dsp_torque(plant, theta0)
    plant.reset(theta0, ZERO, "DSP")
    run(plant, 5, u)
    assert plant.fall is not None and plant.fall.reason == "diverged"
    assert 0.04 <= plant.fall.t < 0.06
    last = plant.fall.last_finite_state
    assert np.all(np.isfinite(last.theta)) and np.all(np.isfinite(last.dtheta))
    assert np.all(np.isfinite(plant.log.arrays()["theta"]))


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Push(ddtheta3=math.inf), "Push.ddtheta3"),
        (lambda: Push(t=math.nan), "Push.t"),
        (lambda: ConstantTorque(torque=math.inf), "ConstantTorque.torque"),
        (lambda: ParameterMismatch(mass_scale=0.0), "ParameterMismatch.mass_scale"),
        (lambda: MeasurementNoise(theta3_var=-1.0), "MeasurementNoise.theta3_var"),
        (lambda: MeasurementNoise(joint=6), "MeasurementNoise.joint"),
        (lambda: JointFriction(k1=-1.0), "JointFriction.k1"),
        (lambda: JointFriction(smoothing="x"), "JointFriction.smoothing"),
    ],
)
def test_disturbances_reject_bad_values_by_name(make, match):
    with pytest.raises(ValueError, match=re.escape(match)):
        make()


# -- disturbances ------------------------------------------------------------------------------
U_TEST = np.array([5.0, -3.0, 2.0, 4.0, 1.0])


def test_constant_torque_is_joint_space_and_logged():
    tau = 30.0
    q = R.T @ np.full(5, tau)  # = (0, 0, 0, 0, 30): equal joint torques cancel but at link 5
    plant = Plant(disturbances=[ConstantTorque(tau)], config=FREE)
    plain = Plant(config=FREE)
    for phase in ("SSP", "DSP"):
        plant.reset(start_pose(), ZERO, phase)
        plain.reset(start_pose(), ZERO, phase)
        run(plant, 5, U_TEST)
        run(plain, 5, U_TEST + tau)
        a, b = plant.log.arrays(), plain.log.arrays()
        assert np.array_equal(a["theta"], b["theta"]) and np.array_equal(a["dtheta"], b["dtheta"])
        np.testing.assert_allclose(
            a["disturbance"], np.tile(q, (len(a["t"]), 1)), rtol=0, atol=1e-8, err_msg=phase
        )
        np.testing.assert_allclose(b["disturbance"], 0.0, atol=1e-8, err_msg=phase)


def test_constant_torque_in_generalized_space_is_eq1s_t_as_printed():
    """space = "generalized": 30 N m on every theta_i, Q = 30 (1, 1, 1, 1, 1), the same as
    joint torques (150, 120, 90, 60, 30); joint space gives Q = R^T 30 1 = (0, 0, 0, 0, 30)."""
    tau = 30.0
    gen, joint = ConstantTorque(tau, space="generalized"), ConstantTorque(tau)
    np.testing.assert_array_equal(gen.generalized_torque(), np.full(5, tau))
    np.testing.assert_array_equal(gen.joint_torque(), [150.0, 120.0, 90.0, 60.0, 30.0])
    np.testing.assert_array_equal(joint.generalized_torque(), [0.0, 0.0, 0.0, 0.0, tau])
    np.testing.assert_allclose(R.T @ gen.joint_torque(), np.full(5, tau), rtol=0, atol=1e-12)
    plant = Plant(disturbances=[gen], config=FREE)
    plain = Plant(config=FREE)
    for phase in ("SSP", "DSP"):
        plant.reset(start_pose(), ZERO, phase)
        plain.reset(start_pose(), ZERO, phase)
        run(plant, 5, U_TEST)
        run(plain, 5, U_TEST + gen.joint_torque())
        a, b = plant.log.arrays(), plain.log.arrays()
        assert np.array_equal(a["theta"], b["theta"]) and np.array_equal(a["dtheta"], b["dtheta"])
        np.testing.assert_allclose(a["disturbance"], np.tile(np.full(5, tau), (len(a["t"]), 1)),
                                   rtol=0, atol=1e-8, err_msg=phase)
        # the stance ankle's share of the disturbance is in the CoP: tau1 = u1 + 150
        fy = a["reaction"][:, 1]
        u1 = a["u"][:, 0] + 150.0
        np.testing.assert_allclose(a["cop"], np.where(fy > 0, -u1 / fy, np.nan), rtol=1e-12)


@pytest.mark.parametrize("space", ["joint", "generalized"])
def test_friction_share_of_the_ankle_is_in_the_cop(space):
    """tau1 = u1 + the ankle's share of the friction, (R^-T Q)_1 = sum(Q) for its generalized
    force Q: in joint space the stance ankle's own friction -(K1 tanh(w1/v) + K2 w1)."""
    fr = JointFriction(space=space)
    plant = Plant(disturbances=[fr], config=FREE)
    plant.reset(start_pose(), DTH0, "SSP")
    run(plant, 5, U_TEST)
    a = plant.log.arrays()
    q = plant.model.fn("friction")(a["theta"], a["dtheta"], fr.friction())[0]
    share = q.sum(axis=1)
    if space == "joint":
        w1 = a["dtheta"][:, 0]
        np.testing.assert_allclose(share, -(fr.k1 * np.tanh(w1 / fr.smoothing) + fr.k2 * w1),
                                   rtol=1e-12, atol=1e-9)
    fy = a["reaction"][:, 1]
    assert np.all(fy > 0)
    np.testing.assert_allclose(a["cop"], -(a["u"][:, 0] + share) / fy, rtol=1e-12)


@pytest.mark.parametrize("make", [lambda: ConstantTorque(space="absolute"),
                                  lambda: JointFriction(space="relative")])
def test_disturbance_space_is_checked(make):
    with pytest.raises(ValueError, match=r"\.space must be one of 'joint', 'generalized'"):
        make()


def test_parameter_mismatch_disturbance_matches_model_terms():
    plant = Plant(disturbances=[ParameterMismatch()], config=FREE)
    assert not np.array_equal(plant.p_true, plant.p_nom)
    m, pn, pt = plant.model, plant.p_nom, plant.p_true
    plant.reset(start_pose(), DTH0, "SSP")
    run(plant, 10, U_TEST)
    a = plant.log.arrays()
    for th, dth, u, dist in zip(a["theta"], a["dtheta"], a["u"], a["disturbance"], strict=True):
        ddth = m.forward_dynamics(th, dth, u, pt)
        expected = ((m.D(th, pn) - m.D(th, pt)) @ ddth + (m.H(th, dth, pn) - m.H(th, dth, pt)) @ dth
                    + m.G(th, pn) - m.G(th, pt))
        scale = np.abs(m.G(th, pt)).max()
        np.testing.assert_allclose(dist, expected, rtol=0, atol=1e-10 * scale)
        assert np.abs(expected).max() > 1.0  # the mismatch is not negligible


def test_friction_disturbance_is_the_friction_force():
    fr = JointFriction()
    plant = Plant(disturbances=[fr], config=FREE)
    plant.reset(start_pose(), DTH0, "SSP")
    run(plant, 10, U_TEST)
    a = plant.log.arrays()
    q = plant.model.fn("friction")(a["theta"], a["dtheta"], fr.friction())[0]
    w = a["dtheta"] @ R.T
    expected = -(fr.k1 * np.tanh(w / fr.smoothing) + fr.k2 * w) @ R
    np.testing.assert_allclose(q, expected, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(a["disturbance"], q, rtol=0, atol=1e-8)


def test_friction_reading_absolute_vs_relative_differ():
    ends = []
    for space in ("joint", "generalized"):
        plant = Plant(disturbances=[JointFriction(space=space)], config=FREE)
        plant.reset(start_pose(), DTH0, "SSP")
        run(plant, 10)
        ends.append(plant.state.theta)
    assert np.abs(ends[0] - ends[1]).max() > 1e-3


def test_push_defaults():
    push = Push()
    assert push.t == 2.0
    assert push.jump(1.98, 2.0) is None and push.jump(2.02, 2.04) is None
    d_th, d_dth = push.jump(2.0, 2.02)
    np.testing.assert_array_equal(d_th, [0, 0, math.radians(5.0), 0, 0])
    np.testing.assert_array_equal(d_dth, [0, 0, 1.0, 0, 0])


def test_push_jumps_theta3_and_its_rate_once():
    t_push = 0.1
    pushed = Plant(disturbances=[Push(t=t_push)], config=FREE)
    plain = Plant(config=FREE)
    pushed.reset(start_pose(), DTH0, "SSP")
    plain.reset(start_pose(), DTH0, "SSP")
    run(pushed, 5, U_TEST)
    run(plain, 5, U_TEST)
    before = plain.state
    assert pushed.state.t == pytest.approx(t_push)
    assert np.array_equal(pushed.state.theta, before.theta)  # nothing happened yet
    assert not [e for e in pushed.log.events if e["kind"] == "push"]
    mp = pushed.step(U_TEST)
    mn = plain.step(U_TEST)
    pushes = [e for e in pushed.log.events if e["kind"] == "push"]
    assert len(pushes) == 1 and pushes[0]["t"] == pytest.approx(t_push)
    # First sample (1 ms in): theta3 ahead by 5 deg + 1 rad/s * 1 ms, rate by 1 rad/s.
    d_th = mp.samples.theta[0] - mn.samples.theta[0]
    d_dth = mp.samples.dtheta[0] - mn.samples.dtheta[0]
    dt = mp.samples.t[0] - before.t
    assert d_th[2] == pytest.approx(math.radians(5.0) + 1.0 * dt, abs=1e-6)
    assert d_dth[2] == pytest.approx(1.0, abs=1e-3)
    # Exactly the jumped state integrated over the interval: a plain plant reset there.
    ref = Plant(config=FREE)
    jump = np.zeros(5)
    jump[2] = math.radians(5.0)
    dj = np.zeros(5)
    dj[2] = 1.0
    ref.reset(before.theta + jump, before.dtheta + dj, "SSP", t=before.t)
    mr = ref.step(U_TEST)
    assert np.array_equal(mr.samples.theta, mp.samples.theta)
    assert np.array_equal(ref.state.dtheta, pushed.state.dtheta)
    run(pushed, 5, U_TEST)
    assert len([e for e in pushed.log.events if e["kind"] == "push"]) == 1


# -- log ---------------------------------------------------------------------------------------
def test_log_arrays_save_and_load(tmp_path):
    plant = Plant(disturbances=[ConstantTorque(1.0)])
    plant.reset(start_pose(**DROP_POSE), ZERO, "SSP")
    ms = run(plant, 20)
    log = plant.log
    n = len(ms) + 1
    assert len(log) == n
    a = log.arrays()
    shapes = {"t": (n,), "phase": (n,), "steps": (n,), "theta": (n, 5), "dtheta": (n, 5),
              "u": (n, 5), "base_x": (n,), "rear_x": (n,), "com": (n, 2), "dcom": (n, 2),
              "hip": (n, 2), "swing_tip": (n, 2), "reaction": (n, 4), "disturbance": (n, 5),
              "cop": (n,)}
    for k, shape in shapes.items():
        assert a[k].shape == shape, k
    assert a["phase"].dtype.kind == "i" and a["steps"].dtype.kind == "i"
    assert np.all(np.diff(a["t"]) > 0)
    kinds = {e["kind"] for e in log.events}
    assert {"disturbance", "touchdown", "fall"} <= kinds, kinds

    log.save(tmp_path)
    assert (tmp_path / "log.npz").is_file() and (tmp_path / "log.csv").is_file()
    loaded = Log.load(tmp_path)
    assert_logs_identical(log, loaded)

    with open(tmp_path / "log.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header = []
    for k, width in COLUMNS.items():
        header += [k] if width == 0 else [f"{k}_{i + 1}" for i in range(width)]
    assert rows[0] == header
    assert rows[0][:3] == ["t", "phase", "steps"] and "theta_1" in rows[0]
    assert len(rows) == n + 1
    body = np.array([[float(v) for v in r] for r in rows[1:]])
    col = 0
    for k, width in COLUMNS.items():
        w = max(width, 1)
        got = body[:, col : col + w].reshape(a[k].shape)
        assert np.array_equal(got, a[k], equal_nan=True), k
        col += w


# -- samples -----------------------------------------------------------------------------------
@pytest.mark.parametrize("phase", ["SSP", "DSP"])
def test_samples_at_one_kilohertz(phase):
    plant = Plant(config=FREE)
    m0 = plant.reset(start_pose(), ZERO, phase)
    assert len(m0.samples) == 1 and m0.samples.t[0] == 0.0
    prev_end = 0.0
    for mm in run(plant, 5, U_TEST):
        s = mm.samples
        assert len(s) == 20
        for arr in (s.theta, s.dtheta, s.u):
            assert arr.shape == (20, 5)
        assert np.all(np.diff(s.t) > 0)
        np.testing.assert_allclose(np.diff(s.t), 1e-3, rtol=0, atol=1e-12)
        assert s.t[-1] == mm.t
        assert s.t[0] > prev_end and s.t[0] - prev_end == pytest.approx(1e-3)
        assert np.array_equal(mm.theta, s.theta[-1]) and np.array_equal(mm.dtheta, s.dtheta[-1])
        assert np.all(s.u == U_TEST)
        assert np.all(s.phase == int(Phase.parse(phase)))
        prev_end = mm.t


def test_samples_through_a_touchdown():
    plant = Plant()
    plant.reset(start_pose(**DROP_POSE), ZERO, "SSP")
    ms = run(plant, 6)
    t_td = next(e["t"] for e in plant.log.events if e["kind"] == "touchdown")
    for mm in ms:
        s = mm.samples
        assert len(s) == 20 and np.all(np.diff(s.t) > 0) and s.t[-1] == mm.t
        assert np.all((s.phase == 1) == (s.t > t_td))
        assert np.all(s.steps == (s.t > t_td))


def test_rear_touchdown_starts_dsp_without_swapping_legs():
    """A swing foot dropped behind the base foot lands there: eq. 5 applies, the labels stay,
    and DSP begins with that foot as the rear one (how a stopping robot puts its foot down)."""
    plant = Plant()
    theta0 = start_pose(hip=(0.0, 0.7), rear_foot=(-0.12, 0.03))
    plant.reset(theta0, ZERO, "SSP")
    for _ in range(10):
        meas = plant.step(ZERO)
        if meas.phase.name == "DSP" or plant.fall:
            break
    kinds = [e["kind"] for e in plant.log.events if e["kind"] != "disturbance"]
    assert kinds[0] == "rear-touchdown", kinds
    assert meas.steps == 0  # no relabelling: not a step
    ev = next(e for e in plant.log.events if e["kind"] == "rear-touchdown")
    assert ev["offset"] < 0.0
    s = plant.state
    assert s.rear_x == pytest.approx(s.base_x + ev["offset"], abs=1e-9)
    tip = plant.model.points(s.theta, plant.p_true)["swing_tip"]
    assert abs(tip[1]) <= 1e-6 and tip[0] == pytest.approx(ev["offset"], abs=1e-6)


def _drop_behind(config: PlantConfig) -> Plant:
    plant = Plant(config=config)
    plant.reset(start_pose(hip=(0.0, 0.7), rear_foot=(-0.12, 0.03)), ZERO, "SSP")
    for _ in range(10):
        plant.step(ZERO)
        if plant.fall or plant.state.phase.name == "DSP":
            break
    return plant


def test_rear_touchdown_needs_clearance():
    """Right after lift-off a foot that never rose above the clearance does not 'land' at the
    ground again; pushed rear_contact_depth into it, it touches down there instead."""
    plant = _drop_behind(PlantConfig(touchdown_clearance=1.0))  # unreachable clearance
    events = [e for e in plant.log.events if e["kind"] == "rear-touchdown"]
    assert len(events) == 1 and events[0]["cause"].startswith("pushed"), events
    tip = plant.model.points(plant.state.theta, plant.p_true)["swing_tip"]
    d = plant.config.rear_contact_depth  # caught there; Baumgarte then lifts it toward 0
    assert -d - 1e-6 <= tip[1] <= -0.5 * d, tip
    assert plant.state.phase.name == "DSP"
    # With that catch out of reach the foot sinks into the ground (counted as scuffing).
    plant = _drop_behind(PlantConfig(touchdown_clearance=1.0, rear_contact_depth=1.0))
    assert all(e["kind"] != "rear-touchdown" for e in plant.log.events)
    assert plant.validity.scuff_samples > 0


# -- lift-off ----------------------------------------------------------------------------------
def _unloading_torque(plant: Plant, theta: np.ndarray, lam_y: float, du1: float) -> np.ndarray:
    """DSP torque holding theta with lam_y (N) on the rear foot, plus du1 (N m) at the ankle."""
    m, p = plant.model, plant.p_true
    lam = np.array([0.0, lam_y])
    u = np.linalg.solve(R.T, m.G(theta, p) - m.tip_jacobian(theta, p).T @ lam)
    return u + np.array([du1, 0.0, 0.0, 0.0, 0.0])


def _spy_lifted(plant: Plant) -> list:
    """Record the state the plant hands to _lifted (just after the switch to SSP)."""
    seen = []
    lifted = plant._lifted

    def spy(s):
        seen.append(s)
        lifted(s)

    plant._lifted = spy
    return seen


def test_liftoff_when_the_rear_reaction_reaches_zero():
    """The reaction rule: ankle torque shifts the weight forward until the rear foot's vertical
    reaction reaches 0 inside an interval. At the located event lambda_y = 0 (the model's own
    DSP dynamics, an oracle apart from the plant's Baumgarte step), the state and even the
    accelerations are continuous across it (DSP and SSP agree when lambda = 0), and rear_x is
    cleared in the state, the measurement and the log."""
    theta0 = start_pose()
    plant = Plant()
    u = _unloading_torque(plant, theta0, lam_y=10.0, du1=-30.0)
    located = []
    locate = plant._locate

    def spy_locate(s, x_prev, h_full, kind):
        tau, x = locate(s, x_prev, h_full, kind)
        located.append((s, x_prev, tau, x, kind))
        return tau, x

    plant._locate = spy_locate
    seen = _spy_lifted(plant)
    plant.reset(theta0, ZERO, "DSP")
    ms = run(plant, 10, u)
    assert plant.fall is None
    ev = [e for e in plant.log.events if e["kind"] == "lift-off"]
    assert len(ev) == 1 and ev[0]["cause"] == "rear reaction reached zero"
    t_ev = ev[0]["t"]
    assert 0.02 < t_ev < 0.2 and t_ev % 0.02 > 1e-4, "the event should be inside an interval"
    ((s_dsp, x_prev, tau, x_ev, kind),) = located
    assert 0.0 < tau <= plant.config.h
    assert kind == "lift-off" and s_dsp.phase is Phase.DSP and s_dsp.rear_x is not None
    m, p = plant.model, plant.p_true
    _, lam = m.dsp_dynamics(x_ev[:5], x_ev[5:], u, p)
    _, lam_before = m.dsp_dynamics(x_prev[:5], x_prev[5:], u, p)
    assert lam_before[1] > 0.0  # loaded a moment before the event
    # measured 2.3e-8 N (bisection to event_tol = 1e-9 s, lambda_y' ~ 6 N per 1/3 ms)
    assert abs(lam[1]) <= 1e-6, f"rear vertical reaction at the event: {lam[1]:.3e} N"
    # Continuity: the SSP state starts exactly at the located DSP state. (The accelerations
    # may jump: the horizontal reaction need not vanish with the vertical one.)
    (s_ssp,) = seen
    assert s_ssp.phase is Phase.SSP and s_ssp.t == t_ev
    assert np.array_equal(s_ssp.theta, x_ev[:5]) and np.array_equal(s_ssp.dtheta, x_ev[5:])
    # The samples around the event are continuous (no jump beyond one sample's motion).
    _, th_s, dth_s = sample_arrays(ms)
    assert np.abs(np.diff(th_s, axis=0)).max() < 0.01
    assert np.abs(np.diff(dth_s, axis=0)).max() < 0.1
    # rear_x cleared; no reaction at the (former) rear foot from then on.
    assert plant.state.rear_x is None and ms[-1].rear_x is None
    a = plant.log.arrays()
    after = a["t"] > t_ev
    assert np.all(np.isnan(a["rear_x"][after])) and np.all(np.isfinite(a["rear_x"][~after]))
    assert np.all(a["reaction"][after, 2:4] == 0.0) and np.all(a["phase"][after] == 0)
    assert plant._liftoff_y == pytest.approx(0.0, abs=1e-6)  # left from the ground


def test_liftoff_asked_by_the_controller():
    """The request: at the start of the interval the plant switches to SSP from the same state
    (continuous: its samples are bit-identical to an SSP plant started there), the rear foot
    carries nothing from then on, and rear_x is cleared."""
    theta0 = start_pose()
    plant = Plant()
    u = _unloading_torque(plant, theta0, lam_y=50.0, du1=0.0)
    plant.reset(theta0, ZERO, "DSP")
    run(plant, 2, u)
    before = plant.state
    assert before.phase is Phase.DSP and before.rear_x is not None
    seen = _spy_lifted(plant)
    meas = plant.step(u, lift_off=True)
    ev = [e for e in plant.log.events if e["kind"] == "lift-off"]
    assert len(ev) == 1 and ev[0]["cause"] == "controller" and ev[0]["t"] == before.t
    (s_ssp,) = seen
    assert s_ssp.phase is Phase.SSP and s_ssp.rear_x is None and s_ssp.t == before.t
    assert np.array_equal(s_ssp.theta, before.theta)
    assert np.array_equal(s_ssp.dtheta, before.dtheta)
    ref = Plant(config=PlantConfig(contacts=False))
    ref.reset(before.theta, before.dtheta, "SSP", base_x=before.base_x, t=before.t)
    mr = ref.step(u)
    assert np.array_equal(meas.samples.theta, mr.samples.theta)
    assert np.array_equal(meas.samples.dtheta, mr.samples.dtheta)
    assert np.all(meas.samples.phase == 0)
    assert meas.rear_x is None and plant.state.rear_x is None
    a = plant.log.arrays()
    assert np.isnan(a["rear_x"][-1]) and np.all(a["reaction"][-1, 2:4] == 0.0)
    assert a["reaction"][-2, 3] > 10.0  # the foot was loaded before the request
    # A request in SSP does nothing.
    plant.step(u, lift_off=True)
    assert len([e for e in plant.log.events if e["kind"] == "lift-off"]) == 1
