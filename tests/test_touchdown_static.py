"""controller.contact.touchdown_static: at a touchdown the torque-rate reference and the warm
start hold the touchdown pose (R^-T G(theta) minus the estimate), not the legs' old roles."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from biped_codegen.control.config import ConfigError, ControllerConfig
from biped_codegen.control.series import Controller
from biped_codegen.joints import joint_torque
from biped_codegen.params import default_params
from biped_codegen.poses import start_pose
from biped_codegen.relabel import relabel_held
from biped_codegen.types import Measurement, Phase, Samples

P = default_params()
EMPTY = Samples(np.zeros(0), np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 5)),
                np.zeros(0, dtype=int), np.zeros(0, dtype=int))


def _meas(theta, phase, base_x=0.0, steps=0) -> Measurement:
    return Measurement(0.0, np.asarray(theta, float), np.zeros(5), phase, base_x,
                       -0.1 if phase is Phase.DSP else None, EMPTY, steps)


def _touchdown(mode: str, steps_after: int = 1):
    """A controller that saw the start, then a touchdown at a swing-leg-forward pose with
    a plan, u_prev and estimate of the legs' old roles; returns it with what it held before."""
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True, "touchdown_static": mode},
                                      "solver": {"compile_nlp": False}})
    ctrl = Controller(P, cfg)
    theta0 = start_pose(P)
    ctrl.on_touchdown(_meas(theta0, Phase.DSP), theta0, Phase.DSP)  # the start
    rng = np.random.default_rng(3)
    plan = rng.uniform(-50.0, 50.0, ctrl.plan.shape)
    u_prev = np.array([10.0, 140.0, -20.0, -15.0, 5.0])  # stance knee loaded, swing knee not
    ctrl.plan, ctrl.u_prev = plan.copy(), u_prev.copy()
    ctrl.tau_hat = np.array([3.0, -2.0, 1.0, 4.0, -5.0])
    theta1 = start_pose(P, hip=(-0.05, 0.69), rear_foot=(-0.12, 0.0))
    ctrl.on_touchdown(_meas(theta1, Phase.SSP, base_x=0.1, steps=steps_after), theta1,
                      Phase.SSP)
    static = joint_torque(ctrl.model.G(theta1, ctrl._p)) - ctrl.tau_hat
    return ctrl, plan, u_prev, static


@pytest.mark.parametrize("mode", ["off", "rate", "warm", "both"])
def test_the_touchdown_takes_the_static_torques_as_asked(mode):
    ctrl, plan, u_prev, static = _touchdown(mode)
    relabelled_prev = relabel_held(u_prev)
    relabelled_plan = relabel_held(plan.T).T
    # the new stance knee's static torque is far from the old swing knee's relabelled one
    assert abs(static[1] - relabelled_prev[1]) > 50.0
    want_prev = static if mode in ("rate", "both") else relabelled_prev
    want_plan = np.repeat(static[:, None], plan.shape[1], 1) if mode in ("warm", "both") \
        else relabelled_plan
    np.testing.assert_allclose(ctrl.u_prev, want_prev, atol=1e-9)
    np.testing.assert_allclose(ctrl.plan, want_plan, atol=1e-9)


def test_no_touchdown_no_change():
    ctrl, plan, u_prev, _ = _touchdown("both", steps_after=0)
    np.testing.assert_array_equal(ctrl.u_prev, u_prev)
    np.testing.assert_array_equal(ctrl.plan, plan)


def test_a_bad_setting_is_refused():
    with pytest.raises(ConfigError, match="controller.contact.touchdown_static"):
        ControllerConfig.from_dict({"contact": {"touchdown_static": "yes"}})


# -- the closed loop: a robot 8 % lighter than the model, stopping on the strict ground ----------
#: A draw of `make montecarlo`'s model-error row (docs/ranges/model-error.toml, seed 1, run 80)
#: whose stop failed with the relabelled torques.
LIGHTER = {"type": "ParameterMismatch", "mass_scale": 0.9236210454301718,
           "inertia_scale": 0.9720527769367286, "com_scale": 0.91871737060852}


def _stop_run(mode: str) -> dict:
    from biped_codegen.overrides import apply_overrides, parse_overrides
    from biped_codegen.scenarios import SCENARIOS, run_scenario

    sc = copy.deepcopy(SCENARIOS["nominal-sensed"])
    sc["disturbances"] = [LIGHTER]
    sc["observer"] = {"c": 1000.0, "forces": True}
    sc = apply_overrides(sc, parse_overrides([f'controller.contact.touchdown_static="{mode}"']))
    return run_scenario(sc).summary


