"""`slow-disturbance`'s line on the strict hybrid plant (issue 14) with the settings of the
README's "The observer's gain and the last foot's offset" (session 20, none a default):
`nominal-sensed` with the observer reading the rear foot's force at c 2000, the load shared in
DSP, the cancellation from the control step on, two passes of the series in DSP, the last foot
0.06 m behind the capture point and the rows' margin on the planned change 0.1."""

from biped_codegen.scenarios import SCENARIOS, merge, run_scenario


def test_case1_meets_its_line_on_the_strict_plant_with_the_session_20_settings():
    sc = merge(SCENARIOS["nominal-sensed"], {
        "name": "case1-strict", "disturbances": SCENARIOS["slow-disturbance"]["disturbances"],
        "observer": {"c": 2000, "forces": True},
        "controller": {"contact": {"dsp_load_share": True, "stop_offset": 0.06,
                                   "change_margin": 0.1},
                       "estimate": {"cancel_from_start": True},
                       "solver": {"dsp_passes": 2}}})
    assert sc["plant"]["contact_check"] == "strict"
    s = run_scenario(sc).summary
    assert not s["fell"], s["fall_reason"]
    assert abs(s["distance_m"] - 1.2) <= 0.05, s["distance_m"]
    assert s["ended_at_rest"]
    assert s["contact_violations"] == dict.fromkeys(s["contact_violations"], 0)
    assert s["liftoff_refusals"] == 0 and s["max_liftoff_rear_load_n"] <= 1.0
    assert s["observer_rms_error_nm"] <= 0.25 * s["observer_rms_truth_nm"]
    lo, hi = s["torso_deg"]
    assert -3.0 <= lo and hi <= 3.0  # Table 2 as printed
    lo, hi = s["hip_height_m"]
    assert 0.68 <= lo and hi <= 0.72
