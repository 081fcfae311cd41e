"""The controller's named steps one at a time: lift-off decision, solver-failure fallback,
relabelling at touchdown, and the inner loop across a touchdown inside an interval."""

from __future__ import annotations

import numpy as np
import pytest

from biped_codegen.control import Controller, ControllerConfig
from biped_codegen.control.config import Departures
from biped_codegen.control.series import MIN_STEP_LENGTH, _relabel_joint_torque
from biped_codegen.control.solvers import SolveInfo
from biped_codegen.joints import R
from biped_codegen.params import default_params
from biped_codegen.poses import start_pose
from biped_codegen.relabel import relabel, relabel_held
from biped_codegen.types import Measurement, Phase, Samples

P = default_params()


@pytest.fixture(scope="module")
def ctrl() -> Controller:
    return Controller(P)


def _meas(theta, phase=Phase.DSP, base_x=0.0, rear_x=-0.1, steps=0) -> Measurement:
    theta = np.asarray(theta, dtype=float)
    empty = Samples(np.zeros(0), np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 5)),
                    np.zeros(0), np.zeros(0))
    return Measurement(0.0, theta, np.zeros(5), phase, base_x,
                       rear_x if phase is Phase.DSP else None, empty, steps)


def _com_rel(ctrl: Controller, theta) -> float:
    return float(ctrl.model.points(np.asarray(theta, float), ctrl._p)["com"][0])


def test_lift_off_is_asked_once_the_com_passes_the_front_ankle(ctrl):
    behind = start_pose(P)
    ahead = behind + np.array([0.35, 0.35, 0.0, 0.35, 0.35])  # the whole robot leans forward
    assert _com_rel(ctrl, behind) < 0 < _com_rel(ctrl, ahead)
    ctrl.reset()
    ctrl.on_touchdown(_meas(behind), behind, Phase.DSP)  # the first measurement: the start
    assert ctrl.decide_lift_off(_meas(ahead), ahead, dsp=True)
    assert not ctrl.decide_lift_off(_meas(behind), behind, dsp=True)
    assert not ctrl.decide_lift_off(_meas(ahead, Phase.SSP), ahead, dsp=False)  # SSP: no


def test_lift_off_is_refused_while_stopping(ctrl):
    """Within ~2 cm of the goal (alpha < 1/2) the robot stays on both feet, unless the
    stopping rule is off (set_down_weight = 0)."""
    start = start_pose(P)
    ahead = start + np.array([0.35, 0.35, 0.0, 0.35, 0.35])
    ctrl.reset()
    ctrl.on_touchdown(_meas(start), start, Phase.DSP)
    goal = ctrl.cfg.paper.distance
    near_goal = _meas(ahead, base_x=goal)  # travelled > distance: alpha < 0
    assert ctrl.alpha(near_goal) < 0.5
    assert not ctrl.decide_lift_off(near_goal, ahead, dsp=True)
    off = Controller(P, ControllerConfig.from_dict({"departures": {"set_down_weight": 0.0}}))
    off.on_touchdown(_meas(start), start, Phase.DSP)
    assert off.decide_lift_off(near_goal, ahead, dsp=True)
    reaction = Controller(P, ControllerConfig.from_dict(
        {"departures": {"liftoff_rule": "reaction"}}))
    reaction.on_touchdown(_meas(start), start, Phase.DSP)
    assert not reaction.decide_lift_off(_meas(ahead), ahead, dsp=True)  # the plant decides


def test_once_stopping_no_lift_off_is_asked_again():
    """stay_stopped: after alpha < 1/2 once, a CoM estimate back behind the goal (alpha >= 1/2,
    e.g. from sensor noise) asks no lift-off; without it, it does; hold(False) clears it."""
    start = start_pose(P)
    ahead = start + np.array([0.35, 0.35, 0.0, 0.35, 0.35])
    goal = ControllerConfig().paper.distance
    for stay in (True, False):
        c = Controller(P, ControllerConfig.from_dict({"departures": {"stay_stopped": stay}}))
        c.on_touchdown(_meas(start), start, Phase.DSP)
        walking = _meas(ahead, base_x=goal / 2)
        assert c.alpha(walking) > 0.5 and c.decide_lift_off(walking, ahead, dsp=True)
        near_goal = _meas(ahead, base_x=goal)
        assert c.alpha(near_goal) < 0.5 and not c.decide_lift_off(near_goal, ahead, dsp=True)
        assert c.decide_lift_off(walking, ahead, dsp=True) is (not stay)
    held = Controller(P)
    held.on_touchdown(_meas(start), start, Phase.DSP)
    held.hold(True)
    assert not held.decide_lift_off(_meas(ahead), ahead, dsp=True)  # alpha = 0 while held
    held.hold(False)
    assert held.decide_lift_off(_meas(ahead), ahead, dsp=True)  # holding was not arriving
    assert Departures.paper().stay_stopped is False


class _Failing:
    """A solver that fails (or stops at max_iter) and returns garbage."""

    def __init__(self, status: str, value: float = 1e6) -> None:
        self.status, self.value = status, value
        self.calls = 0

    def solve(self, U0, P):
        self.calls += 1
        return np.full_like(U0, self.value), SolveInfo(self.status, 3, 0.0, 0.0)


