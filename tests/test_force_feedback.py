"""The feet's force/torque sensors (plant.force_sensors) and the contact rows that read them
(controller.contact.force_feedback, issue 14): each plant reports the forces its ground gives,
the controller's rows then hold on those forces (the last reading plus the nominal model's
change from it) instead of on the nominal model's, which a heavier robot does not obey."""

from __future__ import annotations

import copy

import casadi as ca
import numpy as np
import pytest

from biped_codegen import disturbances as dist
from biped_codegen.compiled import load_model
from biped_codegen.control import Controller, ControllerConfig, contact
from biped_codegen.control.config import Contact
from biped_codegen.control.nlp import CONTACT_FIELDS, Context
from biped_codegen.control.projection import ContactProjection
from biped_codegen.params import default_params
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.scenarios import SCENARIOS, merge, run_scenario
from biped_codegen.types import Phase

P = default_params()
PY = {"solver": {"method": "gauss-newton-python", "compile_nlp": False}}
CASE1 = [dist.ParameterMismatch(mass_scale=1.5, inertia_scale=1.5, com_scale=1.5),
         dist.JointFriction(k1=50.0, k2=6.0), dist.ConstantTorque(torque=30.0)]


def _plant(disturbances=(), sensors=True) -> Plant:
    plant = Plant(P, list(disturbances), config=PlantConfig(force_sensors=sensors))
    plant.reset(start_pose(P), np.zeros(5), Phase.DSP)
    return plant


def test_no_readings_unless_the_plant_has_sensors():
    assert PlantConfig().force_sensors is False
    meas = _plant(sensors=False).step(np.zeros(5))
    assert meas.samples.force is None
    with pytest.raises(ValueError, match="plant.force_sensors"):
        PlantConfig(force_sensors=1)


@pytest.mark.parametrize("disturbed", [False, True])
def test_the_readings_are_the_forces_the_plant_logs(disturbed):
    """The last sample of an interval is read at the logged state under the torques held:
    the same (Fx, Fy, lam_x, lam_y) as the log's reaction, and tau1 = -CoP Fy."""
    plant = _plant(CASE1 if disturbed else ())
    u = np.array([10.0, 120.0, 20.0, 15.0, -5.0])
    meas = plant.step(u)
    force = meas.samples.force
    assert force.shape == (len(meas.samples), 5)
    np.testing.assert_allclose(force[-1, :4], plant.log.last("reaction"), atol=1e-9)
    tau1 = -plant.log.last("cop") * plant.log.last("reaction")[1]
    assert force[-1, 4] == pytest.approx(tau1, abs=1e-9)
    if disturbed:  # the constant torque and the ankle's friction reach the sole
        assert abs(force[-1, 4] - u[0]) > 1.0


def _controller(**contact_cfg) -> Controller:
    cfg = ControllerConfig.from_dict({**PY, "contact": {"enabled": True, **contact_cfg}})
    ctrl = Controller(P, cfg)
    ctrl.reset(start=(start_pose(P), np.zeros(5)))
    return ctrl


def test_the_controller_sees_the_rear_load_the_ground_carries():
    """On a robot 1.5 times heavier than the model the nominal model's rear load is off by
    tens of newtons; with force_feedback the controller's prediction under the torques held
    is the reading itself, and on the nominal robot the correction is zero."""
    u = np.array([0.0, 150.0, 10.0, 10.0, 0.0])
    for heavy in (False, True):
        plant = _plant(CASE1[:1] if heavy else ())
        meas = plant.step(u)
        read = meas.samples.force[-1]
        on, off = _controller(force_feedback=True), _controller()
        for ctrl in (on, off):
            ctrl.update_force_bias(meas.theta, meas.dtheta, meas.samples, np.zeros(5))
        held = meas.samples.u[-1]
        assert on.rear_load(meas.theta, meas.dtheta, held) == pytest.approx(read[3], abs=1e-6)
        model_error = abs(off.rear_load(meas.theta, meas.dtheta, held) - read[3])
        if heavy:
            assert model_error > 20.0
            assert np.all(off.force_bias == 0.0)
        else:
            assert model_error < 1e-3
            np.testing.assert_allclose(on.force_bias, 0.0, atol=1e-3)


def test_feedback_without_sensors_says_what_to_set():
    ctrl = _controller(force_feedback=True)
    meas = _plant(sensors=False).step(np.zeros(5))
    with pytest.raises(RuntimeError, match="plant.force_sensors = true"):
        ctrl.update_force_bias(meas.theta, meas.dtheta, meas.samples, np.zeros(5))


def test_the_projection_holds_the_rows_on_the_corrected_forces():
    """Torques the nominal model accepts, with a rear foot the sensors find 60 N lighter and
    pushed 30 N further: the unbiased projection leaves them, the biased one moves them until
    the corrected rear cone holds."""
    proj = ContactProjection(load_model(), P.vector(), (P.heel, P.toe),
                             Contact(enabled=True, inner_projection=True), (-300.0, 300.0))
    theta, dtheta = start_pose(P), np.zeros(5)
    u = np.array([-10.0, 10.0, 0.0, -5.0, 3.0])
    bias = np.array([0.0, 60.0, 30.0, -60.0, 0.0])

    def rows(w, b):
        return proj.rows(proj.forces(theta, dtheta, w, True), w[0], True, False, b)

    assert np.max(rows(u, None)) < 0.0 < np.max(rows(u, bias))
    v, changed = proj.project(theta, dtheta, u, np.zeros(5), True)
    assert not changed
    v, changed = proj.project(theta, dtheta, u, np.zeros(5), True, bias=bias)
    assert changed and np.max(rows(v, bias)) <= 1e-3


