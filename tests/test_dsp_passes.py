"""``controller.solver.dsp_passes`` (issue 14): in DSP the rear foot's force depends on all
five torques at once, and the series solves each NMPC once per control step from the others'
torques of the step before. With two passes each NMPC is solved again from the others'
latest torques: on case 1's heavy robot the plan the rows hold on is then the series'."""

from __future__ import annotations

import pytest
from conftest import run_case1_draw

from biped_codegen.control import ControllerConfig
from biped_codegen.control.config import ConfigError

# seed 1's draw 29 of case 1 (`make cancel-from-start`'s case-1 row): with one pass the rear
# foot slips at its first unloading (0.50 s); with two it walks to rest
DRAW29 = [{"type": "ParameterMismatch", "mass_scale": 1.4525971730559681,
           "inertia_scale": 1.5015211800778119, "com_scale": 1.3066891286541509},
          {"type": "JointFriction", "k1": 44.807146798301886, "k2": 8.829590480681329},
          {"type": "ConstantTorque", "torque": 22.136630719639463}]


def _start(passes: int) -> dict:
    return run_case1_draw("draw-29", DRAW29, 0.9, {"solver": {"dsp_passes": passes}})


@pytest.mark.parametrize("passes", [1, 2])
def test_a_second_pass_in_dsp_carries_a_draw_past_its_first_lift_off(passes):
    s = _start(passes)
    if passes == 1:
        assert s["fell"] and "slip at the rear foot" in s["fall_reason"], s["fall_reason"]
        assert s["fall_time_s"] < 0.6
    else:
        assert not s["fell"], s["fall_reason"]
        assert s["liftoff_refusals"] == 0 and s["max_liftoff_rear_load_n"] <= 1.0
        assert any(e["kind"] == "lift-off" for e in s["events"])


def test_dsp_passes_is_checked_by_name():
    with pytest.raises(ConfigError, match="controller.solver.dsp_passes"):
        ControllerConfig.from_dict({"solver": {"dsp_passes": 0}})
    assert ControllerConfig.from_dict({"solver": {"dsp_passes": 2}}).solver.dsp_passes == 2
