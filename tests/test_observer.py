"""The nonlinear disturbance observer (section 4, eqs. 28-35) on the plant's 1 kHz samples.

The plant is held near the paper's start pose by a simple joint-space PD law with a nominal
gravity feedforward, u = R^-T G_n(theta0) - Kp (phi - phi0) - Kd phi', phi = R theta, clipped
to +-300 N m, recomputed every 20 ms. With the observer's nominal model equal to the plant's,
a ConstantTorque(30) is the only disturbance: T_dist = R^T (30, ..., 30) = (0, 0, 0, 0, 30) N m.
The worst normalised errors are printed in the ``max errors`` section at the end of the run.

Tolerances are about 10x what the observer achieves here (measured values beside each), so a
loss of accuracy shows; checks at round-off level allow about 1000 ulp.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import MAX_ERRORS, static_dsp_torque

from biped_codegen.disturbances import ConstantTorque, MeasurementNoise, ParameterMismatch
from biped_codegen.observer import (
    Observer,
    gain_bound,
    inertia_coefficients,
    relative_rate_bound,
)
from biped_codegen.params import default_params
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.relabel import relabel
from biped_codegen.types import Samples

R = np.eye(5) - np.eye(5, k=-1)  # written out: the tests' own, independent of joints.R
FREE = PlantConfig(contacts=False, falls=False)
ZERO = np.zeros(5)
P_NOM = default_params()
TAU = 30.0
T_TRUE = R.T @ np.full(5, TAU)  # (0, 0, 0, 0, 30) N m
# PD gains on phi (N m/rad, N m s/rad): the ankle must beat the ~630 N m/rad gravity stiffness.
KP = np.array([2000.0, 1000.0, 600.0, 300.0, 400.0])
KD = np.array([150.0, 80.0, 50.0, 20.0, 20.0])
DT = 0.02  # control interval, s
CONVERGED = 0.25  # s after which the converged tolerances apply (the error decays ~e^-40t)
FIELDS = ("t", "theta", "dtheta", "u", "phase", "steps")


def record(name: str, err: float, tol: float) -> None:
    """Keep the worst normalised error for the end-of-run summary, then check it."""
    prev = MAX_ERRORS.get(name, (0.0, tol))[0]
    MAX_ERRORS[name] = (max(prev, err), tol)
    assert err <= tol, f"{name}: {err:.3e} > {tol:.1e}"


def last_sample(s: Samples) -> Samples:
    """Only the last sensor sample of an interval (a 50 Hz observer)."""
    return Samples(*(getattr(s, f)[-1:] for f in FIELDS))


def concat(samples: list[Samples]) -> Samples:
    return Samples(*(np.concatenate([getattr(s, f) for s in samples]) for f in FIELDS))


def pd_hold(theta0: np.ndarray):
    phi0 = R @ theta0
    u_ff = np.linalg.solve(R.T, Plant(P_NOM).model.G(theta0, P_NOM))

    def law(meas) -> np.ndarray:
        return np.clip(u_ff - KP * (R @ meas.theta - phi0) - KD * (R @ meas.dtheta), -300, 300)

    return law


def run(plant: Plant, law, n: int, theta0, dtheta0=ZERO, phase="SSP", observers=()):
    """n control intervals; every observer sees the samples (an observer given as
    ("50Hz", obs) sees only each interval's last one). Returns (t (n,), estimates per observer
    (n, 5), all samples)."""
    meas = plant.reset(theta0, dtheta0, phase)
    obs = [(o if isinstance(o, tuple) else ("1kHz", o)) for o in observers]
    for _, o in obs:
        o.update(meas.samples)
    times, est, samples = [], [[] for _ in obs], [meas.samples]
    for _ in range(n):
        meas = plant.step(law(meas))
        samples.append(meas.samples)
        times.append(meas.t)
        for i, (rate, o) in enumerate(obs):
            s = meas.samples if rate == "1kHz" else last_sample(meas.samples)
            est[i].append(o.update(s))
    return np.array(times), [np.array(e) for e in est], concat(samples)


def projector_off_jt(model, theta) -> np.ndarray:
    """Euclidean projector onto the orthogonal complement of range(J^T), (5, 5)."""
    j = model.tip_jacobian(theta, P_NOM)
    return np.eye(5) - j.T @ np.linalg.solve(j @ j.T, j)


@pytest.fixture(scope="module")
def ssp_run():
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(ConstantTorque(TAU),), config=FREE)
    fast, slow = Observer(P_NOM), Observer(P_NOM)
    t, (est, est50), samples = run(plant, pd_hold(theta0), 25, theta0,
                                   observers=(fast, ("50Hz", slow)))
    return plant, t, est, est50, samples


# -- structure -----------------------------------------------------------------------------------
def test_observer_does_not_import_sympy():
    code = ("import sys, biped_codegen.observer as o; o.Observer(o.Params()); "
            "assert 'sympy' not in sys.modules, 'sympy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_reset_state_and_input_checks():
    obs = Observer(P_NOM, c=500.0)
    assert obs.c == 500.0 and np.array_equal(obs.estimate, ZERO)
    st = obs.state
    assert st["t"] is None and np.array_equal(st["psi"], ZERO)
    empty = Samples(*(np.zeros((0, 5)) if f in ("theta", "dtheta", "u") else np.zeros(0)
                      for f in FIELDS))
    assert np.array_equal(obs.update(empty), ZERO)
    theta0 = start_pose()
    one = Samples(np.array([0.0]), theta0[None], np.full((1, 5), 0.1), np.zeros((1, 5)),
                  np.array([0]), np.array([0]))
    assert np.array_equal(obs.update(one), ZERO)  # the first sample starts at T_hat = 0
    np.testing.assert_allclose(obs.psi, -500.0 * 0.1 * np.ones(5))  # Psi = T_hat - c theta'
    assert set(obs.state) >= {"t", "steps", "phase", "estimate", "psi", "dtheta", "lam"}
    obs.reset()
    assert obs.state["t"] is None
    bad = Samples(np.array([0.0]), np.full((1, 5), np.nan), np.zeros((1, 5)), np.zeros((1, 5)),
                  np.array([0]), np.array([0]))
    with pytest.raises(ValueError, match="theta"):
        obs.update(bad)
    for c in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"^observer\.c: must be > 0"):
            Observer(P_NOM, c=c)
    for c in ("abc", None, True):
        with pytest.raises(ValueError, match=r"^observer\.c: expected a number"):
            Observer(P_NOM, c=c)


# -- SSP convergence -----------------------------------------------------------------------------
def test_ssp_constant_torque_converges(ssp_run):
    plant, t, est, _, _ = ssp_run
    log = plant.log.arrays()
    truth = log["disturbance"][1:]  # rows at the control instants (row 0 is the reset)
    np.testing.assert_allclose(log["t"][1:], t, rtol=0, atol=1e-12)
    # round-off (measured 2.8e-14 N m)
    np.testing.assert_allclose(truth, np.tile(T_TRUE, (len(t), 1)), rtol=0, atol=1e-12)
    after = t >= CONVERGED - 1e-9
    scale = np.linalg.norm(T_TRUE)
    err = np.linalg.norm(est - T_TRUE, axis=1)
    record("observer SSP |T_hat - R^T tau| / |T| (t>=.25)", float(err[after].max()) / scale,
           2e-5)  # measured 2.0e-6 (at 0.25 s; the trapezoid's floor after it is ~9e-7)
    err_log = np.linalg.norm(est - truth, axis=1)
    record("observer SSP vs log disturbance (t>=.25)", float(err_log[after].max()) / scale,
           2e-5)  # measured 2.0e-6
    # It is an estimate from motion, not a copy: the pose did move.
    assert np.abs(plant.state.theta - start_pose()).max() > 0.05
    assert err[0] < scale  # and it started from 0


def test_ssp_parameter_mismatch_is_tracked():
    """Case 1's mismatch (x1.5 masses, inertias, CoM distances): a state-dependent T_dist,
    the log's column, tracked within a few per cent of its RMS size."""
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(ParameterMismatch(),), config=FREE)
    obs = Observer(P_NOM)
    t, (est,), _ = run(plant, pd_hold(theta0), 25, theta0, observers=(obs,))
    truth = plant.log.arrays()["disturbance"][1:]
    rms = float(np.sqrt(np.mean(np.sum(truth**2, axis=1))))
    assert rms > 50.0
    err = np.linalg.norm(est - truth, axis=1)[t >= CONVERGED - 1e-9]
    record("observer SSP mismatch vs log / rms|T| (t>=.25)", float(err.max()) / rms,
           0.03)  # measured 7.4e-3 (a state-dependent T_dist lags: 4x headroom)


