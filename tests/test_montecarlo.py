"""`biped montecarlo`: the draws (same seed, same draws, whatever the workers), the Wilson
interval, survival, ranges files, --set overrides, the TOML of each run, a short report on a
local cluster, --paired (the unpushed twin, the step comparison, the shortened rate among
survivors) and bad input (exit 2 before any run, --out refused)."""

from __future__ import annotations

import csv
import json
import math
import os
import tomllib

import pytest

from biped_codegen import cli
from biped_codegen.montecarlo import (
    CSV_COLUMNS,
    DEFAULT_RANGES,
    FACTORS,
    PAIRED_COLUMNS,
    MonteCarloError,
    compare_steps,
    draw,
    factors_for,
    failure_class,
    failure_counts,
    paired_scenario,
    read_ranges,
    run_montecarlo,
    scenario_for,
    shortened_rate,
    survived,
    wilson,
)
from biped_codegen.overrides import (
    apply_overrides,
    parse_assignment,
    parse_overrides,
    parse_value,
    to_toml,
)
from biped_codegen.scenarios import SCENARIOS, get_scenario

# -- the statistics ------------------------------------------------------------------------------


@pytest.mark.parametrize(("k", "n", "lo", "hi"), [
    (5, 10, 0.2366, 0.7634),  # the textbook case
    (0, 10, 0.0, 0.2775),
    (10, 10, 0.7225, 1.0),
    (0, 4, 0.0, 0.4899),
])
def test_wilson_interval_known_values(k, n, lo, hi):
    a, b = wilson(k, n)
    assert (a, b) == (pytest.approx(lo, abs=1e-4), pytest.approx(hi, abs=1e-4))


def test_wilson_bounds_solve_the_score_equation():
    z = 1.959963984540054
    k, n = 37, 100
    for p0 in wilson(k, n):  # (k - n p0)^2 = z^2 n p0 (1 - p0) at both bounds
        assert (k - n * p0) ** 2 == pytest.approx(z * z * n * p0 * (1 - p0), rel=1e-9)
    assert all(math.isnan(x) for x in wilson(0, 0))


def test_survival_rule():
    ok = {"error": None, "fell": False, "distance_m": 1.29}
    assert survived(ok)
    assert survived({**ok, "distance_m": 1.11})
    assert not survived({**ok, "distance_m": 1.31})
    assert not survived({**ok, "fell": True})
    assert not survived({**ok, "error": "RuntimeError: x", "fell": None})


# -- the draws ---------------------------------------------------------------------------------


def test_same_seed_same_draws_whatever_the_count():
    f = factors_for(SCENARIOS["push"], DEFAULT_RANGES)
    assert list(f) == list(FACTORS)  # the push base draws every factor
    a, b = draw(11, 8, f), draw(11, 8, f)
    assert a == b
    assert draw(11, 3, f) == a[:3]  # a draw does not depend on how many follow
    assert draw(12, 8, f) != a
    for d in a:
        for k, (lo, hi) in f.items():
            assert lo <= d[k] <= hi


def test_factors_follow_the_base():
    case1 = factors_for(SCENARIOS["slow-disturbance"], DEFAULT_RANGES)
    assert "push_time_s" not in case1 and "mass_scale" in case1
    assert DEFAULT_RANGES["coulomb_nm"] == (30.0, 60.0)
    assert DEFAULT_RANGES["torque_nm"] == (15.0, 40.0)
    noise = draw(3, 2, factors_for(SCENARIOS["noise"], DEFAULT_RANGES), noise_seed=True)
    assert all(isinstance(d["noise_seed"], int) for d in noise)
    assert noise[0]["noise_seed"] != noise[1]["noise_seed"]
    with pytest.raises(MonteCarloError, match="push_time_s"):
        factors_for(SCENARIOS["slow-disturbance"], DEFAULT_RANGES, ["push_time_s"])