def _first_touchdown_resolve(mode: str, monkeypatch) -> tuple[np.ndarray, np.ndarray]:
    """`nominal-sensed` up to just after its first touchdown: the torques the event-triggered
    re-solve chose there, and the static torques at that state (N m)."""
    from biped_codegen.overrides import apply_overrides, parse_overrides
    from biped_codegen.scenarios import SCENARIOS, run_scenario

    seen = []
    original = Controller._resolve_at_touchdown

    def spy(self, sample):
        original(self, sample)
        theta = np.asarray(sample.theta[-1], dtype=float)
        static = joint_torque(self.model.G(theta, self._p)) - self.tau_hat
        seen.append((self._u_plan.copy(), static))

    sc = apply_overrides(copy.deepcopy(SCENARIOS["nominal-sensed"]),
                         parse_overrides([f'controller.contact.touchdown_static="{mode}"',
                                          "t_max=0.65"]))
    with monkeypatch.context() as m:
        m.setattr(Controller, "_resolve_at_touchdown", spy)
        run_scenario(sc)
    assert seen, "no touchdown before 0.65 s"
    return seen[0]


def test_the_first_touchdown_re_solve_holds_the_new_stance_knee(monkeypatch):
    """The same state (the walk is identical up to its first touchdown): from the relabelled
    torques the re-solve's first interval gives the new stance knee well under what holds the
    pose; from the static ones it gives about that."""
    u_off, static = _first_touchdown_resolve("off", monkeypatch)
    u_on, static_on = _first_touchdown_resolve("both", monkeypatch)
    np.testing.assert_allclose(static_on, static, atol=1e-9)  # the same touchdown state
    assert static[1] > 120.0  # the stance knee's static torque there
    assert u_off[1] < static[1] - 50.0
    assert abs(u_on[1] - static[1]) < 20.0


def test_the_stop_of_a_lighter_robot_holds_with_the_static_torques():
    """A robot 8 % lighter than the model, on the strict ground, comes to rest with no
    violation. Without the static torques this draw's last touchdown left the knees near
    0 N m for an interval and its re-landed rear foot slipped; that outcome is sensitive to
    rounding (it walks with the solver's tolerance 10 % off), so only the kept side is
    asserted here, and the mechanism above."""
    on = _stop_run("both")
    assert not on["fell"], on["fall_reason"]
    assert on["ended_at_rest"] and abs(on["distance_m"] - 1.2) <= 0.05
    assert all(v == 0 for v in on["contact_violations"].values())


@pytest.mark.parametrize("swaps", [1, 2, 3])
def test_the_labels_swap_once_per_touchdown(swaps):
    """Two touchdowns between control steps (a landing, then the old foot bouncing off and
    landing behind it) swap the labels twice and put them back: the plan, u_prev and the
    estimate are relabelled once per swap, as the observer and the sensor filter do (the
    held ankle torque is dropped at each)."""
    from biped_codegen.control.series import _relabel_joint_torque

    ctrl, plan, u_prev, _ = _touchdown("off", steps_after=swaps)
    want_plan, want_prev, want_tau = plan, u_prev, np.array([3.0, -2.0, 1.0, 4.0, -5.0])
    for _ in range(swaps):
        want_plan = relabel_held(want_plan.T).T
        want_prev = relabel_held(want_prev)
        want_tau = _relabel_joint_torque(want_tau)
    np.testing.assert_allclose(ctrl.plan, want_plan, atol=1e-9)
    np.testing.assert_allclose(ctrl.u_prev, want_prev, atol=1e-9)
    np.testing.assert_allclose(ctrl.tau_hat, want_tau, atol=1e-9)
    if swaps == 2:  # back in the old labels
        np.testing.assert_allclose(ctrl.u_prev[1:], u_prev[1:], atol=1e-9)
        np.testing.assert_allclose(ctrl.tau_hat, [3.0, -2.0, 1.0, 4.0, -5.0], atol=1e-9)


