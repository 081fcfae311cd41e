"""The Kalman-filter disturbance observer (``observer.kind = "kalman"``, kalman_observer.py) on
the plant's 1 kHz samples, beside the NDO.

The plant is held near the start pose by test_observer's PD law. The filter weighs each rate
by its variance: with case 3's noise on theta3' it must pass far less of it into the estimate
than the NDO, whose fast modes differentiate the noisy rate, and than itself when told the
rate is exact. Each bound sits several times away from the value measured beside it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_observer import FREE, P_NOM, T_TRUE, TAU, ZERO, R, pd_hold, run

from biped_codegen import disturbances as dist
from biped_codegen.control import Controller, ControllerConfig
from biped_codegen.control.config import ConfigError
from biped_codegen.kalman_observer import KalmanObserver
from biped_codegen.observer import Observer
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.relabel import relabel
from biped_codegen.scenarios import SCENARIOS, ScenarioError, get_scenario, merge
from biped_codegen.types import Phase, Samples

EXACT = (1e-6,) * 5
NOISY3 = (1e-6, 1e-6, 0.1, 1e-6, 1e-6)  # case 3's variance on theta3', (rad/s)^2
SENSED = dataclasses.replace(FREE, force_sensors=True)  # with the feet's sensors


def _ankle_error(est: np.ndarray, t: np.ndarray) -> float:
    """Std of the stance ankle's joint-torque error R^-T (T_hat - T) after 0.25 s, N m."""
    err = np.linalg.solve(R.T, (est - T_TRUE).T).T[:, 0]
    return float(err[t >= 0.25].std())


def test_a_constant_torque_is_found():
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(dist.ConstantTorque(TAU),), config=FREE)
    kf = KalmanObserver(P_NOM, q=1e4, r=EXACT)
    t, (est,), _ = run(plant, pd_hold(theta0), 25, theta0, observers=(kf,))
    err = np.abs(est[t >= 0.25] - T_TRUE).max()
    assert err < 2e-4, err  # measured 2.2e-5 N m
    # its rates are the plant's to the reading's floor
    np.testing.assert_allclose(kf.rates_estimate, plant.state.dtheta, atol=5e-3)


@pytest.fixture(scope="module")
def noisy():
    """The same hold with case 3's noise on theta3 and its rate: the estimates of the NDO
    (c 1000) and of the filter told the rate's variance and told it is exact."""
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(dist.ConstantTorque(TAU), dist.MeasurementNoise()),
                  seed=7, config=FREE)
    obs = (Observer(P_NOM), KalmanObserver(P_NOM, q=1e4, r=NOISY3),
           KalmanObserver(P_NOM, q=1e4, r=EXACT))
    t, est, samples = run(plant, pd_hold(theta0), 50, theta0, observers=obs)
    return t, est, obs, plant


def test_the_noisy_rate_is_weighed_by_its_variance(noisy):
    t, (ndo, kf, blind), _, _ = noisy
    e_ndo, e_kf, e_blind = (_ankle_error(e, t) for e in (ndo, kf, blind))
    # measured (rms, N m): the NDO 229, the filter told the rate is exact 1071, told its
    # variance 30
    assert e_kf < 0.3 * e_ndo, (e_kf, e_ndo)
    assert e_kf < 0.1 * e_blind, (e_kf, e_blind)
    bias = np.abs((kf[t >= 0.25] - T_TRUE).mean(axis=0)).max()
    assert bias < 0.3 * e_kf, bias  # zero-mean: measured 1.4 N m


def test_its_rates_are_smoother_than_the_reading(noisy):
    _, _, (_, kf, _), plant = noisy
    truth = plant.state.dtheta
    # one sample: the reading's error is ~0.32 rad/s on theta3'
    assert abs(kf.rates_estimate[2] - truth[2]) < 0.1  # measured 0.023 rad/s


def test_the_base_foots_readings_see_what_the_noisy_rate_hides():
    """The same noisy hold with the feet's sensors: on the nominal robot the base foot's
    readings are the model's, and read as measurements (told their variance is 1) they pin
    the direction that only theta3' shows among the rates."""
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(dist.ConstantTorque(TAU), dist.MeasurementNoise()),
                  seed=7, config=SENSED)
    obs = (KalmanObserver(P_NOM, q=1e4, r=NOISY3),
           KalmanObserver(P_NOM, q=1e4, r=NOISY3, r_force=(1.0, 1.0, 1.0), q_bias=100.0))
    t, (rates_only, read), _ = run(plant, pd_hold(theta0), 50, theta0, observers=obs)
    e_rates, e_read = _ankle_error(rates_only, t), _ankle_error(read, t)
    assert e_read < 0.4 * e_rates, (e_read, e_rates)  # measured 5.8 against 29.7 N m