# -- stability -----------------------------------------------------------------------------------
def test_eigenvalues_make_explicit_euler_unstable_at_20ms():
    rates = Observer(P_NOM).rates(start_pose())
    # regression pin: ~1250 1/s is a recorded value (max eigenvalue of c D_n^-1 at the start
    # pose), not an independent truth; the stability claims below follow from it.
    assert rates[-1] == pytest.approx(1250.0, rel=0.01)
    assert rates[0] > 0.0
    assert DT * rates[-1] > 2.0  # |1 - h lambda| > 1: explicit Euler diverges at 20 ms
    assert 1e-3 * rates[-1] < 2.0  # ... but not at 1 ms


def _explicit_euler(model, samples: Samples, c: float = 1000.0) -> np.ndarray:
    """Eq. 31 by explicit Euler on the given samples; returns |T_hat| per sample."""
    psi = -c * samples.dtheta[0]
    out = [0.0]
    for k in range(len(samples.t) - 1):
        h = samples.t[k + 1] - samples.t[k]
        th, dth = samples.theta[k], samples.dtheta[k]
        rhs = model.bias(th, dth, P_NOM) - R.T @ samples.u[k + 1] - c * dth - psi
        psi = psi + h * c * np.linalg.solve(model.D(th, P_NOM), rhs)
        out.append(float(np.linalg.norm(psi + c * samples.dtheta[k + 1])))
        if not np.isfinite(out[-1]) or out[-1] > 1e12:
            break
    return np.array(out)