@pytest.mark.parametrize("swaps", [1, 2])
def test_the_inner_loop_relabels_once_per_touchdown(swaps):
    """The same in the inner loop, between two sensor samples (without an event-triggered
    re-solve): the torques it cancels against follow the labels' parity."""
    cfg = ControllerConfig.from_dict({"solver": {"compile_nlp": False}})
    ctrl = Controller(P, cfg)
    theta0 = start_pose(P)
    ctrl.on_touchdown(_meas(theta0, Phase.SSP), theta0, Phase.SSP)
    u_plan = np.array([10.0, 140.0, -20.0, -15.0, 5.0])
    ctrl._u_plan, ctrl._tau_ref, ctrl._inner_steps = u_plan.copy(), np.zeros(5), 0
    sample = Samples(np.array([0.001]), theta0[None, :], np.zeros((1, 5)), u_plan[None, :],
                     np.zeros(1, dtype=int), np.array([swaps]))
    ctrl._inner_step(sample)  # the inner loop's step (a plant calls it at each sample)
    want = u_plan
    for _ in range(swaps):
        want = relabel_held(want)
    np.testing.assert_allclose(ctrl._u_plan, want, atol=1e-9)
    assert ctrl._inner_steps == swaps


def _dsp_touchdown(share: bool, phase: Phase = Phase.DSP):
    """A controller with the load shared in DSP that saw the start, then a touchdown at a
    step-length pose into ``phase``: DSP (the old stance foot 0.3 m behind, still on the
    ground) or SSP (released at the impact)."""
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True, "touchdown_static": "both",
                                                  "dsp_load_share": True,
                                                  "touchdown_share": share},
                                      "solver": {"compile_nlp": False}})
    ctrl = Controller(P, cfg)
    theta0 = start_pose(P)
    ctrl.on_touchdown(_meas(theta0, Phase.DSP), theta0, Phase.DSP)  # the start
    ctrl.tau_hat = np.array([3.0, -2.0, 1.0, 4.0, -5.0])
    theta1 = start_pose(P, hip=(-0.12, 0.69), rear_foot=(-0.3, 0.0))
    ctrl.on_touchdown(_meas(theta1, phase, base_x=0.3, steps=1), theta1, phase)
    return ctrl, theta1


@pytest.mark.parametrize("share", [False, True])
def test_a_touchdown_into_double_support_takes_the_shared_statics(share):
    """contact.touchdown_share: at a touchdown into DSP the warm start and the rate reference
    hold the pose with the load shared (``load_share``), so the nominal model puts the rear
    foot's force inside the planning cone with at least the normal margin. Without it they
    are R^-T G(theta), which puts the whole weight on the new base foot: the rear foot
    carries nothing."""
    from biped_codegen.control.projection import dynamics_and_forces

    ctrl, theta1 = _dsp_touchdown(share)
    c = ctrl.cfg.contact
    lo, hi = ctrl.cfg.paper.limits.torque
    held = ctrl.load_share(theta1) if share else joint_torque(ctrl.model.G(theta1, ctrl._p))
    want = np.clip(held - ctrl.tau_hat, lo, hi)
    np.testing.assert_allclose(ctrl.u_prev, want, atol=1e-9)
    np.testing.assert_allclose(ctrl.plan, np.repeat(want[:, None], ctrl.plan.shape[1], 1),
                               atol=1e-9)
    lam = dynamics_and_forces(ctrl.model, ctrl._p, theta1, np.zeros(5),
                              ctrl.u_prev + ctrl.tau_hat, True)[1][2:]
    if share:
        assert lam[1] >= c.normal_margin - 1e-6, lam
        assert abs(lam[0]) <= c.mu_plan * lam[1] + 1e-6, lam
    else:
        assert abs(lam[1]) < 1e-6, lam


def test_the_shared_statics_in_single_support_and_their_prerequisites():
    """touchdown_share changes nothing at a touchdown into SSP (the old base foot released at
    the impact): the statics are R^-T G(theta) then. Without the shared load or the
    touchdown statics it is refused, naming the key."""
    ctrl, theta1 = _dsp_touchdown(True, Phase.SSP)
    lo, hi = ctrl.cfg.paper.limits.torque
    g_static = np.clip(joint_torque(ctrl.model.G(theta1, ctrl._p)) - ctrl.tau_hat, lo, hi)
    np.testing.assert_allclose(ctrl.u_prev, g_static, atol=1e-9)
    assert ControllerConfig().contact.touchdown_share is False
    for contact in ({"enabled": True, "touchdown_static": "both", "touchdown_share": True},
                    {"enabled": True, "dsp_load_share": True, "touchdown_share": True}):
        with pytest.raises(ConfigError, match="controller.contact.touchdown_share"):
            ControllerConfig.from_dict({"contact": contact})
