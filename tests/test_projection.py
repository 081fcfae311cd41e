"""The inner loop's torques projected onto the contact rows (controller.contact.
inner_projection, control/projection.py, issue 14): torques the ground cannot give are moved
to the nearest ones it can, by the nominal model at the measured state; torques it can give
are left alone; the rear foot's lower bound is dropped while it is unloaded for lift-off."""

from __future__ import annotations

import numpy as np
import pytest

from biped_codegen.compiled import load_model
from biped_codegen.control import Controller, ControllerConfig
from biped_codegen.control.config import ConfigError, Contact
from biped_codegen.control.projection import FORCE_WEIGHT, TORSO_WEIGHT, ContactProjection
from biped_codegen.joints import R, joint_torque
from biped_codegen.params import default_params
from biped_codegen.poses import start_pose
from biped_codegen.types import Phase, Samples

P = default_params()
C = Contact(enabled=True, inner_projection=True)


@pytest.fixture(scope="module")
def proj() -> ContactProjection:
    return ContactProjection(load_model(), P.vector(), (P.heel, P.toe), C, (-300.0, 300.0))


def _rows(proj, theta, dtheta, u, tau, dsp, unloading=False):
    q = u + tau
    return proj.rows(proj.forces(theta, dtheta, q, dsp), q[0], dsp, unloading)


@pytest.mark.parametrize("dsp", [True, False])
def test_a_cop_past_the_toe_is_moved_onto_the_sole(proj, dsp):
    theta, dtheta = start_pose(P), np.zeros(5)
    tau = np.array([20.0, 1.0, 0.0, 0.0, 0.0])
    u0 = np.array([-250.0, 10.0, 0.0, -5.0, 3.0])  # the CoP far past the toe
    assert np.max(_rows(proj, theta, dtheta, u0, tau, dsp)) > 50.0
    v, changed = proj.project(theta, dtheta, u0, tau, dsp)
    assert changed
    assert np.max(_rows(proj, theta, dtheta, v, tau, dsp)) <= 1e-3  # every row holds
    assert np.all(np.abs(v) <= 300.0)
    # the nearest such torques (torque change plus the base force's and the torso
    # acceleration's changes; a convex problem, so no feasible neighbour may be nearer)
    def cost(w):
        df = (proj.forces(theta, dtheta, w + tau, dsp)[:2]
              - proj.forces(theta, dtheta, u0 + tau, dsp)[:2])
        da = (proj.all_rows(theta, dtheta, w + tau, dsp, False, 0.0)[2]
              - proj.all_rows(theta, dtheta, u0 + tau, dsp, False, 0.0)[2])
        return np.sum((w - u0) ** 2) + FORCE_WEIGHT * np.sum(df ** 2) + TORSO_WEIGHT * da ** 2

    rng = np.random.default_rng(0)
    feasible = 0
    for _ in range(300):
        w = v + 0.5 * rng.standard_normal(5)
        if np.max(_rows(proj, theta, dtheta, w, tau, dsp)) <= 0.0:
            feasible += 1
            assert cost(w) >= cost(v) - 1e-6
    assert feasible >= 20
    assert abs(v[0] - u0[0]) == np.max(np.abs(v - u0))  # the ankle moves most


def test_torques_the_ground_can_give_are_left_alone(proj):
    theta, dtheta = start_pose(P), np.zeros(5)
    u, tau = np.array([-10.0, 10.0, 0.0, -5.0, 3.0]), np.zeros(5)
    assert np.max(_rows(proj, theta, dtheta, u, tau, True)) < 0.0
    v, changed = proj.project(theta, dtheta, u, tau, True)
    assert not changed
    np.testing.assert_array_equal(v, u)


def test_friction_and_the_rear_foot_are_kept(proj):
    theta, dtheta = start_pose(P), np.zeros(5)
    tau = np.zeros(5)
    u = np.array([0.0, 0.0, 250.0, -250.0, 0.0])  # the hips pull the feet apart
    before = _rows(proj, theta, dtheta, u, tau, True)
    assert max(before[1], before[2]) > 0.0 or max(before[6], before[7]) > 0.0  # a cone broken
    v, _ = proj.project(theta, dtheta, u, tau, True)
    assert np.max(_rows(proj, theta, dtheta, v, tau, True)) <= 1e-3


def test_an_unloaded_rear_foot_has_no_lower_bound(proj):
    theta, dtheta = start_pose(P), np.zeros(5)
    g = proj.rows(np.array([0.0, 500.0, 0.0, 0.0]), 0.0, True, unloading=False)
    assert g[5] == pytest.approx(C.normal_margin)  # a foot without load breaks the row
    g = proj.rows(np.array([0.0, 500.0, 0.0, 0.0]), 0.0, True, unloading=True)
    assert g[5] == -np.inf
    # unloading torques (the rear load pulled to zero) are not pushed back up
    u = np.array([-20.0, 60.0, 0.0, 0.0, 0.0])
    v, _ = proj.project(theta, dtheta, u, np.zeros(5), True, unloading=True)
    assert np.max(_rows(proj, theta, dtheta, v, np.zeros(5), True, unloading=True)) <= 1e-3


def _sample(theta: np.ndarray, phase: Phase) -> Samples:
    return Samples(np.array([0.001]), theta[None, :], np.zeros((1, 5)), np.zeros((1, 5)),
                   np.array([int(phase)]), np.array([0]))


