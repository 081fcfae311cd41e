"""The scenario x plant report (make plants): jobs, table and files, on synthetic rows."""

from __future__ import annotations

import json

import pytest

from biped_codegen import plants_report
from biped_codegen.scenarios import SCENARIOS, get_scenario


def test_one_job_per_scenario_and_plant_keeping_the_scenarios_own_plant_table():
    jobs = plants_report.jobs(["nominal", "nominal-delay"])
    assert len(jobs) == 2 * len(plants_report.PLANTS)
    engines = [(j["name"], j["plant"]["engine"], j["plant"]["contact_check"]) for j in jobs]
    assert engines[:3] == [("nominal", "hybrid", "ideal"), ("nominal", "hybrid", "strict"),
                           ("nominal", "mujoco", "ideal")]
    assert all(j["plant"]["delay_s"] == 0.005 for j in jobs[3:])  # merged, not replaced
    for j in jobs:
        get_scenario(j)  # each one is a valid scenario
    assert "plant" not in SCENARIOS["nominal"]  # the named scenario is not modified


def test_table_and_files(tmp_path):
    rows = [
        {"scenario": "nominal", "setting": "hybrid, ideal", "error": None, "fell": False,
         "ended_at_rest": True, "end_reason": "rest", "distance_m": 1.2, "steps": 6,
         "contact_violations": {"slip": 2, "cop": 10}, "max_friction_ratio": 1.23,
         "max_cop_excursion_m": 0.9, "min_swing_tip_height_m": -0.0089, "max_foot_slip_m": 0.0},
        {"scenario": "nominal", "setting": "mujoco", "error": None, "fell": True,
         "fall_time_s": 0.68, "fall_reason": "hip below 0.5 m", "distance_m": 0.03, "steps": 0,
         "contact_violations": {}, "max_friction_ratio": None},
        {"scenario": "push", "setting": "mujoco", "error": "RuntimeError: boom"},
    ]
    text = plants_report.table(rows)
    lines = text.splitlines()
    assert len(lines) == 2 + len(rows)
    assert "| walks, at rest | 1.200 | 6 | 0/2/10/0/0 | 1.23 | 0.900 | -8.9 | 0.0 |" in lines[2]
    assert "falls at 0.680 s: hip below 0.5 m" in lines[3] and "| — |" in lines[3]
    assert "error: RuntimeError: boom" in lines[4]
    strict = dict(rows[1], fall_time_s=1 / 3000, fall_reason="slip (|Fx| = 222 N)")
    line = plants_report.table([strict]).splitlines()[2]
    assert "falls at 0.33 ms: slip (∣Fx∣ = 222 N)" in line and line.count("|") == 11
    paths = plants_report.save(rows, tmp_path / "out")
    assert json.loads(paths[0].read_text())[0]["distance_m"] == 1.2
    assert paths[1].read_text() == text


def test_unknown_scenarios_are_refused_before_any_run():
    with pytest.raises(ValueError, match="--only: unknown scenario 'nope'"):
        plants_report.run(["nope"])


def test_mujoco_rows_drop_the_hybrid_only_plant_settings():
    """A scenario with hybrid-only plant settings (nominal-contact) still gets its MuJoCo row:
    those settings are dropped there (MuJoCo resolves contacts itself), kept on the hybrid."""
    from biped_codegen.plant import HYBRID_ONLY
    from biped_codegen.plants_report import jobs
    from biped_codegen.scenarios import get_scenario

    rows = jobs(["nominal-contact"])
    by_engine = {(j["plant"]["engine"], j["plant"]["contact_check"]): j for j in rows}
    assert by_engine[("hybrid", "strict")]["plant"]["impact"] == "unilateral"
    mj = by_engine[("mujoco", "ideal")]
    assert not set(HYBRID_ONLY) & set(mj["plant"])
    for j in rows:
        get_scenario(j)  # every row is a valid scenario
