"""The family runner (biped_codegen.robustness, on the Dask runner) and its acceptance-line
checks; --set takes dotted scenario keys."""

from __future__ import annotations

import json
import math

import pytest

from biped_codegen.cli import main
from biped_codegen.overrides import parse_value
from biped_codegen.robustness import (
    FamilyError,
    case1_lines,
    members,
    nominal_lines,
    push_lines,
    run_family,
)
from biped_codegen.scenarios import SCENARIOS


def good_summary(**changes) -> dict:
    s = {"fell": False, "distance_m": 1.21, "ended_at_rest": True, "steady_speed_mps": 0.29,
         "steps": 6, "steady_step_lengths_m": [0.2, 0.21, 0.2], "hip_height_m": [0.68, 0.72],
         "torso_deg": [-2.9, 3.0], "max_abs_torque_nm": 300.0, "min_vertical_reaction_n": 5.0,
         "solver_failures": 1, "solves": 300, "observer_rms_error_nm": 20.0,
         "observer_rms_truth_nm": 100.0, "push_step_length_m": 0.17,
         "mean_steady_step_length_m": 0.2}
    s.update(changes)
    return s


def test_good_summaries_keep_every_line():
    assert all(nominal_lines(good_summary()).values())
    assert all(case1_lines(good_summary()).values())
    assert all(push_lines(good_summary()).values())


@pytest.mark.parametrize("change, line", [
    ({"fell": True}, "walk"),
    ({"distance_m": 1.26}, "walk"),
    ({"ended_at_rest": False}, "rest"),
    ({"steady_speed_mps": 0.34}, "speed_and_settling"),
    ({"steady_step_lengths_m": [0.2, 0.24, 0.2]}, "speed_and_settling"),
    ({"steps": 2}, "speed_and_settling"),
    ({"hip_height_m": [0.674, 0.72]}, "constraints"),
    ({"torso_deg": [-3.6, 3.0]}, "constraints"),
    ({"min_vertical_reaction_n": -1.5}, "constraints"),
    ({"solver_failures": 4}, "constraints"),
])
def test_each_nominal_line_can_fail(change, line):
    lines = nominal_lines(good_summary(**change))
    assert not lines[line]
    # past the allowances is past the printed limits too
    also = {"constraints_as_printed"} if line == "constraints" else set()
    assert all(lines[n] is False for n in also)
    assert all(ok for name, ok in lines.items() if name != line and name not in also)


@pytest.mark.parametrize("change", [
    {"hip_height_m": [0.677, 0.72]}, {"hip_height_m": [0.68, 0.724]},
    {"torso_deg": [-3.4, 3.0]}, {"torso_deg": [-2.0, 3.21]},
])
def test_within_the_allowances_but_past_table_2_as_printed(change):
    """The walking issue's 5 mm / 0.5 deg allowances keep "constraints"; Table 2 as printed
    (the contact issue's reading) does not."""
    for lines in (nominal_lines(good_summary(**change)), case1_lines(good_summary(**change))):
        assert lines["constraints"] and not lines["constraints_as_printed"]


def test_case1_and_push_lines_can_fail():
    assert not case1_lines(good_summary(observer_rms_error_nm=26.0))["observer"]
    assert not case1_lines(good_summary(observer_rms_truth_nm=None))["observer"]
    assert push_lines(good_summary(distance_m=1.29))["survived"]  # +-0.10 for the push
    assert not push_lines(good_summary(distance_m=1.31))["survived"]
    assert not push_lines(good_summary(push_step_length_m=0.181))["shorter_step"]
    assert not push_lines(good_summary(fell=True))["shorter_step"]


