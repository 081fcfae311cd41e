"""controller.contact.dsp_load_share (off): the static torques that share a DSP pose's load
between the legs, and the swing NMPC's DSP energy term weighed against them."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from biped_codegen.control import Controller, ControllerConfig
from biped_codegen.control.series import _cone_least_squares
from biped_codegen.joints import joint_torque
from biped_codegen.params import default_params
from biped_codegen.poses import start_pose


@pytest.fixture(scope="module")
def heavy():
    p = default_params().perturbed(1.5, 1.5, 1.5)  # case 1's links
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True, "dsp_load_share": True}})
    return Controller(p, cfg), start_pose(p)


def test_the_share_holds_the_pose_still_with_the_rear_foot_in_the_cone(heavy):
    ctrl, theta = heavy
    u = ctrl.load_share(theta)
    acc, lam = ctrl.model.dsp_dynamics(theta, np.zeros(5), u, ctrl._p)
    assert np.abs(acc).max() < 1e-8
    c = ctrl.cfg.contact
    assert lam[1] >= c.normal_margin - 1e-9 and abs(lam[0]) <= c.mu_plan * lam[1] + 1e-9


def test_the_share_relieves_the_stance_knee(heavy):
    # R^-T G alone (the rear foot carrying nothing) puts ~245 N m on the heavy robot's front
    # knee in its start pose; the shared load splits it between the knees
    ctrl, theta = heavy
    alone = joint_torque(ctrl.model.G(theta, ctrl._p))
    u = ctrl.load_share(theta)
    assert abs(u[1]) < 0.6 * abs(alone[1])
    assert np.sum(u**2) < np.sum(alone**2)


def test_cone_least_squares_keeps_the_cone():
    rng = np.random.default_rng(3)
    for _ in range(200):
        b = rng.normal(size=(5, 2))
        a = rng.normal(size=5) * 100
        lam = _cone_least_squares(b, a, 0.6, 20.0)
        assert lam[1] >= 20.0 - 1e-9 and abs(lam[0]) <= 0.6 * lam[1] + 1e-9
        # no feasible point on a fine grid of the cone does better
        ys = np.linspace(20.0, 400.0, 60)
        grid = np.array([(s * y, y) for y in ys for s in np.linspace(-0.6, 0.6, 41)])
        best = min(np.sum((a - b @ g) ** 2) for g in grid)
        assert np.sum((a - b @ lam) ** 2) <= best + 1e-6


def test_the_swing_dsp_energy_is_weighed_against_the_share(heavy):
    ctrl, theta = heavy
    prob = ctrl.problems[("swing", True)]
    U, P, r_main, _, _ = prob.symbols
    f = ca.Function("r", [U, P], [r_main])
    data = dict(x0=np.concatenate((theta, np.zeros(5))), p=ctrl._p, tau_hat=np.zeros(5),
                rear_rel=-0.1, s_offset=0.0, step_length=0.1, u_prev=np.zeros(5),
                load_share=ctrl.load_share(theta))
    share = data["load_share"][[3, 4]]
    Ps = prob.layout.pack(plan=np.zeros((5, 3)), **data)
    Pz = prob.layout.pack(plan=np.zeros((5, 3)), **{**data, "load_share": np.zeros(5)})
    at_share = np.tile(share, 3)
    # the energy residuals vanish at the share, and are the plain torques without it
    r_s = np.asarray(f(at_share, Ps)).ravel()[:6]
    r_z = np.asarray(f(at_share, Pz)).ravel()[:6]
    assert np.abs(r_s).max() < 1e-9
    assert np.abs(r_z).max() > 1.0


def test_while_unloading_the_share_puts_the_ramps_load_on_the_rear_foot(heavy):
    ctrl, theta = heavy
    for target in (300.0, 60.0, 0.0):
        u = ctrl.load_share(theta, target)
        acc, lam = ctrl.model.dsp_dynamics(theta, np.zeros(5), u, ctrl._p)
        assert np.abs(acc).max() < 1e-8
        assert lam[1] == pytest.approx(target, abs=1e-6)
        assert abs(lam[0]) <= ctrl.cfg.contact.mu_plan * target + 1e-6
    # unloaded, the front leg holds the robot alone: the knee's torque is R^-T G's
    alone = joint_torque(ctrl.model.G(theta, ctrl._p))
    assert ctrl.load_share(theta, 0.0) == pytest.approx(alone, abs=1e-6)


def test_while_unloading_the_rear_plan_follows_the_ramp(heavy):
    # the NMPCs solved before the swing NMPC plan with the plan's rear-leg torques: while
    # unloading they are the shares at the ramp's load, not the full share of the last solve
    ctrl, theta = heavy
    ctrl.reset()
    ctrl.tau_hat = np.array([0.0, -20.0, 10.0, -5.0, 30.0])  # applied = share - estimate
    ctrl._unload = True
    ctrl.plan[:, :] = ctrl.load_share(theta)[:, None]
    load = ctrl.rear_load(theta, np.zeros(5), ctrl.u_prev)
    first = ctrl._load_share_now(theta, True, load)
    c = ctrl.cfg.contact
    assert first == pytest.approx(
        ctrl.load_share(theta, max(c.unload_target, load - c.unload_rate * ctrl.dt)))
    for k in range(ctrl.plan.shape[1]):
        target = max(c.unload_target, load - c.unload_rate * (k + 1) * ctrl.dt)
        assert ctrl.plan[[3, 4], k] == pytest.approx(
            ctrl.load_share(theta, target)[[3, 4]] - ctrl.tau_hat[[3, 4]])
    assert ctrl.plan[3, 0] != pytest.approx(ctrl.load_share(theta)[3])
    ctrl.reset()
