"""The observer reading the feet's sensors (``observer.forces``, with plant.force_sensors): in
DSP the rear foot's measured force replaces the nominal model's lambda_n, so the disturbance's
part along range(J^T), which the ground carries and the motion alone cannot show, is
estimated too (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import static_dsp_torque

from biped_codegen.disturbances import ConstantTorque, ParameterMismatch
from biped_codegen.observer import Observer
from biped_codegen.params import default_params
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.scenarios import SCENARIOS, ScenarioError, get_scenario, merge, run_scenario
from biped_codegen.types import Samples

R = np.eye(5) - np.eye(5, k=-1)
P = default_params()
TAU = 30.0
T_TRUE = R.T @ np.full(5, TAU)  # (0, 0, 0, 0, 30) N m
SENSED = PlantConfig(force_sensors=True)


def _held_still(observer: Observer, disturbances, n: int = 25):
    """A plant held still in DSP by its true static torques minus the constant torque, the
    observer fed each interval's samples; returns (plant, last measurement, estimate)."""
    theta0 = start_pose(P)
    plant = Plant(P, list(disturbances), config=SENSED)
    u = static_dsp_torque(plant, theta0) - TAU
    observer.update(plant.reset(theta0, np.zeros(5), "DSP").samples)
    for _ in range(n):
        meas = plant.step(u)
        est = observer.update(meas.samples)
    return plant, meas, est, u


def test_the_ground_carried_part_is_estimated_with_the_rear_force_read():
    plant, meas, est, _ = _held_still(Observer(P, forces=True), [ConstantTorque(TAU)])
    assert np.abs(plant.state.theta - start_pose(P)).max() < 1e-12
    np.testing.assert_allclose(est, T_TRUE, rtol=0, atol=1e-6)  # measured 3.6e-8 N m
    # the nominal model's own reading (the default) leaves the part along J^T at 0
    _, _, est_n, _ = _held_still(Observer(P), [ConstantTorque(TAU)])
    assert np.linalg.norm(est_n - T_TRUE) > 10.0


def test_the_read_force_is_the_state_and_the_model_gives_it_back():
    """A 1.3x heavier robot held still: the estimate takes its extra weight, and the nominal
    constrained dynamics under u + R^-T T_hat give the measured rear force back."""
    obs = Observer(P, forces=True)
    plant, meas, est, u = _held_still(obs, [ParameterMismatch(1.3, 1.3, 1.0),
                                            ConstantTorque(TAU)])
    lam_read = meas.samples.force[-1, 2:4]
    np.testing.assert_allclose(obs.state["lam"], lam_read, rtol=0, atol=1e-12)
    lam_model = plant.model.dsp_dynamics(meas.theta, meas.dtheta,
                                         u + np.linalg.solve(R.T, est), P.vector())[1]
    np.testing.assert_allclose(np.ravel(lam_model), lam_read, rtol=0,
                               atol=1e-6)  # measured 2.4e-8 N
    # without the reading the model's rear force is off by tens of newtons (measured 82 N)
    obs_n = Observer(P)
    _, meas_n, est_n, _ = _held_still(obs_n, [ParameterMismatch(1.3, 1.3, 1.0),
                                              ConstantTorque(TAU)])
    assert np.linalg.norm(obs_n.state["lam"] - meas_n.samples.force[-1, 2:4]) > 20.0


def test_samples_without_readings_are_refused_with_the_setting_named():
    plant = Plant(P, [ConstantTorque(TAU)])
    meas = plant.reset(start_pose(P), np.zeros(5), "DSP")
    meas = plant.step(np.zeros(5))
    with pytest.raises(ValueError, match="plant.force_sensors = true"):
        Observer(P, forces=True).update(meas.samples)
    with pytest.raises(ValueError, match="observer.forces"):
        Observer(P, forces=1)
    bad = Samples(*[getattr(meas.samples, f) for f in
                    ("t", "theta", "dtheta", "u", "phase", "steps")],
                  force=np.full((len(meas.samples.t), 5), np.nan))
    with pytest.raises(ValueError, match="samples.force"):
        Observer(P, forces=True).update(bad)


def test_the_scenario_table_checks_the_key():
    with pytest.raises(ScenarioError, match="observer.forces: expected true or false"):
        get_scenario({"observer": {"forces": "yes"}})
    with pytest.raises(ScenarioError, match=r"allowed: c, forces, impulse_rate, kind, on"):
        get_scenario({"observer": {"gain": 3}})
    for bad, what in ((0.0, "must be > 0"), ("fast", "expected a number")):
        with pytest.raises(ScenarioError, match=f"observer.impulse_rate: {what}"):
            get_scenario({"observer": {"impulse_rate": bad}})
    assert get_scenario({"observer": {"impulse_rate": 0.3}}).observer["impulse_rate"] == 0.3


def _constant_torque_walk(forces: bool, t_max: float) -> dict:
    sc = merge(SCENARIOS["nominal-sensed"], {
        "disturbances": [{"type": "ConstantTorque", "torque": TAU}],
        "observer": {"c": 1000.0, "forces": forces}, "t_max": t_max})
    return run_scenario(sc).summary


def test_a_constant_torque_starts_walking_on_strict_only_with_the_force_reading():
    """nominal-sensed with case 1's constant 30 N m on every joint: without the reading the
    estimate in DSP misses the rear leg's share (swing knee 14 of 30 N m), and the foot
    lifted at 0.52 s is driven into the ground; with it the robot is walking at 1.5 s."""
    with_reading = _constant_torque_walk(True, 1.5)
    assert not with_reading["fell"] and with_reading["steps"] >= 2
    without = _constant_torque_walk(False, 1.5)
    assert without["fell"] and without["steps"] == 0