def test_the_readings_bias_is_the_robots_extra_weight():
    """Case 1's 50 % heavier links hold on the foot with the weight the model lacks: the
    vertical reading's bias finds it, and the estimate stays the plant's disturbance."""
    theta0 = start_pose()
    mismatch = dist.ParameterMismatch()
    plant = Plant(P_NOM, disturbances=(dist.ConstantTorque(TAU), mismatch), config=SENSED)
    kf = KalmanObserver(P_NOM, q=1e4, r=EXACT, r_force=(100.0, 100.0, 100.0), q_bias=1e4)
    _, (est,), _ = run(plant, pd_hold(theta0), 25, theta0, observers=(kf,))
    extra = (sum(mismatch.params(P_NOM).mass) - sum(P_NOM.mass)) * 9.81  # 400.5 N
    assert abs(kf.force_bias[1] - extra) < 0.05 * extra, (kf.force_bias, extra)  # 405.5 N
    truth = plant.log.arrays()["disturbance"][-1]
    np.testing.assert_allclose(est[-1], truth, atol=0.5)  # measured 0.02 N m


def test_the_readings_scale_with_the_robots_mass():
    """On case 1's links, with the swing knee swept, the readings move by more than the model
    says: the whole body's momentum is heavier. A scale state (``q_scale``) takes that in
    proportion, and the stance joints' estimates follow the plant's disturbance closer."""
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(dist.ParameterMismatch(),), config=SENSED)
    read = dict(q=1e4, r=NOISY3, r_force=(50.0, 50.0, 50.0), q_bias=3000.0)
    obs = (KalmanObserver(P_NOM, **read), KalmanObserver(P_NOM, **read, q_scale=1e-4))
    t, (biased, scaled), _ = run(plant, _swing_knee_law(theta0), 50, theta0, observers=obs)
    truth = plant.log.arrays()["disturbance"][1:]
    ankle = [float(np.sqrt((np.linalg.solve(R.T, (e - truth).T)[0, t > 0.5] ** 2).mean()))
             for e in (biased, scaled)]
    assert ankle[1] < 0.85 * ankle[0], ankle  # measured 5.6 against 7.7 N m
    assert 1.1 < obs[1].force_scale < 1.6, obs[1].force_scale  # measured 1.21
    assert obs[0].force_scale == 1.0


def test_a_touchdown_swaps_the_labels():
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(dist.ConstantTorque(TAU),), config=FREE)
    kf = KalmanObserver(P_NOM, q=1e4, r=EXACT, q_k=1e3)
    _, _, samples = run(plant, pd_hold(theta0), 10, theta0, observers=(kf,))
    before, k1 = kf.estimate, kf.friction_k1
    k = len(samples.t) - 1
    sw = relabel(samples.theta[k], samples.dtheta[k] + 0.7, samples.u[k])
    after = kf.update(Samples(samples.t[k:] + 1e-3, sw.theta[None], sw.dtheta[None],
                              sw.u[None], np.array([0]), samples.steps[k:] + 1))
    rest = before - kf._friction(samples.dtheta[k]) @ k1  # the rest, without the friction
    np.testing.assert_allclose(after - kf._friction(sw.dtheta) @ k1, rest[::-1], atol=1e-9)
    np.testing.assert_array_equal(kf.friction_k1, k1)  # K1 stays with the joint's role
    np.testing.assert_array_equal(kf.rates_estimate, sw.dtheta)  # restarted from the reading


@pytest.mark.parametrize("steps", [1, 0])  # a touchdown; a rear foot's touchdown
def test_friction_at_impact_held_keeps_the_whole_estimate(steps):
    """``friction_at_impact = "held"``: across an impact whose rates jump (-0.7 rad/s at every
    joint, far past the tanh's width), the whole estimate is held, in the new labels; with
    "rates" (the default) the fitted friction follows the new rates and the estimate jumps."""
    theta0 = start_pose()
    out = {}
    for mode in ("rates", "held"):
        plant = Plant(P_NOM, disturbances=(dist.ConstantTorque(TAU),), config=SENSED)
        kf = KalmanObserver(P_NOM, q=1e4, r=EXACT, q_k=1e3, friction_at_impact=mode)
        _, _, samples = run(plant, pd_hold(theta0), 10, theta0, observers=(kf,))
        kf._k = np.array([40.0, 60.0, 30.0, 50.0, 20.0])  # K1 as a filter may hold it, N m
        before = kf.estimate
        k = len(samples.t) - 1
        th, u = samples.theta[k], samples.u[k]
        dth = samples.dtheta[k] - np.linalg.solve(R, np.full(5, 0.7))  # each joint's rate
        phase = np.array([0])
        if steps:
            sw = relabel(th, dth, u)
            th, dth, u = sw.theta, sw.dtheta, sw.u
            before = before[::-1]
        else:  # single support before, the rear foot down after: the labels kept
            kf._last["phase"] = 0
            phase = np.array([1])
        force = np.zeros((1, 5)) if samples.force is None else samples.force[k:]
        out[mode] = kf.update(Samples(samples.t[k:] + 1e-3, th[None], dth[None], u[None],
                                      phase, samples.steps[k:] + steps, force=force)), before
    np.testing.assert_allclose(out["held"][0], out["held"][1], atol=1e-9)
    jump = np.abs(out["rates"][0] - out["rates"][1]).max()
    assert jump > 20.0, jump  # the fitted friction's flip: measured 119 and 61 N m