def test_a_failed_solve_keeps_the_clipped_warm_start_and_is_counted():
    ctrl = Controller(P)
    key = ("swing", True)
    real = ctrl.solvers[key]
    ctrl.solvers[key] = fail = _Failing("failed: test")
    theta = start_pose(P)
    ctrl.on_touchdown(_meas(theta), theta, Phase.DSP)
    ctrl.plan[:, :] = 0.0
    ctrl.plan[3, :] = 500.0  # beyond the 300 N m limit: the fallback clips it
    ctrl.plan[4, :] = -20.0
    ctrl.solve_series(_meas(theta), theta, np.zeros(5), dsp=True)
    assert fail.calls == 1
    np.testing.assert_array_equal(ctrl.plan[3, :], 300.0)
    np.testing.assert_array_equal(ctrl.plan[4, :], -20.0)
    assert ctrl.stats["failures"] == 1 and ctrl.stats["solves"] == 3
    assert ctrl.stats["max_iter"] == 0
    ctrl.solvers[key] = _Failing("max_iter", 12.5)  # a max_iter result is used, counted apart
    ctrl.solve_series(_meas(theta), theta, np.zeros(5), dsp=True)
    assert ctrl.stats["max_iter"] == 1 and ctrl.stats["failures"] == 1
    np.testing.assert_array_equal(ctrl.plan[3:5, :], 12.5)
    ctrl.solvers[key] = real


def test_a_touchdown_relabels_the_plan_the_last_torques_and_the_estimate(ctrl):
    theta = start_pose(P)
    ctrl.reset()
    ctrl.on_touchdown(_meas(theta, base_x=0.0), theta, Phase.DSP)
    rng = np.random.default_rng(4)
    plan, u_prev, tau = rng.normal(size=(5, 3)), rng.normal(size=5), rng.normal(size=5)
    ctrl.plan, ctrl.u_prev, ctrl.tau_hat = plan.copy(), u_prev.copy(), tau.copy()
    ctrl.on_touchdown(_meas(theta, base_x=0.23, steps=1), theta, Phase.DSP)
    np.testing.assert_array_equal(ctrl.plan, relabel_held(plan.T).T)
    np.testing.assert_array_equal(ctrl.u_prev, relabel_held(u_prev))
    # the estimate is the same physical torque: its generalized force, relabelled
    np.testing.assert_allclose(R.T @ ctrl.tau_hat, relabel(None, force=R.T @ tau).force,
                               atol=1e-12)
    assert ctrl.step_length == pytest.approx(0.23)
    # a second measurement in the same labels changes nothing
    ctrl.on_touchdown(_meas(theta, base_x=0.23, steps=1), theta, Phase.DSP)
    np.testing.assert_array_equal(ctrl.plan, relabel_held(plan.T).T)
    # a foot set down in place counts as the shortest step
    ctrl.on_touchdown(_meas(theta, base_x=0.24, steps=2), theta, Phase.DSP)
    assert ctrl.step_length == MIN_STEP_LENGTH


def test_the_inner_loop_relabels_its_reference_at_a_touchdown_inside_an_interval():
    """Run the nominal walk with the observer until a touchdown falls inside an interval; the
    inner loop's torques after it are the relabelled plan minus the relabelled change of the
    estimate."""
    from biped_codegen.observer import Observer
    from biped_codegen.plant import Plant

    ctrl = Controller(P, observer=Observer(P))
    plant = Plant(P)
    meas = plant.reset(start_pose(P), np.zeros(5), "DSP")
    ctrl.reset(start=(start_pose(P), np.zeros(5)))
    seen = []

    def inner(sample):
        before = (ctrl._u_plan.copy(), ctrl._tau_ref.copy(), ctrl._inner_steps)
        u = ctrl.inner(sample)
        seen.append((int(sample.steps[-1]), before, u, ctrl.observer.estimate))
        return u

    while meas.t < 1.5 and meas.steps == 0:
        meas = plant.step(ctrl.step(meas), lift_off=ctrl.lift_off, inner=inner)
        assert plant.fall is None
    assert meas.steps == 1, "no touchdown within 1.5 s"
    i = next(i for i, s in enumerate(seen) if s[0] == 1)
    assert seen[i][1][2] == 0, "the touchdown fell on a control instant: nothing to test"
    steps, (u_plan, tau_ref, _), u, t_hat = seen[i]
    expect = relabel_held(u_plan) - (np.linalg.solve(R.T, t_hat) - _relabel_joint_torque(tau_ref))
    np.testing.assert_allclose(u, np.clip(expect, -300, 300), atol=1e-9)
    assert ctrl._inner_steps == 1


def test_hold_moves_the_goal_to_the_start_and_back_exactly():
    ctrl = Controller(P)
    theta = start_pose(P)
    with pytest.raises(RuntimeError, match="Controller.hold"):
        ctrl.hold(True)
    ctrl.on_touchdown(_meas(theta), theta, Phase.DSP)
    walking = ctrl.alpha(_meas(theta))
    ctrl.hold(True)
    ctrl.hold(True)  # twice is once
    assert walking > 0.99  # far from the goal: walking on
    assert ctrl.alpha(_meas(theta)) == pytest.approx(0.0, abs=1e-12)  # at it: stopping
    ctrl.hold(False)
    assert ctrl.alpha(_meas(theta)) == walking
    ctrl.reset()
    ctrl.on_touchdown(_meas(theta), theta, Phase.DSP)
    ctrl.hold(False)  # not held: nothing to undo
    assert ctrl.alpha(_meas(theta)) == walking
