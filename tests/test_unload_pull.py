"""The rear foot unloaded through zero (controller.contact.unload_target < 0, issue 14): the
NMPCs aim its load at a pull, torques the ground cannot hold, so on the strict ground the
foot leaves as they apply instead of keeping a few newtons whose cone the model's error
breaks. The draw below (draw 3 of the README's 200 of case 1) slips at its first unloading
with a target of 0."""

import pytest
from conftest import run_case1_draw

from biped_codegen.control.config import ConfigError, ControllerConfig

#: draw 3 of `make touchdown-share`'s case 1 (seed 1)
DRAW3 = [{"type": "ParameterMismatch", "mass_scale": 1.38138209627046,
          "inertia_scale": 1.4049253361767398, "com_scale": 1.600145869052021},
         {"type": "JointFriction", "k1": 38.412262739581195, "k2": 5.91114584658981},
         {"type": "ConstantTorque", "torque": 39.51842999503097}]


@pytest.mark.parametrize("target", [0.0, -20.0])
def test_a_pulled_rear_foot_lifts_off_where_a_zero_target_slips(target):
    s = run_case1_draw("unload-pull", DRAW3, t_max=1.0, observer_c=2000.0,
                       controller={"contact": {"stop_offset": 0.06, "change_margin": 0.1,
                                               "touchdown_share": True,
                                               "unload_target": target},
                                   "solver": {"dsp_passes": 2}})
    if target < 0:
        assert not s["fell"], s["fall_reason"]
        assert s["steps"] >= 1  # past the first lift-off and its touchdown
        assert s["liftoff_refusals"] == 0 and s["max_liftoff_rear_load_n"] <= 1.0
        assert s["contact_violations"] == dict.fromkeys(s["contact_violations"], 0)
    else:
        assert s["fell"] and "slip at the rear foot" in s["fall_reason"]
        assert s["fall_time_s"] < 0.5


def test_a_pull_needs_an_unloading():
    """A negative unload_target without the unloading (contact.enabled, liftoff_unload) would
    do nothing: a ConfigError that names the key and what to turn on."""
    with pytest.raises(ConfigError, match="controller.contact.unload_target.*liftoff_unload"):
        ControllerConfig.from_dict({"contact": {"enabled": True, "unload_target": -20.0}})
    ControllerConfig.from_dict({"contact": {"enabled": True, "liftoff_unload": True,
                                            "unload_target": -20.0}})