def _swing_knee_law(theta0: np.ndarray):
    """test_observer's hold, with the swing knee's angle swept +-0.3 rad at 1.5 Hz, so that
    it reverses every third of a second."""
    hold = pd_hold(theta0)

    def law(meas) -> np.ndarray:
        u = hold(meas)
        u[4] += 400.0 * 0.3 * np.sin(2 * np.pi * 1.5 * meas.t)
        return u

    return law


def _swept_friction(q_k: float | None, k_reversion: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The swept hold on a plant with joint friction K1 = 40 N m, the filter told that
    theta3' is noisy (it is not): (the joint-torque error's rms per joint after 0.5 s, N m;
    the K1 states)."""
    theta0 = start_pose()
    plant = Plant(P_NOM, disturbances=(dist.JointFriction(k1=40.0, k2=0.0),), config=FREE)
    kf = KalmanObserver(P_NOM, q=1e4, r=NOISY3, q_k=q_k, k_reversion=k_reversion)
    t, (est,), samples = run(plant, _swing_knee_law(theta0), 50, theta0, observers=(kf,))
    w5 = (R @ samples.dtheta.T)[4]
    assert np.sum(np.diff(np.sign(w5)) != 0) >= 4  # the knee did reverse
    truth = plant.log.arrays()["disturbance"][1:]
    err = np.linalg.solve(R.T, (est - truth).T).T[t > 0.5]
    return np.sqrt((err ** 2).mean(axis=0)), kf.friction_k1


def test_the_friction_states_carry_the_flips():
    """Told that the torso's rate is noisy, the filter can follow the direction that only
    that rate sees (D_n e3) slowly, and the friction flipping at each reversal has a part
    there. Without the friction states the stance joints then miss the flips; with them a
    reversal acts through the rate's sign."""
    without, _ = _swept_friction(None)
    with_k, k1 = _swept_friction(1e4)
    assert without[0] > 8.0  # measured 18 N m at the ankle
    assert with_k.max() < 3.0  # measured 1.1 N m
    assert np.all((k1 > 20.0) & (k1 < 50.0)), k1  # measured 27-42 N m (T takes a share)


def test_k_reversion_pulls_the_friction_states_to_zero():
    """``k_reversion``: the K1 states revert to 0 between samples, so on the same swept hold
    they end below the random walk's (least at the swept knee, whose reversals show them
    most)."""
    _, k1 = _swept_friction(1e4)
    _, k1_rev = _swept_friction(1e4, k_reversion=5.0)
    assert np.all(k1_rev < k1), (k1, k1_rev)
    # measured: 178 against 91 N m summed; the stance joints' 114 against 38
    assert k1_rev.sum() < 0.8 * k1.sum(), (k1, k1_rev)