def test_scenario_for_puts_the_draw_into_the_disturbances():
    f = factors_for(SCENARIOS["push"], DEFAULT_RANGES)
    (values,) = draw(5, 1, f)
    sc = scenario_for(SCENARIOS["push"], values)
    by_type = {d["type"]: d for d in sc["disturbances"]}
    assert by_type["ParameterMismatch"]["com_scale"] == values["com_scale"]
    assert by_type["JointFriction"]["k1"] == values["coulomb_nm"]
    assert by_type["JointFriction"]["k2"] == values["viscous_nms"]
    assert by_type["ConstantTorque"]["torque"] == values["torque_nm"]
    assert by_type["Push"]["t"] == values["push_time_s"]
    assert by_type["Push"]["ddtheta3"] == values["push_rate_rad_s"]
    assert by_type["Push"]["dtheta3_deg"] == 5.0  # kept
    assert SCENARIOS["push"]["disturbances"][3]["t"] == 2.0  # the base is not changed
    noisy = scenario_for(SCENARIOS["noise"], {"noise_seed": 42})
    assert noisy["seed"] == 42


def test_ranges_file(tmp_path):
    p = tmp_path / "r.toml"
    p.write_text("[ranges]\nmass_scale = [1.4, 1.6]\ntorque_nm = [20, 20]\n")
    assert read_ranges(p) == {"mass_scale": (1.4, 1.6), "torque_nm": (20.0, 20.0)}
    p.write_text("coulomb = [1, 2]\n")
    with pytest.raises(MonteCarloError, match="coulomb"):
        read_ranges(p)
    p.write_text("mass_scale = [1.6, 1.4]\n")
    with pytest.raises(MonteCarloError, match="mass_scale"):
        read_ranges(p)
    p.write_text("mass_scale = [1.6, \n")
    with pytest.raises(MonteCarloError, match="TOML"):
        read_ranges(p)


# -- overrides and TOML ------------------------------------------------------------------------


def test_set_values_are_toml_else_text():
    assert parse_value("5") == 5 and parse_value("0.5") == 0.5
    assert parse_value("inf") == math.inf and parse_value("Infinity") == math.inf
    assert parse_value("-Infinity") == -math.inf and math.isnan(parse_value("nan"))
    assert parse_value("true") is True and parse_value("[0.69, 0.72]") == [0.69, 0.72]
    assert parse_value("strict") == "strict" and parse_value('"5"') == "5"
    assert parse_assignment("observer.c=800") == ("observer.c", 800)
    assert parse_overrides(["t_max=1", "t_max=2"]) == {"t_max": 2}
    for bad in ("novalue", "=3", "a..b=1", "t_max=", "a b=1"):
        with pytest.raises(ValueError, match="--set"):
            parse_assignment(bad)


def test_apply_overrides_makes_nested_tables():
    base = {"t_max": 3.0, "disturbances": [{"type": "Push", "t": 1.0}]}
    out = apply_overrides(base, {"controller.departures.swing_speed_cap": math.inf,
                                 "disturbances.0.t": 2.0, "t_max": 1.0})
    assert out["controller"] == {"departures": {"swing_speed_cap": math.inf}}
    assert out["disturbances"][0]["t"] == 2.0 and out["t_max"] == 1.0
    assert base["disturbances"][0]["t"] == 1.0  # a copy
    with pytest.raises(ValueError, match="t_max"):
        apply_overrides(base, {"t_max.x": 1})
    with pytest.raises(ValueError, match="disturbances.5"):
        apply_overrides(base, {"disturbances.5.t": 1})


def test_to_toml_round_trips_a_scenario():
    sc = {**SCENARIOS["noise"], "name": "x", "t_max": 2.5,
          "plant": {"substeps": 48}, "extra": {"a": {"b": math.inf}}}
    back = tomllib.loads(to_toml(sc))
    assert back == json.loads(json.dumps(sc, allow_nan=True))  # tuples as lists
    with pytest.raises(ValueError, match="hip_band"):
        to_toml({"controller": {"hip_band": None}})


# -- a short report ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reports():
    kw = {"overrides": {"t_max": 0.3}}
    return (run_montecarlo("noise", 2, 5, workers=1, **kw),
            run_montecarlo("noise", 2, 5, workers=2, **kw))


def test_same_seed_same_results_on_one_or_two_workers(reports):
    one, two = reports
    assert one.workers == 1 and two.workers == 2
    for a, b in zip(one.runs, two.runs, strict=True):
        assert a["draw"] == b["draw"] and a["scenario"] == b["scenario"]
        assert (a["distance_m"], a["fell"]) == (b["distance_m"], b["fell"])