def test_members_are_the_documented_family():
    ms = members()
    groups = [g for g, _, _ in ms]
    assert (groups.count("nominal"), groups.count("case1"), groups.count("push")) == (1, 12, 3)
    by_label = {label: sc for _, label, sc in ms}
    assert by_label["case 1"]["disturbances"] == SCENARIOS["slow-disturbance"]["disturbances"]
    assert by_label["push"]["disturbances"] == SCENARIOS["push"]["disturbances"]
    pm = by_label["case 1, mass/inertia/CoM x1.4"]["disturbances"][0]
    assert (pm["mass_scale"], pm["inertia_scale"], pm["com_scale"]) == (1.4, 1.4, 1.4)
    assert by_label["case 1, 48 plant sub-steps"]["plant"]["substeps"] == 48
    assert len(by_label) == len(ms)


def test_a_short_family_runs_counts_and_saves(tmp_path):
    # scenario overrides by their dotted keys
    result = run_family({"t_max": 0.3, "controller.departures.lift_reward": 350.0}, workers=2,
                        only=["nominal", "push"])
    assert [r["label"] for r in result.rows] == ["nominal", "push"]
    counts = result.counts()
    assert counts["nominal"]["rest"] == (0, 1)  # 0.3 s: not at rest yet
    assert counts["push"]["survived"] == (0, 1)
    assert "t_max" in result.table()
    assert all(r["error"] is None and r["worker"].startswith("tcp://") for r in result.rows)
    data = json.loads(result.save(tmp_path).read_text())
    assert data["overrides"] == {"t_max": 0.3, "controller.departures.lift_reward": 350.0}
    assert data["rows"][0]["summary"]["distance_m"] == pytest.approx(
        result.rows[0]["summary"]["distance_m"])


def test_a_member_that_raised_misses_every_line():
    from biped_codegen.robustness import _FAILED, _LINES

    for group, lines in _LINES.items():
        assert not any(lines(_FAILED).values()), group


@pytest.mark.parametrize("kwargs, match", [
    ({"overrides": {"controller.no_such_field": 1}}, "no_such_field"),
    ({"overrides": {"description.x": 1}}, "description"),
    ({"workers": 0}, "workers"),
    ({"only": ["nobody"]}, "nobody"),
    ({"only": []}, "no member"),
    ({"t_max": -1.0}, "t_max"),
])
def test_bad_family_arguments_are_rejected(kwargs, match):
    with pytest.raises(FamilyError, match=match):
        run_family(**kwargs)


def test_family_cli_rejects_bad_input(capsys):
    assert main(["family", "--set", "controller.no_such_field=1", "--quiet"]) == 2
    assert "no_such_field" in capsys.readouterr().err
    assert main(["family", "--set", "novalue", "--quiet"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main(["family", "--set", "plant.no_such_key=sideways", "--quiet"]) == 2
    assert "no_such_key" in capsys.readouterr().err
    assert main(["family", "--set", "controller.experimental.eq18_past_step=sideways",
                 "--quiet"]) == 2
    assert "controller.experimental.eq18_past_step" in capsys.readouterr().err
    assert main(["family", "--set", "controller.swing_speed_cap=inf", "--quiet"]) == 2
    assert "moved to controller.departures.swing_speed_cap" in capsys.readouterr().err


def test_non_finite_summary_values_are_saved_as_null(tmp_path):
    from biped_codegen.robustness import FamilyResult, _finite_or_none

    assert _finite_or_none([1.0, float("nan")]) == [1.0, None]
    row = {"group": "case1", "label": "case 1", "lines": case1_lines(good_summary()),
           "summary": {"observer_rms_error_nm": _finite_or_none(float("nan"))}}
    data = json.loads(FamilyResult({}, [row], 1, 0.0).save(tmp_path).read_text())
    assert data["rows"][0]["summary"]["observer_rms_error_nm"] is None
    # an infinite override (--set KEY=Infinity) is saved as the text --set reads back
    key = "controller.departures.swing_speed_cap"
    data = json.loads(FamilyResult({key: math.inf}, [row], 1, 0.0)
                      .save(tmp_path).read_text())
    assert data["overrides"] == {key: "Infinity"}
    assert parse_value(data["overrides"][key]) == math.inf