def test_input_errors_name_the_key():
    with pytest.raises(ValueError, match=r"observer\.forces"):
        KalmanObserver(P_NOM, forces=False)
    with pytest.raises(ValueError, match=r"observer\.r.*five"):
        KalmanObserver(P_NOM, r=(0.1, 0.1))
    with pytest.raises(ValueError, match=r"observer\.r"):
        KalmanObserver(P_NOM, r=(0.1, 0.1, 0.0, 0.1, 0.1))
    with pytest.raises(ValueError, match=r"observer\.q:"):
        KalmanObserver(P_NOM, q=-1.0)
    with pytest.raises(ValueError, match=r"observer\.smoothing"):
        KalmanObserver(P_NOM, smoothing=0.0)
    with pytest.raises(ValueError, match=r"observer\.friction_at_impact: expected \"rates\""):
        KalmanObserver(P_NOM, friction_at_impact="hold")
    with pytest.raises(ValueError, match=r"observer\.friction_at_impact.*observer\.q_k"):
        KalmanObserver(P_NOM, friction_at_impact="held")  # no friction states to hold
    with pytest.raises(ValueError, match=r"observer\.k_reversion.*observer\.q_k"):
        KalmanObserver(P_NOM, k_reversion=1.0)
    with pytest.raises(ValueError, match=r"observer\.k_reversion"):
        KalmanObserver(P_NOM, q_k=1e4, k_reversion=-1.0)
    kf = KalmanObserver(P_NOM)
    dsp = Samples(np.array([0.0]), start_pose()[None], ZERO[None], ZERO[None], np.array([1]),
                  np.array([0]))
    with pytest.raises(ValueError, match="force_sensors"):
        kf.update(dsp)  # double support needs the rear foot's reading
    with pytest.raises(ValueError, match=r"observer\.r_force.*three"):
        KalmanObserver(P_NOM, r_force=(1.0, 1.0))
    with pytest.raises(ValueError, match=r"observer\.r_force"):
        KalmanObserver(P_NOM, r_force=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match=r"observer\.q_bias"):
        KalmanObserver(P_NOM, q_bias=-1.0)
    with pytest.raises(ValueError, match=r"observer\.q_scale.*observer\.r_force"):
        KalmanObserver(P_NOM, q_scale=1e-4)  # a scale of no readings
    with pytest.raises(ValueError, match=r"observer\.q_scale"):
        KalmanObserver(P_NOM, r_force=(1.0, 1.0, 1.0), q_scale=-1.0)
    ssp = Samples(np.array([0.0]), start_pose()[None], ZERO[None], ZERO[None], np.array([0]),
                  np.array([0]))
    with pytest.raises(ValueError, match=r"observer\.r_force.*plant\.force_sensors"):
        KalmanObserver(P_NOM, r_force=(1.0, 1.0, 1.0)).update(ssp)  # no readings at all


def test_the_scenario_table_checks_kind_and_keys():
    base = dict(SCENARIOS["nominal-sensed"])
    with pytest.raises(ScenarioError, match=r"observer\.kind"):
        get_scenario({**base, "observer": {"kind": "luenberger"}})
    with pytest.raises(ScenarioError, match=r"observer\.c: unknown key for observer\.kind"):
        get_scenario({**base, "observer": {"kind": "kalman", "c": 1000.0}})
    with pytest.raises(ScenarioError, match=r"observer\.q_k: unknown key for observer\.kind "
                       r"= 'ndo'"):
        get_scenario({**base, "observer": {"q_k": 1.0}})
    with pytest.raises(ScenarioError, match=r"observer\.r: expected the five rates"):
        get_scenario({**base, "observer": {"kind": "kalman", "r": [0.1, 0.1]}})
    with pytest.raises(ScenarioError, match=r"observer\.r_force: expected"):
        get_scenario({**base, "observer": {"kind": "kalman", "r_force": [1.0]}})
    with pytest.raises(ScenarioError, match=r"observer\.friction_at_impact"):
        get_scenario({**base, "observer": {"kind": "kalman", "friction_at_impact": 1}})
    with pytest.raises(ScenarioError, match=r"observer\.forces: observer\.kind = 'kalman'"):
        get_scenario({**base, "observer": {"kind": "kalman", "forces": False}})
    sc = get_scenario({**base, "observer": {"kind": "kalman", "forces": True, "q": 1e4}})
    assert sc.observer["kind"] == "kalman"


def test_the_controller_reads_the_filters_rates():
    """``estimate.observer_rates``: the control step reads the rates the filter estimated at
    the inner loop's last sample; without an observer that estimates rates it is refused."""
    cfg = merge(SCENARIOS["nominal-sensed"]["controller"],
                {"estimate": {"observer_rates": True}})
    config = ControllerConfig.from_dict(cfg)
    with pytest.raises(ConfigError, match=r"observer_rates.*kind = 'kalman'"):
        Controller(P_NOM, config, observer=Observer(P_NOM, forces=True))
    with pytest.raises(ConfigError, match=r"observer_rates: needs observer_loop"):
        ControllerConfig.from_dict(merge(cfg, {"estimate": {"observer_loop": "control"}}))
    kf = KalmanObserver(P_NOM, q=1e4, r=NOISY3)
    ctrl = Controller(P_NOM, config, observer=kf)
    plant = Plant(P_NOM, [dist.MeasurementNoise()], seed=3,
                  config=PlantConfig(force_sensors=True))
    theta0 = start_pose(P_NOM)
    meas = plant.reset(theta0, np.zeros(5), Phase.DSP)
    ctrl.reset(start=(theta0, np.zeros(5)))
    for _ in range(3):
        meas = plant.step(ctrl.step(meas), lift_off=False, inner=ctrl.inner)
    _, dtheta, _ = ctrl.read(meas)
    np.testing.assert_array_equal(dtheta, kf.rates_estimate)
    assert abs(meas.dtheta[2] - dtheta[2]) > 1e-3  # not the noisy reading