def test_report_files(reports, tmp_path):
    r = reports[1]
    paths = r.save(tmp_path / "mc")
    assert [p.name for p in paths] == ["montecarlo.json", "montecarlo.csv", "survival.png"]
    data = json.loads(paths[0].read_text())
    for key in ("n", "seed", "scheduler", "ranges", "survival", "at_rest", "runs"):
        assert key in data
    assert data["n"] == 2 and data["seed"] == 5 and data["scheduler"] == "local"
    assert data["survival"]["rate"] == 0.0  # 0.3 s: nobody walks 1.2 m
    assert data["survival"]["ci_high"] == pytest.approx(wilson(0, 2)[1])
    for run in data["runs"]:
        for key in ("draw", "scenario", "fell", "distance_m", "ended_at_rest", "fall_time_s",
                    "fall_reason", "error", "worker"):
            assert key in run
        assert run["worker"].startswith("tcp://")
        again = get_scenario(tmp_path / "mc" / run["scenario_file"])  # re-runnable as it is
        assert again.seed == run["draw"]["noise_seed"] and again.t_max == 0.3
    rows = list(csv.DictReader(paths[1].open()))
    assert len(rows) == 2 and "mass_scale" in rows[0] and "worker" in rows[0]
    assert paths[2].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "survival: 0/2" in r.table()
    # 0.3 s walks no one to the goal: both stood outside it, at the start
    assert data["failures"] == [{"where": "start", "how": "stood outside 1.2 +- 0.1 m",
                                 "count": 2}]
    assert "not survived: start: stood outside 1.2 +- 0.1 m 2" in r.table()


def test_an_unpaired_report_has_no_paired_keys(reports, tmp_path):
    r = reports[0]
    data = r.to_json()
    assert data["paired"] is False and "shortened" not in data and r.shortened() is None
    assert not any(k in run for run in data["runs"] for k in PAIRED_COLUMNS)
    head = r.csv_text().splitlines()[0].split(",")
    assert head == ["index", *r.factors, *CSV_COLUMNS[1:]]


# -- paired runs -------------------------------------------------------------------------------


def test_paired_scenario_is_the_pushed_one_minus_the_push():
    (values,) = draw(4, 1, factors_for(SCENARIOS["push"], DEFAULT_RANGES))
    pushed = {**scenario_for(SCENARIOS["push"], values), "seed": 7, "t_max": 5.0}
    twin = paired_scenario(pushed)
    assert [d["type"] for d in pushed["disturbances"]] == [
        "ParameterMismatch", "JointFriction", "ConstantTorque", "Push"]
    assert twin["disturbances"] == pushed["disturbances"][:3]  # the same draws, no push
    assert {k: v for k, v in twin.items() if k != "disturbances"} == {
        k: v for k, v in pushed.items() if k != "disturbances"}  # seed, t_max, ... kept
    assert len(pushed["disturbances"]) == 4  # a copy
    twin["disturbances"][0]["mass_scale"] = -1.0
    assert pushed["disturbances"][0]["mass_scale"] == values["mass_scale"]


def _summary(touchdowns, push_t=None):
    """A run summary's events: touchdowns [(t, step, length)] and a push at ``push_t``."""
    ev = [{"t": t, "kind": "touchdown", "step": k, "step_length": x} for t, k, x in touchdowns]
    ev += [{"t": 0.5 + t, "kind": "lift-off"} for t, _, _ in touchdowns]
    if push_t is not None:
        ev.append({"t": push_t, "kind": "push", "delta_dtheta": [0, 0, 1.0, 0, 0]})
    return {"events": sorted(ev, key=lambda e: e["t"])}