def test_exact_step_is_stable_where_explicit_euler_diverges(ssp_run):
    plant, t, _, est50, samples = ssp_run
    model = plant.model
    # The observer fed only each interval's last sample (h = 20 ms) still converges.
    after = t >= CONVERGED - 1e-9
    err = np.linalg.norm(est50 - T_TRUE, axis=1)[after].max()
    record("observer 50 Hz |T_hat - T| / |T| (t>=.25)", float(err) / np.linalg.norm(T_TRUE),
           4e-3)  # measured 3.6e-4
    # Explicit Euler on the same 50 Hz samples blows up; on the 1 kHz samples it does not.
    idx = np.r_[0, np.arange(20, len(samples.t), 20)]
    sub = Samples(*(getattr(samples, f)[idx] for f in FIELDS))
    assert np.allclose(np.diff(sub.t), DT)
    blown = _explicit_euler(model, sub)
    assert blown[-1] > 1e6, blown
    fine = _explicit_euler(model, samples)
    # measured 1.6e-4 N m off
    assert np.all(np.isfinite(fine)) and abs(fine[-1] - np.linalg.norm(T_TRUE)) < 2e-3


def test_noisy_samples_stay_bounded():
    """Case 3's sensor noise on theta3 and its rate (sigma 0.1 rad, 0.316 rad/s): T_hat =
    Psi + c theta' passes the rate noise with gain ~c, so the estimate is noisy (~c sigma in
    the theta3 component) but bounded and not drifting."""
    theta0 = start_pose()
    noise = MeasurementNoise()
    plant = Plant(P_NOM, disturbances=(ConstantTorque(TAU), noise), seed=7, config=FREE)
    obs = Observer(P_NOM)
    _, (est,), _ = run(plant, pd_hold(theta0), 50, theta0, observers=(obs,))
    c_sigma = obs.c * np.sqrt(noise.dtheta3_var)
    dev = est - T_TRUE
    assert np.all(np.isfinite(est))
    assert np.abs(dev).max() < 6.0 * c_sigma
    s3 = dev[:, 2].std()
    assert 0.5 * c_sigma < s3 < 1.5 * c_sigma, (s3, c_sigma)
    first, second = np.linalg.norm(dev[:25], axis=1), np.linalg.norm(dev[25:], axis=1)
    assert second.max() < 2.0 * max(first.max(), c_sigma)


