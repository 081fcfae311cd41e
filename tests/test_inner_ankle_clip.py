"""The inner loop's ankle within the sole (controller.contact.inner_ankle_clip, issue 14): the
1 kHz loop's u1 is clipped so that u1 + tau_hat_1 stays in [-(toe - m) Fy, (heel - m) Fy] at
the nominal model's base load; off by default, and then the inner loop is as it was."""

from __future__ import annotations

import numpy as np
import pytest

from biped_codegen.control import Controller, ControllerConfig
from biped_codegen.params import default_params
from biped_codegen.poses import start_pose
from biped_codegen.types import Phase, Samples

P = default_params()
PY = {"solver": {"method": "gauss-newton-python", "compile_nlp": False}}
ON = {**PY, "contact": {"enabled": True, "inner_ankle_clip": True}}


def _sample(theta: np.ndarray, phase: Phase) -> Samples:
    return Samples(np.array([0.001]), theta[None, :], np.zeros((1, 5)), np.zeros((1, 5)),
                   np.array([int(phase)]), np.array([0]))


def _prime(ctrl: Controller, u_plan: np.ndarray, tau_hat: np.ndarray) -> None:
    """A plan u_plan made with a zero estimate; the estimate is now tau_hat (no observer:
    the inner loop reads ctrl.tau_hat), in the labels of the sample."""
    ctrl._u_plan, ctrl._tau_ref, ctrl._inner_steps = u_plan.copy(), np.zeros(5), 0
    ctrl.tau_hat = tau_hat.copy()


@pytest.mark.parametrize("phase", [Phase.DSP, Phase.SSP])
def test_clip_bounds_ankle_on_sole(phase):
    ctrl = Controller(P, ControllerConfig.from_dict(ON))
    theta = start_pose(P)
    u_plan = np.array([-250.0, 10.0, 0.0, -5.0, 3.0])
    tau_hat = np.array([20.0, 1.0, 0.0, 0.0, 0.0])
    _prime(ctrl, u_plan, tau_hat)
    u = ctrl._inner_step(_sample(theta, phase))
    raw = u_plan - tau_hat  # the cancellation
    q = raw + tau_hat
    if phase is Phase.DSP:
        acc, lam = ctrl.model.dsp_dynamics(theta, np.zeros(5), q, ctrl._p)
        lam = np.asarray(lam, dtype=float).ravel()
    else:
        acc, lam = ctrl.model.forward_dynamics(theta, np.zeros(5), q, ctrl._p), None
    fy = float(np.asarray(ctrl.model.base_reaction(
        theta, np.zeros(5), np.asarray(acc, dtype=float).ravel(), ctrl._p, lam)).ravel()[1])
    m = ctrl.cfg.contact.cop_margin
    assert fy > 100.0
    assert -(P.toe - m) * fy > -250.0  # the plan's -250 N m is past the toe
    assert u[0] + tau_hat[0] == pytest.approx(-(P.toe - m) * fy, rel=1e-9)
    np.testing.assert_array_equal(u[1:], raw[1:])  # the other joints untouched
    assert ctrl.stats["inner_ankle_clipped"] == 1
    # within the sole: nothing clipped
    _prime(ctrl, np.array([-10.0, 10.0, 0.0, -5.0, 3.0]), tau_hat)
    u = ctrl._inner_step(_sample(theta, phase))
    np.testing.assert_array_equal(u, np.array([-10.0, 10.0, 0.0, -5.0, 3.0]) - tau_hat)
    assert ctrl.stats["inner_ankle_clipped"] == 1


def test_off_by_default_changes_nothing():
    assert ControllerConfig().contact.inner_ankle_clip is False
    assert ControllerConfig.from_dict({"contact": {"enabled": True}}).contact \
        .inner_ankle_clip is False
    theta = start_pose(P)
    u_plan = np.array([-250.0, 10.0, 0.0, -5.0, 3.0])
    tau_hat = np.array([20.0, 1.0, 0.0, 0.0, 0.0])
    off = Controller(P, ControllerConfig.from_dict(PY))
    _prime(off, u_plan, tau_hat)
    u = off._inner_step(_sample(theta, Phase.DSP))
    np.testing.assert_array_equal(u, u_plan - tau_hat)
    assert off.stats["inner_ankle_clipped"] == 0