def test_step_comparison_is_by_index_after_the_push():
    pushed = _summary([(1.0, 1, 0.2), (1.6, 2, 0.2), (2.1, 3, 0.15), (2.5, 4, 0.3)], 2.0)
    twin = _summary([(1.0, 1, 0.2), (1.6, 2, 0.2), (1.95, 3, 0.1), (2.4, 4, 0.2)])
    c = compare_steps(pushed, twin)
    # step 3 (the first touchdown after 2.0 s) against the twin's step 3, though the twin
    # took it before 2.0 s (a time rule would pick its step 4)
    assert (c["push_applied_s"], c["push_step"]) == (2.0, 3)
    assert (c["push_step_length_m"], c["paired_step_length_m"]) == (0.15, 0.1)
    assert c["step_change_pct"] == pytest.approx(50.0) and c["shortened"] is False
    assert list(c) == list(PAIRED_COLUMNS[:6])
    for ref, change, short in ((0.2, -25.0, True), (0.16, -6.25, False),
                               (1 / 6, -10.0, True)):  # exactly 10 % shorter counts
        twin = _summary([(1.6, 2, 0.2), (2.2, 3, ref)])
        c = compare_steps(pushed, twin)
        assert c["step_change_pct"] == pytest.approx(change) and c["shortened"] is short
    none = dict.fromkeys(PAIRED_COLUMNS[:6])
    assert compare_steps(_summary([(1.0, 1, 0.2)]), twin) == none  # no push
    assert compare_steps(None, twin) == none  # the pushed run raised
    late = compare_steps(_summary([(1.0, 1, 0.2)], 2.0), twin)  # no touchdown after it
    assert late == {**none, "push_applied_s": 2.0}
    for missing in (None, _summary([(1.6, 2, 0.2)])):  # twin raised / never took step 3
        c = compare_steps(pushed, missing)
        assert (c["push_step"], c["push_step_length_m"]) == (3, 0.15)
        assert c["paired_step_length_m"] is c["step_change_pct"] is c["shortened"] is None


def test_shortened_rate_counts_only_survivors():
    runs = [{"survived": True, "shortened": True, "step_change_pct": -20.0},
            {"survived": True, "shortened": True, "step_change_pct": -11.0},
            {"survived": True, "shortened": False, "step_change_pct": -5.0},
            {"survived": True, "shortened": None, "step_change_pct": None},  # not compared
            {"survived": False, "shortened": True, "step_change_pct": -50.0},
            {"survived": False, "shortened": None, "step_change_pct": None}]
    s = shortened_rate(runs)
    assert (s["count"], s["n"], s["compared"]) == (2, 4, 3)
    assert s["rate"] == 0.5 and (s["ci_low"], s["ci_high"]) == wilson(2, 4)
    empty = shortened_rate(runs[4:])
    assert empty["n"] == 0 and empty["rate"] is None and empty["ci_low"] is None


@pytest.fixture(scope="module")
def paired_reports():
    """Two draws of push with the push early (1.5-1.6 s) and a run to 2.4 s, paired and not."""
    kw = {"ranges": {"push_time_s": [1.5, 1.6]}, "overrides": {"t_max": 2.4}, "workers": 2}
    return (run_montecarlo("push", 2, 3, paired=True, **kw), run_montecarlo("push", 2, 3, **kw))


def test_paired_report(paired_reports, tmp_path):
    paired, plain = paired_reports
    assert paired.paired and not plain.paired
    for a, b in zip(paired.runs, plain.runs, strict=True):  # the pushed runs are the same
        assert a["scenario"] == b["scenario"] and a["draw"] == b["draw"]
        assert (a["distance_m"], a["fell"], a["survived"]) == (
            b["distance_m"], b["fell"], b["survived"])
        assert a["paired_scenario"] == {**paired_scenario(a["scenario"]),
                                        "name": a["scenario"]["name"] + "-paired"}
        assert a["error"] is None and a["paired_error"] is None
        assert 1.5 - 0.02 < a["push_applied_s"] <= 1.6 and a["push_step"] >= 1
        if a["step_change_pct"] is not None:
            assert a["step_change_pct"] == pytest.approx(
                100 * (a["push_step_length_m"] / a["paired_step_length_m"] - 1))
            assert a["shortened"] is (a["step_change_pct"] <= -10.0)
        assert a["paired_worker"].startswith("tcp://")
    paths = paired.save(tmp_path / "mc")
    data = json.loads(paths[0].read_text())
    assert data["paired"] is True and "shortened_rule" in data
    for key in ("count", "n", "rate", "ci_low", "ci_high", "compared"):
        assert key in data["shortened"]
    assert data["shortened"]["n"] == data["survival"]["count"]  # among survivors
    for run in data["runs"]:
        for key in PAIRED_COLUMNS:
            assert key in run
        twin = get_scenario(tmp_path / "mc" / run["paired_scenario_file"])
        assert [type(d).__name__ for d in twin.disturbances] == [
            "ParameterMismatch", "JointFriction", "ConstantTorque"]
    rows = list(csv.DictReader(paths[1].open()))
    assert len(rows) == 2 and all(k in rows[0] for k in PAIRED_COLUMNS)
    assert float(rows[0]["push_time_s"]) == paired.runs[0]["draw"]["push_time_s"]  # the draw
    assert "shortened >= 10 %" in paired.table()