# -- DSP -----------------------------------------------------------------------------------------
def test_dsp_component_off_range_jt_converges():
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(ConstantTorque(TAU),))
    u = static_dsp_torque(plant, theta0)
    obs = Observer(P_NOM)
    meas = plant.reset(theta0, ZERO, "DSP")
    obs.update(meas.samples)
    scale = np.linalg.norm(T_TRUE)
    worst = 0.0
    for _ in range(20):
        meas = plant.step(u)
        est = obs.update(meas.samples)
        assert meas.phase == 1 and meas.steps == 0
        truth = plant.log.arrays()["disturbance"][-1]
        np.testing.assert_allclose(truth, T_TRUE, rtol=0, atol=1e-12)  # measured 4.3e-14
        proj = projector_off_jt(plant.model, meas.theta)
        if meas.t >= CONVERGED - 1e-9:
            worst = max(worst, float(np.linalg.norm(proj @ (est - truth))))
    assert np.linalg.norm(proj @ T_TRUE) > 0.5 * scale  # a real part of T is observable
    assert np.abs(plant.state.theta - theta0).max() > 0.01  # the disturbance moved the robot
    record("observer DSP |P(T_hat - T)| / |T| (t>=.25)", worst / scale,
           8e-3)  # measured 7.6e-4


def test_dsp_component_along_jt_is_carried_by_the_ground():
    """Held still (the actuators cancel the constant torque): the estimate's part along
    range(J^T) stays at its initial 0, the rest converges; lambda_n is the nominal DSP force
    under u + R^-T T_hat."""
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(ConstantTorque(TAU),))
    u = static_dsp_torque(plant, theta0) - TAU
    obs = Observer(P_NOM)
    obs.update(plant.reset(theta0, ZERO, "DSP").samples)
    for _ in range(25):
        meas = plant.step(u)
        est = obs.update(meas.samples)
    assert np.abs(plant.state.theta - theta0).max() < 1e-12  # measured 1.6e-17 rad
    proj = projector_off_jt(plant.model, theta0)
    assert np.linalg.norm(proj @ (est - T_TRUE)) < 1e-6  # measured 1.0e-7 N m
    assert np.linalg.norm((np.eye(5) - proj) @ est) < 1e-10  # measured 6.5e-12 N m
    assert np.linalg.norm((np.eye(5) - proj) @ T_TRUE) > 10.0  # ... though T has such a part
    lam = plant.model.dsp_dynamics(meas.theta, meas.dtheta, u + np.linalg.solve(R.T, est),
                                   P_NOM)[1]
    # round-off (measured 1.1e-13 N of ~400 N)
    np.testing.assert_allclose(obs.ground_force(meas.theta, meas.dtheta, u, est), lam,
                               rtol=1e-13, atol=1e-11)
    np.testing.assert_allclose(obs.state["lam"], lam, rtol=1e-13, atol=1e-11)
    # Ground force and disturbance together are explained; their split along J^T is not:
    # J^T lambda_n + T_hat = J^T lambda + T_dist with lambda the plant's rear-foot force.
    jt = plant.model.tip_jacobian(meas.theta, P_NOM).T
    lam_true = plant.log.arrays()["reaction"][-1, 2:4]
    np.testing.assert_allclose(jt @ lam + est, jt @ lam_true + T_TRUE, rtol=0,
                               atol=1e-6)  # measured 9.8e-8 N m
    assert np.linalg.norm(lam - lam_true) > 10.0