def _ctx(bias, dsp=True, feedback=True) -> Context:
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True, "interval_ends": False,
                                                  "force_feedback": feedback}})
    data = {"tau_hat": ca.DM.zeros(5, 1), "unload": 0.0, "p": ca.DM(P.vector()),
            "force_bias": ca.DM(bias)}
    return Context(cfg, dsp, [ca.DM.zeros(5, 1)], [ca.DM.zeros(5, 1)], [ca.DM.zeros(10, 1)],
                   ca.DM.zeros(5, 1), data, [(ca.DM([0.0, 400.0]), ca.DM([10.0, 30.0]))],
                   toe=P.toe, heel=P.heel)


def test_the_nmpc_rows_add_the_bias_to_every_force_and_to_tau1():
    assert CONTACT_FIELDS["force_bias"] == 5

    def worst(term, bias, **kw):
        return max(float(v) for v in term(_ctx(bias, **kw), 0).v)

    zero = [0.0] * 5
    # the rear foot: inside the cone by the model, outside once the sensors find it lighter
    assert worst(contact.rear_foot, zero) <= 0 < worst(contact.rear_foot, [0, 0, 0, -20, 0])
    assert worst(contact.rear_foot, [0, 0, 0, -20, 0], feedback=False) <= 0
    # the base foot's normal force and cone
    assert worst(contact.normal_force, [0, -390, 0, 0, 0]) > 0
    assert worst(contact.friction_cone, [300, 0, 0, 0, 0]) > 0 >= worst(contact.friction_cone,
                                                                        zero)
    # tau1: the sole's reading beyond u1 + the estimate moves the CoP past the heel
    m = ControllerConfig().contact.cop_margin
    assert worst(contact.cop_on_sole, [0, 0, 0, 0, (P.heel - m) * 400 + 1]) > 0
    assert worst(contact.cop_on_sole, zero) <= 0
    # SSP: the rear entries are not used
    assert contact.rear_foot(_ctx([0, 0, 5, -20, 0], dsp=False), 0).v == []


def test_case1_stands_on_the_strict_ground_with_the_sensors():
    """Case 1 with nominal-capture's settings ends at the first sub-step on the strict ground
    (the rear foot slips: the heavier robot's forces are not the model's); read from the
    feet's sensors, the contact rows keep it standing through the first 0.5 s."""
    nc = SCENARIOS["nominal-capture"]
    base = merge(copy.deepcopy(SCENARIOS["slow-disturbance"]),
                 {"plant": nc["plant"], "controller": {**nc["controller"], **PY}})
    base["t_max"] = 0.5
    without = run_scenario(base).summary
    assert without["fell"] and without["duration_s"] < 0.01
    with_sensors = run_scenario(merge(base, {
        "plant": {"force_sensors": True},
        "controller": {"contact": {"force_feedback": True}}})).summary
    assert not with_sensors["fell"], with_sensors["fall_reason"]
    assert sum(with_sensors["contact_violations"].values()) == 0


def test_mujoco_reads_the_contact_forces_it_logs():
    pytest.importorskip("mujoco")
    from biped_codegen.mujoco_plant import MujocoPlant

    plant = MujocoPlant(P, CASE1, config=PlantConfig(force_sensors=True))
    plant.reset(start_pose(P), np.zeros(5), Phase.DSP)
    u = np.array([10.0, 120.0, 20.0, 15.0, -5.0])
    meas = plant.step(u, inner=lambda s: u)
    force = meas.samples.force
    assert force.shape == (len(meas.samples), 5)
    # the sensors read the contact solve of the interval's last MuJoCo step; the log
    # recomputes the forces at the interval's end (mj_forward): the same to within 1 % of
    # the load
    log = plant.log.last("reaction")
    np.testing.assert_allclose(force[-1, :4], log, atol=0.01 * (log[1] + log[3]))
    tau1 = -plant.log.last("cop") * log[1]
    assert force[-1, 4] == pytest.approx(tau1, rel=0.01)
    assert abs(force[-1, 4] - u[0]) > 1.0  # the constant torque and the friction


def test_the_bias_is_read_with_the_estimate_the_next_torques_are_referred_to():
    """The inner loop reads the bias with its estimate at the sample; the control step reads
    it again with the NMPCs' low-passed tau_hat, which the interval's first torques (held
    until the first sample) are referred to. A row's prediction is then the reading plus
    the model's change under the change of the applied torques."""
    from biped_codegen.control.projection import dynamics_and_forces
    from biped_codegen.joints import R
    from biped_codegen.observer import Observer

    def bias_with(meas, tau):
        out = meas.samples.force[-1].copy()
        q = meas.samples.u[-1] + tau
        out[:4] -= dynamics_and_forces(load_model(), P.vector(), meas.theta, meas.dtheta, q,
                                       True)[1]
        out[4] -= q[0]
        return out

    cfg = ControllerConfig.from_dict({**PY, "contact": {"enabled": True,
                                                        "force_feedback": True}})
    ctrl = Controller(P, cfg, observer=Observer(P))
    plant = _plant(CASE1)
    ctrl.reset(start=(start_pose(P), np.zeros(5)))
    meas = plant.step(ctrl.step(plant.step(np.zeros(5), inner=ctrl.inner)), inner=ctrl.inner)
    latest = np.linalg.solve(R.T, ctrl.observer.estimate)
    assert np.max(np.abs(latest - ctrl.tau_hat)) > 5.0  # the two estimates differ here
    np.testing.assert_allclose(ctrl.force_bias, bias_with(meas, latest), atol=1e-9)
    ctrl.step(meas)
    np.testing.assert_allclose(ctrl.force_bias, bias_with(meas, ctrl.tau_hat), atol=1e-9)