# -- the command line --------------------------------------------------------------------------


@pytest.mark.parametrize(("args", "word"), [
    (["--base", "nope"], "nope"),
    (["--n", "0"], "--n"),
    (["--seed", "-1"], "--seed"),
    (["--set", "controller.no_such_field=1"], "no_such_field"),
    (["--set", "novalue"], "KEY=VALUE"),
    (["--base", "nominal"], "none of the disturbances"),
    (["--paired"], "--paired"),  # slow-disturbance has no push
    (["--base", "noise", "--paired"], "--paired"),
])
def test_bad_input_exits_2_before_any_run(args, word, tmp_path, capsys):
    argv = ["montecarlo", "--base", "slow-disturbance", "--n", "2", "--out",
            str(tmp_path / "mc"), "--quiet"]
    rc = cli.main([*argv, *args])
    err = capsys.readouterr().err
    assert rc == 2 and word in err and "Traceback" not in err
    assert not (tmp_path / "mc").exists()


@pytest.mark.parametrize("command", [
    ["montecarlo", "--base", "slow-disturbance", "--n", "1"],
    ["push-sweep", "--phases", "1", "--magnitudes", "1"],
    ["family", "--only", "nominal"],
    ["figures"],
    ["simulate", "--scenario", "nominal"],
])
def test_out_naming_a_file_is_refused_before_the_run(command, tmp_path, capsys):
    f = tmp_path / "a-file"
    f.write_text("keep me")
    for out in (f, f / "below"):
        assert cli.main([*command, "--out", str(out), "--quiet"]) == 2
        assert "--out" in capsys.readouterr().err
    assert f.read_text() == "keep me"


def test_compare_out_must_be_a_writable_file_place(tmp_path, capsys):
    assert cli.main(["compare", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert "--out" in capsys.readouterr().err
    f = tmp_path / "a-file"
    f.write_text("")
    assert cli.main(["compare", str(tmp_path), "--out", str(f / "x.png")]) == 2
    assert "--out" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_out_in_an_unwritable_folder_is_refused(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    try:
        assert cli.main(["montecarlo", "--base", "push", "--n", "1", "--out",
                         str(ro / "mc"), "--quiet"]) == 2
        assert "--out" in capsys.readouterr().err
    finally:
        ro.chmod(0o700)


def test_montecarlo_help_explains_every_option(capsys):
    assert cli.main(["montecarlo", "--help"]) == 0
    out = capsys.readouterr().out
    for opt in ("--base", "--n", "--seed", "--scheduler", "--workers", "--config", "--set",
                "--out", "--quiet", "Wilson", "1.3-1.7", "--paired"):
        assert opt in out


def test_failures_are_counted_by_where_and_how():
    """A run that did not survive is classed by the distance it travelled (start, backward,
    walking, stop) and by its fall reason without the numbers; survivors are not counted."""
    def run(d, reason=None, fell=True, error=None):
        e = {"distance_m": d, "fell": fell, "fall_reason": reason, "error": error}
        return {**e, "survived": survived(e)}

    slip = "contact slip at the rear foot (|Fx| = 18.18 N at Fy = 16.53 N, mu = 0.8)"
    runs = [run(1.15, slip), run(1.13, slip.replace("18.18", "3.0")), run(0.02, slip),
            run(-0.36, "contact cop at the base foot (CoP -0.087 m at Fy = 11 N)"),
            run(0.5, "hip below 0.5 m"), run(1.31, fell=False), run(1.2, fell=False),
            run(None, fell=None, error="boom")]
    assert failure_class(runs[6]) is None  # a survivor
    assert failure_class(runs[0]) == ("stop", "contact slip at the rear foot")
    assert failure_class(runs[2]) == ("start", "contact slip at the rear foot")
    assert failure_class(runs[3]) == ("backward", "contact cop at the base foot")
    assert failure_class(runs[4]) == ("walking", "hip below 0.5 m")
    assert failure_class(runs[5]) == ("stop", "stood outside 1.2 +- 0.1 m")
    assert failure_class(runs[7]) == ("-", "raised")
    counts = failure_counts(runs)
    assert counts[0] == {"where": "stop", "how": "contact slip at the rear foot", "count": 2}
    assert sum(c["count"] for c in counts) == 7 and len(counts) == 6
