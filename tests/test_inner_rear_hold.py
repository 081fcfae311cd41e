"""The rear foot held between control steps (controller.contact.inner_rear_hold, issue 14):
no lift-off is asked between control steps, so the foot leaves only once the ground's load
reaches zero; there the inner loop's projection keeps the rear foot's cone even where its
torques would pull the foot by the model.
Without it the draw below (draw 48 of `make stop-rest`'s noise row) slips at its first
lift-off: the projection lets the torques pull by a few newtons by the model, and the ground
still carries 13.5 N under 19 N of tangential force."""

import pytest

from biped_codegen.scenarios import SCENARIOS, merge, run_scenario

#: draw 48 of `make stop-rest`'s noise row (seed 1): the Kalman filter reading the base foot
#: and its scale (`make kalman-read`'s KFS_ON), the stop braked at 1.2 m/s^2
DRAW48 = {
    "seed": 330043303,
    "controller": {
        "contact": {"dsp_load_share": True, "stop_offset": 0.06, "change_margin": 0.1,
                    "touchdown_share": True, "unload_target": -20.0,
                    "rest_accel_max": 1.2},
        "estimate": {"cancel_from_start": True, "observer_rates": True,
                     "measurement_filter": [0.05, 0.0001]},
        "solver": {"dsp_passes": 2},
    },
    "observer": {"kind": "kalman", "forces": True, "q": 1e4, "q_k": 1e6,
                 "r_force": [50.0, 50.0, 50.0], "q_bias": 3000.0, "q_scale": 1e-4,
                 "r": [1e-6, 1e-6, 0.1, 1e-6, 1e-6]},
    "disturbances": [
        {"type": "ParameterMismatch", "mass_scale": 1.5481282222619748,
         "inertia_scale": 1.4000073359728045, "com_scale": 1.459716405394638},
        {"type": "JointFriction", "k1": 58.4101850620707, "k2": 6.893104524071694},
        {"type": "ConstantTorque", "torque": 29.624156210307365},
        {"type": "MeasurementNoise", "theta3_var": 0.01, "dtheta3_var": 0.1},
    ],
    "t_max": 0.9,
}


@pytest.mark.parametrize("hold", [False, True])
def test_a_rear_foot_held_between_control_steps_lifts_off_where_it_slipped(hold):
    s = run_scenario(merge(SCENARIOS["nominal-sensed"], merge(DRAW48, {
        "name": "inner-rear-hold",
        "controller": {"contact": {"inner_rear_hold": hold}}}))).summary
    if hold:
        assert not s["fell"], s["fall_reason"]
        assert s["steps"] >= 1  # past the first lift-off and its touchdown
        assert s["liftoff_refusals"] == 0 and s["max_liftoff_rear_load_n"] <= 1.0
    else:
        assert s["fell"] and "slip at the rear foot" in s["fall_reason"]
        assert s["fall_time_s"] < 0.35
