"""The controller's measurement filter (control/filter.py) and its settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biped_codegen.control.config import ControllerConfig, Departures, Estimate
from biped_codegen.control.filter import MeasurementFilter
from biped_codegen.relabel import relabel
from biped_codegen.types import Samples

H = 1e-3  # s, the sensor rate


def _samples(t, theta, dtheta, phase=None, steps=None) -> Samples:
    n = len(t)
    return Samples(np.asarray(t, float), np.asarray(theta, float), np.asarray(dtheta, float),
                   np.zeros((n, 5)), np.zeros(n, int) if phase is None else np.asarray(phase),
                   np.zeros(n, int) if steps is None else np.asarray(steps))


def test_noise_is_reduced_as_documented_and_other_joints_pass_through():
    rng = np.random.default_rng(3)
    n = 4000
    t = np.arange(n) * H
    theta = np.tile([0.1, -0.2, 0.0, 3.0, 3.2], (n, 1))
    dtheta = np.zeros((n, 5))
    noisy_th, noisy_w = theta.copy(), dtheta.copy()
    noisy_th[:, 2] += rng.normal(0.0, 0.1, n)
    noisy_w[:, 2] += rng.normal(0.0, math.sqrt(0.1), n)
    f = MeasurementFilter(0.05, 0.01, joints=(2,))
    out = f.update(_samples(t, noisy_th, noisy_w))
    settled = slice(1000, None)
    sd_th = out.theta[settled, 2].std()
    sd_w = out.dtheta[settled, 2].std()
    assert sd_w <= 1.5 * math.sqrt(0.1) * math.sqrt(H / (2 * 0.01))  # ~0.07 rad/s
    assert sd_th <= 0.1 / 3  # at least 3x less than the 0.1 rad of the sensor
    np.testing.assert_array_equal(out.theta[:, [0, 1, 3, 4]], noisy_th[:, [0, 1, 3, 4]])
    np.testing.assert_array_equal(out.dtheta[:, [0, 1, 3, 4]], noisy_w[:, [0, 1, 3, 4]])


def test_a_ramp_is_followed_with_the_rate_lag_only():
    n = 500
    t = np.arange(n) * H
    rate = 1.0  # rad/s
    theta = np.zeros((n, 5))
    theta[:, 2] = rate * t
    dtheta = np.zeros((n, 5))
    dtheta[:, 2] = rate
    f = MeasurementFilter(0.05, 0.01, joints=(2,))
    # split across two calls: the state carries over
    a = f.update(_samples(t[:250], theta[:250], dtheta[:250]))
    b = f.update(_samples(t[250:], theta[250:], dtheta[250:]))
    out_th = np.concatenate((a.theta[:, 2], b.theta[:, 2]))
    out_w = np.concatenate((a.dtheta[:, 2], b.dtheta[:, 2]))
    assert abs(out_w[-1] - rate) < 1e-9  # a constant rate is reproduced exactly
    assert abs(out_th[-1] - theta[-1, 2]) < 1e-6


def test_touchdown_relabels_the_state_and_restarts_the_rates():
    f = MeasurementFilter(0.05, 0.01, joints=range(5))
    th = np.array([0.3, -0.4, 0.02, 2.8, 3.5])
    w = np.array([0.5, -0.2, 0.1, 1.0, 2.0])
    f.update(_samples([0.0], th[None], w[None]))
    sw = relabel(th, w)
    w_plus = np.array([-0.3, 0.4, -0.1, 0.2, 0.1])  # after the impact
    out = f.update(_samples([H], sw.theta[None], w_plus[None], phase=[1], steps=[1]))
    np.testing.assert_allclose(out.dtheta[0], w_plus)  # rates restart at the measured ones
    np.testing.assert_allclose(out.theta[0], sw.theta + H * w_plus, atol=1e-3)


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="tau_angle"):
        MeasurementFilter(0.0, 0.01, joints=(2,))
    with pytest.raises(ValueError, match="joints"):
        MeasurementFilter(0.05, 0.01, joints=(7,))
    with pytest.raises(ValueError, match="controller.estimate.measurement_filter"):
        Estimate(measurement_filter=(0.05, -1.0))
    with pytest.raises(ValueError, match="controller.departures.hip_band"):
        Departures(hip_band=(0.72, 0.69))
    for group, name in ((Departures, "w_torque_rate"), (Estimate, "filter_s"),
                        (Departures, "set_down_weight")):
        with pytest.raises(ValueError, match=f"{group.KEY}.{name}"):
            group(**{name: -1.0})
    # lists (as from TOML) become tuples
    assert Estimate(measurement_filter=[0.05, 0.01]).measurement_filter == (0.05, 0.01)


def test_literal_undoes_the_robustness_settings():
    lit = ControllerConfig.literal()
    dep = lit.departures
    assert dep.hip_band is None and dep.w_torque_rate == 0.0 and lit.estimate.filter_s == 0.0
    assert dep.set_down_weight == 0.0 and dep.lift_reward == 0.0
    assert dep.w_torso_angle == 0.0 and dep.w_torso_rate == 0.0
    assert dep.swing_speed_cap == math.inf and dep.liftoff_rule == "reaction"
    assert dep.past_step_weight == 0.0 and dep.min_normal_force == -math.inf
    assert dep.landing_depth == 0.0
    # the groups the paper does not touch stay as the defaults
    default = ControllerConfig()
    assert (lit.paper, lit.weights, lit.soft, lit.solver) == (
        default.paper, default.weights, default.soft, default.solver)


def test_torque_rate_term_weighs_the_change_from_the_torques_applied_last():
    import casadi as ca

    from biped_codegen.control.nlp import Context, torque_rate

    tq = ca.MX.sym("u", 5, 3)
    prev = ca.MX.sym("p", 5)
    cfg = ControllerConfig.from_dict({"departures": {"w_torque_rate": 4e-4}})
    ctx = Context(cfg, False, [], [], [], tq, {"u_prev": prev}, [], toe=0.2, heel=0.0)
    terms = torque_rate(ctx, (3, 4))
    f = ca.Function("r", [tq, prev], [ca.vertcat(*terms.r)])
    u = np.arange(15.0).reshape(5, 3, order="F")
    p = np.array([1.0, 2.0, 3.0, 10.0, -5.0])
    r = np.asarray(f(u, p)).ravel()
    expect = [u[3, 0] - p[3], u[4, 0] - p[4], u[3, 1] - u[3, 0], u[4, 1] - u[4, 0],
              u[3, 2] - u[3, 1], u[4, 2] - u[4, 1]]
    np.testing.assert_allclose(r, 0.02 * np.array(expect))  # sqrt(4e-4) = 0.02


def test_controller_refuses_to_run_its_observer_without_the_inner_loop():
    from biped_codegen.control import Controller
    from biped_codegen.observer import Observer
    from biped_codegen.params import default_params
    from biped_codegen.plant import Plant
    from biped_codegen.poses import start_pose

    p = default_params()
    ctrl = Controller(p, ControllerConfig(), observer=Observer(p))
    plant = Plant(p)
    meas = plant.reset(start_pose(p), np.zeros(5), "DSP")
    meas = plant.step(ctrl.step(meas), lift_off=ctrl.lift_off)  # inner loop not passed
    with pytest.raises(RuntimeError, match="inner=ctrl.inner"):
        ctrl.step(meas)
    # with it, the observer sees every sample and the controller runs on
    ctrl.reset()
    plant = Plant(p)
    meas = plant.reset(start_pose(p), np.zeros(5), "DSP")
    for _ in range(3):
        meas = plant.step(ctrl.step(meas), lift_off=ctrl.lift_off, inner=ctrl.inner)
    assert ctrl.observer.state["t"] == pytest.approx(meas.samples.t[-1])


def test_a_known_start_replaces_the_first_samples_noise_on_the_filtered_joints():
    """With ``start`` the filter begins at the known state; without it, at the first sample."""
    th0 = np.array([0.4, -0.6, 0.0, 2.7, 3.8])
    noisy = th0 + np.array([0.01, 0.02, 0.3, 0.04, 0.05])
    rates = np.array([0.1, 0.2, 2.0, 0.3, 0.4])
    first = _samples([0.0], [noisy], [rates])
    f = MeasurementFilter(0.05, 0.01, joints=(2,))
    f.reset(start=(th0, np.zeros(5)))
    out = f.update(first)
    assert out.theta[0, 2] == th0[2] and out.dtheta[0, 2] == 0.0
    np.testing.assert_array_equal(out.theta[0, [0, 1, 3, 4]], noisy[[0, 1, 3, 4]])
    np.testing.assert_array_equal(out.dtheta[0, [0, 1, 3, 4]], rates[[0, 1, 3, 4]])
    # the next sample is filtered from the known start, not from the noisy first one
    out = f.update(_samples([H], [noisy], [rates]))
    assert abs(out.theta[0, 2] - th0[2]) < 0.05 * abs(noisy[2] - th0[2])
    f.reset()
    assert f.update(first).theta[0, 2] == noisy[2]
    with pytest.raises(ValueError, match="NaN"):
        f.reset(start=(np.full(5, np.nan), np.zeros(5)))


def test_torso_regulation_adds_angle_and_rate_residuals_to_the_torso_nmpc_only_when_asked():
    import casadi as ca

    from biped_codegen.control import nlp, torso
    from biped_codegen.params import default_params

    def residuals(cfg: ControllerConfig, theta3: float, dtheta3: float) -> np.ndarray:
        th, dth, y = ca.MX.sym("th", 5), ca.MX.sym("dth", 5), ca.MX.sym("y", 10)
        data = {"rear_rel": ca.MX(0.0), "p": ca.MX(ca.DM(default_params().vector())),
                "tau_hat": ca.MX.zeros(5)}
        ctx = nlp.Context(cfg, False, [th], [dth], [y], ca.MX.zeros(5, 1), data, [],
                          toe=0.2, heel=0.0)
        f = ca.Function("r", [th, dth, y], [ca.vertcat(*torso.terms(ctx).r)])
        theta = np.array([0.3, -0.3, theta3, 2.8, 3.5])
        dtheta = np.array([0.0, 0.0, dtheta3, 0.0, 0.0])
        return np.asarray(f(theta, dtheta, np.zeros(10))).ravel()

    def cfg(wa: float, wr: float) -> ControllerConfig:
        return ControllerConfig.from_dict({"departures": {"w_torso_angle": wa,
                                                          "w_torso_rate": wr}})

    paper = residuals(cfg(0.0, 0.0), 0.03, -0.2)
    on = residuals(cfg(400.0, 25.0), 0.03, -0.2)
    assert on.size == paper.size + 2
    np.testing.assert_allclose(on[-2:], [20.0 * 0.03, 5.0 * -0.2])  # sqrt(400), sqrt(25)
    with pytest.raises(ValueError, match="controller.departures.w_torso_angle"):
        Departures(w_torso_angle=-1.0)


def test_the_model_aided_rate_follows_an_acceleration_without_lag():
    """A constant acceleration: without the model the rate lags by about tau_rate a; with a
    model that knows it, the rate and angle are exact. The model sees the torques held into
    each sample and the phase."""
    n, acc = 400, 2.0  # rad/s^2
    t = np.arange(n) * H
    theta, dtheta = np.zeros((n, 5)), np.zeros((n, 5))
    theta[:, 2], dtheta[:, 2] = 0.5 * acc * t**2, acc * t
    seen = []

    def accel(th, dth, u, phase):
        seen.append((u.copy(), phase))
        out = np.zeros(5)
        out[2] = acc
        return out

    plain = MeasurementFilter(0.05, 0.01, joints=(2,)).update(_samples(t, theta, dtheta))
    aided = MeasurementFilter(0.05, 0.01, joints=(2,), accel=accel).update(
        _samples(t, theta, dtheta))
    lag = acc * t[-1] - plain.dtheta[-1, 2]
    assert 0.8 * 0.01 * acc < lag < 1.2 * 0.01 * acc
    # exact to the integration of the angle (h w per sample: second order in h)
    assert abs(aided.dtheta[-1, 2] - acc * t[-1]) < 1e-9
    assert abs(aided.theta[-1, 2] - theta[-1, 2]) < 1e-3 * abs(theta[-1, 2])
    assert len(seen) == n - 1 and all(p == 0 for _, p in seen)


def test_the_controller_gives_its_filter_the_model_when_asked():
    from biped_codegen.control.series import Controller

    cfg = ControllerConfig().with_(**{"estimate.measurement_filter": (0.05, 0.01)})
    assert Controller(config=cfg).mfilter.accel is None
    ctrl = Controller(config=cfg.with_(**{"estimate.measurement_filter_model": True}))
    theta = np.array([0.1, -0.2, 0.05, 3.0, 3.3])
    dtheta = np.array([0.3, -0.1, 0.2, 0.5, -0.4])
    u = np.array([10.0, 50.0, -5.0, 3.0, 1.0])
    ctrl.tau_hat = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    np.testing.assert_allclose(ctrl.mfilter.accel(theta, dtheta, u, 0),
                               ctrl.model.forward_dynamics(theta, dtheta, u + ctrl.tau_hat,
                                                           ctrl.params), rtol=1e-12)
    np.testing.assert_allclose(ctrl.mfilter.accel(theta, dtheta, u, 1),
                               ctrl.model.dsp_dynamics(theta, dtheta, u + ctrl.tau_hat,
                                                       ctrl.params)[0], rtol=1e-12)


def test_given_rates_are_integrated_instead_of_the_filters_own():
    # estimate.filter_observer_rates: the angles integrate the rates handed in (an observer's
    # estimate at the last sample). A ramp measured with a noisy angle and a rate 0.5 rad/s
    # off: integrating the exact rate tracks it to the angle noise's share only, integrating
    # the filter's own (wrong) rate lags by tau_angle times the rate's error
    rng = np.random.default_rng(5)
    n, rate = 2000, 1.0
    t = np.arange(n) * H
    theta = np.zeros((n, 5))
    theta[:, 2] = rate * t
    noisy = theta.copy()
    noisy[:, 2] += rng.normal(0.0, 0.1, n)
    dtheta = np.zeros((n, 5))
    dtheta[:, 2] = rate + 0.5  # a biased rate sensor
    errs = {}
    for given in (False, True):
        f = MeasurementFilter(0.2, 1e-4, joints=(2,))
        out = []
        for k in range(n):
            rates = np.full(5, rate) if given else None
            out.append(f.update(_samples(t[k:k + 1], noisy[k:k + 1], dtheta[k:k + 1]),
                                rates).theta[0, 2])
        errs[given] = np.asarray(out)[1000:] - theta[1000:, 2]
    assert abs(errs[False].mean()) == pytest.approx(0.2 * 0.5, rel=0.1)  # the lag
    assert abs(errs[True].mean()) < 0.01
    assert errs[True].std() < 0.1 * math.sqrt(H / (2 * 0.2)) * 1.5  # the angle noise's share


def test_given_rates_are_not_used_across_a_touchdown():
    f = MeasurementFilter(0.05, 1e-4, joints=(2,))
    th = np.array([[0.1, -0.2, 0.05, 3.0, 3.2]])
    f.update(_samples([0.0], th, np.zeros((1, 5))))
    th1 = relabel(th[0], np.zeros(5)).theta[None, :]
    # a touchdown sample: the rates in the old labels are not integrated (huge on purpose)
    out = f.update(_samples([H], th1, np.zeros((1, 5)), steps=[1]), np.full(5, 1e3))
    assert abs(out.theta[0, 2] - th1[0, 2]) < 1e-9


def test_the_filter_reads_the_observers_rates_only_with_its_settings():
    from biped_codegen.control.config import ConfigError
    with pytest.raises(ConfigError, match="filter_observer_rates.*observer_rates"):
        ControllerConfig.from_dict({"estimate": {"filter_observer_rates": True,
                                                 "observer_loop": "sample",
                                                 "measurement_filter": [0.2, 1e-4]}})
    with pytest.raises(ConfigError, match="filter_observer_rates.*measurement_filter"):
        ControllerConfig.from_dict({"estimate": {"filter_observer_rates": True,
                                                 "observer_loop": "sample",
                                                 "observer_rates": True}})