# -- touchdown -----------------------------------------------------------------------------------
def test_touchdown_relabels_the_estimate(ssp_run):
    _, _, _, _, samples = ssp_run
    obs = Observer(P_NOM)
    k = 300
    obs.update(Samples(*(getattr(samples, f)[:k] for f in FIELDS)))
    before = obs.estimate
    assert np.linalg.norm(before) > 10.0
    # A touchdown between two samples: the next sample is in the swapped labels.
    sw = relabel(samples.theta[k], samples.dtheta[k] + 0.7, samples.u[k])
    nxt = Samples(samples.t[k : k + 1], sw.theta[None], sw.dtheta[None], sw.u[None],
                  np.array([1]), samples.steps[k : k + 1] + 1)
    after = obs.update(nxt)
    np.testing.assert_array_equal(after, relabel(None, force=before).force)
    np.testing.assert_array_equal(after, before[::-1])
    np.testing.assert_allclose(obs.psi, after - obs.c * sw.dtheta)  # Psi re-formed
    assert obs.state["steps"] == samples.steps[k] + 1
    with pytest.raises(ValueError, match="steps"):
        obs.update(Samples(*(getattr(samples, f)[k + 1 : k + 2] for f in FIELDS)))


def _drop_swing_leg(rear_foot: tuple[float, float]):
    """Drop the swing leg from ``rear_foot`` (no disturbance, exact model) for 0.2 s, the
    observer fed every interval: (all samples, the estimates, the observer)."""
    plant = Plant(P_NOM)
    obs = Observer(P_NOM)
    meas = plant.reset(start_pose(hip=(0.0, 0.7), rear_foot=rear_foot), ZERO, "SSP")
    obs.update(meas.samples)
    ests, all_s = [], [meas.samples]
    for _ in range(10):
        meas = plant.step(ZERO)
        all_s.append(meas.samples)
        ests.append(obs.update(meas.samples))
        assert plant.fall is None
    return concat(all_s), np.array(ests), obs


def test_impact_is_not_taken_as_disturbance():
    """A dropped swing leg lands ahead (T_dist = 0 throughout): the estimate stays near 0
    through the impact, whose velocity jump alone would put c |dtheta jump| into T_hat."""
    s, ests, obs = _drop_swing_leg((0.12, 0.03))
    assert s.steps[-1] == 1 and s.phase[-1] == 1
    k = int(np.argmax(np.diff(s.steps) > 0))
    jump = np.linalg.norm(relabel(None, s.dtheta[k]).dtheta - s.dtheta[k + 1])
    assert obs.c * jump > 100.0
    record("observer |T_hat| N m through a touchdown (T=0)", float(np.abs(ests).max()),
           5e-2)  # measured 4.4e-3 N m


def test_rear_touchdown_impact_is_not_taken_as_disturbance():
    """The swing foot lands *behind* the base foot (how the robot stops: DSP, no swap, the
    labels stay): the estimate is held over the impact as at a normal touchdown."""
    s, ests, obs = _drop_swing_leg((-0.12, 0.03))
    assert s.steps[-1] == 0 and s.phase[-1] == 1  # a rear touchdown: DSP, no swap
    k = int(np.argmax(np.diff(s.phase) > 0))
    jump = np.linalg.norm(s.dtheta[k + 1] - s.dtheta[k])
    assert obs.c * jump > 100.0  # what the impact would have put into T_hat
    record("observer |T_hat| N m through a rear touchdown (T=0)", float(np.abs(ests).max()),
           5e-2)  # measured 4.5e-3 N m