def test_the_inner_loop_projects_only_when_asked():
    py = {"solver": {"method": "gauss-newton-python", "compile_nlp": False}}
    assert ControllerConfig().contact.inner_projection is False
    off = Controller(P, ControllerConfig.from_dict({**py, "contact": {"enabled": True}}))
    on = Controller(P, ControllerConfig.from_dict(
        {**py, "contact": {"enabled": True, "inner_projection": True}}))
    assert off._projection is None and on.inner is not None
    theta = start_pose(P)
    u_plan = np.array([-250.0, 10.0, 0.0, -5.0, 3.0])
    for ctrl in (off, on):
        ctrl._u_plan, ctrl._tau_ref, ctrl._inner_steps = u_plan.copy(), np.zeros(5), 0
    assert off.inner is None  # no observer, no re-solve: no inner loop at all
    u = on._inner_step(_sample(theta, Phase.DSP))
    assert on.stats["inner_projected"] == 1 and u[0] > -250.0 + 10.0


def test_the_rear_offset_shifts_the_unloaded_rear_cone(proj):
    """While unloading, the rear cone rows hold |lam_x| <= mu (lam_y + rear_offset): the load
    the ground carried beyond the model at refused lift-offs; loaded, the offset is unused."""
    mu = C.mu_plan
    f = np.array([0.0, 500.0, mu * 2.0 - 0.1, -3.0])  # lam_x at lam_y = -3 N by the model
    try:
        for offset, unloading, inside in ((5.0, True, True), (0.0, True, False),
                                          (5.0, False, False)):
            proj.rear_offset = offset
            g = proj.rows(f, 0.0, True, unloading)
            assert bool(max(g[6:]) <= 0) is inside
    finally:
        proj.rear_offset = 0.0



def test_a_pulled_rear_foot_keeps_no_cone_while_unloading():
    """unload_target < 0: torques that pull the rear foot (lam_y <= 0 by the model) lift it
    as they apply, so while unloading the projection drops its cone rows and leaves such
    torques alone; with a target of 0, or not unloading, the same torques are moved."""
    model = load_model()
    theta, dtheta = start_pose(P), np.zeros(5)
    pull = Contact(enabled=True, inner_projection=True, liftoff_unload=True,
                   unload_target=-20.0)
    pr = ContactProjection(model, P.vector(), (P.heel, P.toe), pull, (-300.0, 300.0))
    base = ContactProjection(model, P.vector(), (P.heel, P.toe), C, (-300.0, 300.0))
    # the statics u = R^-T (G - J^T lam) with the rear foot pulled by lam = (30, -20) N
    lam = np.array([30.0, -20.0])
    b = np.linalg.solve(R.T, np.asarray(model.tip_jacobian(theta, P.vector())).T)
    u = joint_torque(np.asarray(model.G(theta, P.vector()), dtype=float).ravel()) - b @ lam
    f = pr.forces(theta, dtheta, u, True)
    assert f[2:] == pytest.approx(lam, abs=1e-6)
    assert pr.pulled(theta, dtheta, u) and not base.pulled(theta, dtheta, u)
    assert not pr.pulled(theta, dtheta, u, bias=np.array([0.0, 0.0, 0.0, 25.0, 0.0]))
    v, changed = pr.project(theta, dtheta, u, np.zeros(5), True, unloading=True)
    assert not changed  # a pull is left alone: the foot leaves with it
    np.testing.assert_array_equal(v, u)
    w, changed = base.project(theta, dtheta, u, np.zeros(5), True, unloading=True)
    assert changed and base.forces(theta, dtheta, w, True)[3] > 0.0  # pressed into the cone
    _, changed = pr.project(theta, dtheta, u, np.zeros(5), True, unloading=False)
    assert changed  # a foot held on the ground keeps its rows


def test_between_control_steps_a_pulled_rear_foot_keeps_its_cone():
    """contact.inner_rear_hold: between control steps (may_lift false), where no lift-off is
    asked, the torques that would pull the rear foot are moved back into its cone; at the
    control step (may_lift), where the lift-off request follows, they are left alone."""
    model = load_model()
    theta, dtheta = start_pose(P), np.zeros(5)
    pull = Contact(enabled=True, inner_projection=True, liftoff_unload=True,
                   unload_target=-20.0, inner_rear_hold=True)
    pr = ContactProjection(model, P.vector(), (P.heel, P.toe), pull, (-300.0, 300.0))
    lam = np.array([10.0, -3.0])  # a pull of a few newtons, with a tangential force
    b = np.linalg.solve(R.T, np.asarray(model.tip_jacobian(theta, P.vector())).T)
    u = joint_torque(np.asarray(model.G(theta, P.vector()), dtype=float).ravel()) - b @ lam
    assert pr.pulled(theta, dtheta, u)
    v, changed = pr.project(theta, dtheta, u, np.zeros(5), True, unloading=True)
    assert not changed
    w, changed = pr.project(theta, dtheta, u, np.zeros(5), True, unloading=True,
                            may_lift=False)
    lx, ly = pr.forces(theta, dtheta, w, True)[2:]
    assert changed and ly > 0.0 and abs(lx) <= pull.mu_plan * ly + 1e-6


def test_the_inner_rear_hold_needs_a_projected_pull():
    with pytest.raises(ConfigError, match="controller.contact.inner_rear_hold.*unload_target"):
        ControllerConfig.from_dict({"contact": {"enabled": True, "inner_projection": True,
                                                "inner_rear_hold": True}})
    ControllerConfig.from_dict({"contact": {"enabled": True, "inner_projection": True,
                                            "liftoff_unload": True, "unload_target": -20.0,
                                            "inner_rear_hold": True}})
