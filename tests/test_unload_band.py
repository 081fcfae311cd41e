"""``controller.contact.unload_band`` (issue 14): while the rear foot is unloaded for the
lift-off, the unload ramp (``unload_rate``) is only a ceiling on its load, so a plan may drop
the load at once; the force the nominal model predicts for such a jump is off by the robot's
difference from it, and near zero load that is enough to leave the friction cone. With the
band the load stays within ``unload_band`` of the ramp: handed over at the ramp's rate."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_case1_draw

# seed 1's draw 157 of case 1 (`make cancel-from-start`'s case-1 row): at 0.480 s the plan
# dropped the rear load from 124 N to a predicted 20.6 N in one step; the ground gave 5.7 N
# with 8.5 N of friction, and the rear foot slipped at 0.481 s
DRAW157 = [{"type": "ParameterMismatch", "mass_scale": 1.481804834582082,
            "inertia_scale": 1.5404071397679524, "com_scale": 1.3393131751938732},
           {"type": "JointFriction", "k1": 38.55314950369335, "k2": 8.726911372126303},
           {"type": "ConstantTorque", "torque": 31.423488633312292}]


def _start(band: float) -> dict:
    return run_case1_draw("draw-157", DRAW157, 0.7, {"contact": {"unload_band": band}})


@pytest.mark.parametrize("band", [float("inf"), 30.0])
def test_the_band_carries_a_draw_past_its_first_lift_off(band):
    s = _start(band)
    if np.isinf(band):
        assert s["fell"] and "slip at the rear foot" in s["fall_reason"], s["fall_reason"]
        assert s["fall_time_s"] < 0.5
    else:
        assert not s["fell"], s["fall_reason"]
        assert s["liftoff_refusals"] == 0 and s["max_liftoff_rear_load_n"] <= 1.0
        assert any(e["kind"] == "lift-off" for e in s["events"])