# -- eq. 35 --------------------------------------------------------------------------------------
def test_inertia_matrix_has_the_cosine_structure():
    model = Plant(P_NOM).model
    p = inertia_coefficients(P_NOM, model)
    rng = np.random.default_rng(3)
    for theta in rng.uniform(-np.pi, np.pi, (5, 5)):
        d = model.D(theta, P_NOM)
        off = p * np.cos(theta[:, None] - theta[None, :])
        mask = ~np.eye(5, dtype=bool)
        np.testing.assert_allclose(d[mask], off[mask], rtol=0, atol=1e-12)
    assert p[2, 3] == 0.0 and p[2, 4] == 0.0  # torso and swing leg share no link beyond both


def test_gain_bound(ssp_run):
    _, _, _, _, samples = ssp_run
    p = inertia_coefficients(P_NOM)
    b1 = gain_bound(P_NOM, 1.0)
    assert np.isfinite(b1) and b1 > 0.0
    assert b1 == pytest.approx(5.0 * np.abs(p).max())  # n (n - 1) / 4 = 5 for n = 5
    assert gain_bound(P_NOM, 2.0) == pytest.approx(2.0 * b1)
    per_link = np.array([1.0, 1.0, 0.5, 2.0, 3.0])
    w = per_link[:, None] + per_link[None, :]
    assert gain_bound(P_NOM, per_link) == pytest.approx(gain_bound(P_NOM, w))
    w_run = relative_rate_bound(samples.dtheta)
    assert w_run.shape == (5, 5) and np.allclose(w_run, w_run.T)
    bound = gain_bound(P_NOM, w_run)
    assert 0.0 < bound < 1000.0  # c = 1000 satisfies eq. 35 for these rates
    with pytest.raises(ValueError):
        gain_bound(P_NOM, np.ones(3))
    with pytest.raises(ValueError):
        gain_bound(P_NOM, -1.0)


# -- impulses ------------------------------------------------------------------------------------
def test_a_push_is_held_as_an_impact_with_impulse_rate():
    """Case 2's push (theta3' +1 rad/s at one instant) on the held robot: the paper's observer
    takes the rate jump as a disturbance (T_hat_3 moves by ~c times the jump within a sample
    and is still hundreds of N m off 20 ms later); with ``impulse_rate`` 0.3 rad/s the sample
    interval of the jump is held as an impact, exactly one, at the push, and the estimate
    stays on T_dist. Before the push the two observers agree to round-off (the threshold never
    fires on the held robot's samples)."""
    from biped_codegen.disturbances import Push

    theta0 = start_pose()
    t_push = 0.3
    plant = Plant(P_NOM, disturbances=(ConstantTorque(TAU), Push(t=t_push, dtheta3_deg=0.0,
                                                                  ddtheta3=1.0)), config=FREE)
    paper, held = Observer(P_NOM), Observer(P_NOM, impulse_rate=0.3)
    t, (e_paper, e_held), _ = run(plant, pd_hold(theta0), 20, theta0,
                                  observers=(paper, held))
    before = t < t_push - 1e-9
    assert np.max(np.abs(e_paper[before] - e_held[before])) < 1e-9
    assert held.impulses == 1 and abs(held.impulse_times[0] - t_push) <= 1.5e-3, \
        held.impulse_times
    assert paper.impulses == 0
    after = (t > t_push) & (t < t_push + 0.021)  # the control step after the push
    assert np.min(np.abs(e_paper[after] - T_TRUE)[:, 2]) > 200.0, e_paper[after]
    assert np.max(np.abs(e_held[after] - T_TRUE)) < 5.0, e_held[after]


def test_impulse_rate_is_checked():
    for bad in (0.0, -1.0, float("nan"), True, "0.3"):
        with pytest.raises(ValueError, match="observer.impulse_rate"):
            Observer(P_NOM, impulse_rate=bad)
    assert Observer(P_NOM).impulse_rate == float("inf")
