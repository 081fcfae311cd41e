"""`slow-disturbance`'s line on the strict hybrid plant (issue 14) with the settings of
session 20 (README, "How case 1's rate was reached"; none a default):
`make cancel-from-start`'s (conftest.run_case1_draw) with the observer at c 2000, two passes of
the series in DSP, the last foot 0.06 m behind the capture point and the rows' margin on the
planned change 0.1; and with touchdowns into DSP started from the shared statics as well
(`contact.touchdown_share`, session 21)."""

import pytest
from conftest import run_case1_draw

from biped_codegen.robustness import case1_lines
from biped_codegen.scenarios import SCENARIOS


@pytest.mark.parametrize("share", [False, True])
def test_case1_meets_its_line_on_the_strict_plant_with_the_session_20_settings(share):
    s = run_case1_draw("case1-strict", SCENARIOS["slow-disturbance"]["disturbances"],
                       observer_c=2000.0,
                       controller={"contact": {"stop_offset": 0.06, "change_margin": 0.1,
                                               "touchdown_share": share},
                                   "solver": {"dsp_passes": 2}})
    assert not s["fell"], s["fall_reason"]
    assert case1_lines(s) == dict.fromkeys(case1_lines(s), True), (s["distance_m"], case1_lines(s))
    assert s["contact_violations"] == dict.fromkeys(s["contact_violations"], 0)
    assert s["liftoff_refusals"] == 0 and s["max_liftoff_rear_load_n"] <= 1.0
