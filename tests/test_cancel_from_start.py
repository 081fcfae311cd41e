"""``controller.estimate.cancel_from_start`` (issue 14): with the observer in the 1 kHz inner
loop the plant is given the plan's total from the control step on. The inner loop moves the
plan's torques by the estimate's change, u = u_plan - (tau_j - tau_hat); without the setting
the first sample of each interval gets the plan's torques alone, and the force sensors' bias
of the control step pairs the torques read with the NMPCs' filtered tau_hat instead of the
tau_j they were held with, so the contact rows' forces are off by the model's response to
tau_j - tau_hat (about 100 N at the heavy robot's rear foot)."""

from __future__ import annotations

import numpy as np
import pytest

from biped_codegen import disturbances as dist
from biped_codegen.control import Controller, ControllerConfig
from biped_codegen.control.config import ConfigError
from biped_codegen.observer import Observer
from biped_codegen.params import default_params
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.scenarios import SCENARIOS, merge
from biped_codegen.types import Phase

P = default_params()
CASE1 = [dist.ParameterMismatch(mass_scale=1.5, inertia_scale=1.5, com_scale=1.5),
         dist.JointFriction(k1=50.0, k2=6.0), dist.ConstantTorque(torque=30.0)]
STEPS = 6


def _run(cancel: bool):
    """Six control steps of nominal-sensed's controller (the observer reading the rear
    foot's force) on case 1's robot, standing in DSP: per step the torques into the first
    sample and the inner loop's at it, and the force bias of the last sample as the inner
    loop and then the control step computed it."""
    cfg = merge(SCENARIOS["nominal-sensed"]["controller"],
                {"estimate": {"cancel_from_start": cancel}})
    ctrl = Controller(P, ControllerConfig.from_dict(cfg), observer=Observer(P, forces=True))
    plant = Plant(P, list(CASE1), config=PlantConfig(force_sensors=True))
    theta0 = start_pose(P)
    meas = plant.reset(theta0, np.zeros(5), Phase.DSP)
    ctrl.reset(start=(theta0, np.zeros(5)))
    first, biases = [], []
    for _ in range(STEPS):
        inner_bias = ctrl.force_bias.copy()
        u = ctrl.step(meas)
        biases.append((inner_bias, ctrl.force_bias.copy()))
        meas = plant.step(u, lift_off=False, inner=ctrl.inner)
        assert plant.fall is None
        first.append((meas.samples.u[0], meas.samples.u[1]))
    return first, biases[1:]  # the first step has no inner-loop bias before it


@pytest.fixture(scope="module")
def runs():
    return {cancel: _run(cancel) for cancel in (False, True)}


def test_the_first_sample_gets_the_inner_loops_torques(runs):
    """With the setting the torques held into an interval's first sample are the inner
    loop's at that sample, to the estimate's change over one sample; without it they differ
    by the filter's lag of the estimate."""
    gap = {cancel: max(float(np.max(np.abs(a - b))) for a, b in runs[cancel][0][1:])
           for cancel in runs}
    assert gap[False] > 5.0, gap
    assert gap[True] < 0.1 * gap[False], gap


def test_the_bias_pairs_the_reading_with_the_torques_held(runs):
    """The control step's force bias is the inner loop's at the same last sample with the
    setting (the same torques and estimate); without it the step re-reads the sample with
    tau_hat and the rear foot's bias moves by newtons."""
    for cancel, (_, biases) in runs.items():
        moved = max(float(np.max(np.abs(step - inner))) for inner, step in biases)
        if cancel:
            assert moved < 1e-6, moved
        else:
            assert moved > 1.0, moved


def test_off_by_default_and_only_with_the_inner_loop():
    assert ControllerConfig().estimate.cancel_from_start is False
    with pytest.raises(ConfigError, match="controller.estimate.cancel_from_start.*"
                       "observer_loop"):
        ControllerConfig.from_dict({"estimate": {"cancel_from_start": True,
                                                 "observer_loop": "control"}})


# A case-1 draw (seed 1's draw 3 of `make cancel-from-start`'s case-1 row) whose first
# torques, projected before the cancellation, had the knee pushed past its limit by the
# estimate's change: the clip took ~110 N m off the knee, the base foot's force fell by
# ~440 N, and the CoP left the heel at the interval's first sub-step (0.860 s).
DRAW3 = [{"type": "ParameterMismatch", "mass_scale": 1.38138209627046,
          "inertia_scale": 1.4049253361767398, "com_scale": 1.600145869052021},
         {"type": "JointFriction", "k1": 38.412262739581195, "k2": 5.91114584658981},
         {"type": "ConstantTorque", "torque": 39.51842999503097}]


def test_the_first_torques_keep_the_projections_rows_after_the_limits():
    """With the contact projection on, the torques the plant gets at each control step keep
    its rows (CoP on the sole, the cones, the normal forces; the sensors' bias included)
    under the estimate they are held with, after the actuator limits: the projection sees
    the torques after the cancellation, so no limit binds after it. 0.9 s of the draw, which
    fell at 0.860 s when the first torques were projected before the cancellation. A
    lift-off is asked only when the rear load under those torques is at most
    ``liftoff_max_load``."""
    from biped_codegen.compiled import load_model
    from biped_codegen.control.projection import ContactProjection
    from biped_codegen.joints import joint_torque
    from biped_codegen.scenarios import get_scenario, make_plant

    sc = get_scenario(merge(SCENARIOS["nominal-sensed"], {
        "controller": {"contact": {"dsp_load_share": True},
                       "estimate": {"cancel_from_start": True}},
        "observer": {"c": 1000, "forces": True}, "disturbances": DRAW3}))
    assert sc.controller.contact.inner_projection
    model = load_model()
    plant = make_plant(sc, model)
    obs = Observer(sc.params, c=1000, forces=True)
    ctrl = Controller(sc.params, sc.controller, model=model, observer=obs, dt=sc.plant.dt)
    c = sc.controller.contact
    rows = ContactProjection(model, sc.params.vector(), (sc.params.heel, sc.params.toe), c,
                             sc.controller.paper.limits.torque)
    hold = sc.plant.h * sc.plant.sample_every  # the first torques' hold to the first sample, s
    theta0 = start_pose(sc.params)
    meas = plant.reset(theta0, np.zeros(5), Phase.DSP)
    ctrl.reset(start=(theta0, np.zeros(5)))
    lift_offs = 0
    while meas.t < 0.9:
        u = ctrl.step(meas)
        dsp = meas.phase is Phase.DSP
        g = rows.all_rows(meas.theta, meas.dtheta, u + joint_torque(obs.estimate), dsp,
                          ctrl._unload, hold, ctrl.force_bias)[0]
        assert np.max(g[np.isfinite(g)]) < 1e-6, (meas.t, g)
        if ctrl.lift_off and dsp:  # asked on the rear load under the torques the plant gets
            lift_offs += 1
            rear = rows.forces(meas.theta, meas.dtheta, u + joint_torque(obs.estimate), True)
            assert rear[3] + ctrl.force_bias[3] <= c.liftoff_max_load + 1e-9, (meas.t, rear)
        meas = plant.step(u, lift_off=ctrl.lift_off, inner=ctrl.inner)
        assert plant.fall is None, plant.fall
    assert lift_offs >= 1  # the walk's first lift-off is inside the 0.9 s
