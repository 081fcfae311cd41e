"""biped_codegen.regions: the neighbourhood (each tuned setting at -10 % and +10 %, one at a
time) and the departures report (each departure at its paper value, on the same Monte-Carlo
draws as the defaults). The plans are checked without running; the tables from synthetic
results; the CLI's refusals before any run; and one tiny real run of each, end to end."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from biped_codegen import cli
from biped_codegen.control.config import Departures
from biped_codegen.montecarlo import DEFAULT_RANGES, draw, factors_for, wilson
from biped_codegen.regions import (
    KEPT,
    LINES,
    TUNED,
    DeparturesResult,
    RegionsError,
    departure_rows,
    departures_markdown,
    mcnemar_p,
    neighbourhood_markdown,
    neighbours,
    noise_lines,
    plan_departures,
    plan_neighbourhood,
    resolve_settings,
    short,
)
from biped_codegen.scenarios import SCENARIOS, get_scenario


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _controller_diff(a: dict, b: dict) -> dict:
    """{controller.GROUP.FIELD: b's value} where two resolved scenarios' controllers differ."""
    fa = _flat(get_scenario(a).controller.to_dict(), "controller.")
    fb = _flat(get_scenario(b).controller.to_dict(), "controller.")
    return {k: fb[k] for k in fa if fa[k] != fb[k]}


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a)
                      and math.isnan(b))


# -- the neighbour list ----------------------------------------------------------------------


def test_every_tuned_setting_at_exactly_minus_and_plus_ten_percent():
    plan = plan_neighbourhood(scenarios=["nominal"])
    assert plan.skipped == {} and plan.settings == list(TUNED)
    assert plan.points[0].setting is None  # the defaults once, first
    rest = plan.points[1:]
    assert len(rest) == 2 * len(TUNED)
    for key in TUNED:
        mine = [p for p in rest if p.setting == key]
        assert [p.factor for p in mine] == [-0.1, 0.1], key
        for p in mine:
            assert p.value == p.default * (1.0 + p.factor)
            assert math.isclose(p.value, p.default * (0.9 if p.factor < 0 else 1.1),
                                rel_tol=1e-12)
    by = {(p.setting, p.factor): p for p in rest}
    assert by[("controller.departures.w_torso_angle", -0.1)].value == pytest.approx(1080.0)
    assert by[("controller.departures.min_normal_force", 0.1)].value == pytest.approx(55.0)
    assert by[("controller.estimate.filter_s", 0.1)].value == pytest.approx(0.165)


def test_each_run_changes_exactly_its_one_setting():
    plan = plan_neighbourhood(scenarios=["nominal", "noise"])
    assert len(plan.jobs) == len(plan.points) * 2
    base = {sc: job for (nb, sc), (_, job) in zip(plan.meta, plan.jobs, strict=True)
            if nb.setting is None}
    assert set(base) == {"nominal", "noise"}
    for (nb, sc), (_, job) in zip(plan.meta, plan.jobs, strict=True):
        diff = _controller_diff(base[sc], job)
        assert diff == ({} if nb.setting is None else {nb.setting: nb.value}), (nb, sc)
        # nothing else of the scenario moves (disturbances, seed, t_max, observer)
        assert {k: v for k, v in job.items() if k != "controller"} == \
            {k: v for k, v in base[sc].items() if k != "controller"}


def test_settings_without_a_neighbour_are_skipped_with_the_reason():
    runs, skipped = neighbours({"a": -math.inf, "b": math.inf, "c": 0.0, "d": None,
                                "e": (0.69, 0.72), "f": True, "g": 2.0})
    assert [(r.setting, r.factor, r.value) for r in runs] == [
        (None, 0.0, None), ("g", -0.1, 1.8), ("g", 0.1, 2.2)]
    assert set(skipped) == {"a", "b", "c", "d", "e", "f"}
    assert "same value" in skipped["a"] and "same value" in skipped["b"]
    assert "still 0" in skipped["c"] and "not a number" in skipped["d"]
    # the paper's preset: min_normal_force = -inf, swing_speed_cap = inf, lift_reward = 0
    plan = plan_neighbourhood(only=["min_normal_force", "swing_speed_cap", "lift_reward",
                                    "w_stance_speed"], scenarios=["nominal"],
                              overrides={"controller.preset": "literal"})
    assert set(plan.skipped) == {f"controller.departures.{k}" for k in (
        "min_normal_force", "swing_speed_cap", "lift_reward")}
    assert "-inf" in plan.skipped["controller.departures.min_normal_force"]
    assert plan.settings == ["controller.weights.w_stance_speed"]
    assert len(plan.jobs) == 3


def test_a_neighbour_outside_its_range_is_skipped_and_set_moves_the_default():
    plan = plan_neighbourhood(only=["past_step_fraction", "w_torso_angle"],
                              scenarios=["nominal"],
                              overrides={"controller.departures.past_step_fraction": 1.9,
                                         "controller.departures.w_torso_angle": 1000.0})
    why = plan.skipped["controller.departures.past_step_fraction"]
    assert "refused" in why and "past_step_fraction" in why  # 2.09 > its maximum 2
    assert [p.value for p in plan.points[1:]] == [900.0, 1100.0]


def test_resolve_settings_names_the_option():
    assert resolve_settings(["w_torso_rate", "controller.estimate.filter_s"]) == [
        "controller.departures.w_torso_rate", "controller.estimate.filter_s"]
    with pytest.raises(RegionsError, match="--only"):
        resolve_settings(["hip_band"])  # excluded, not a tuned setting
    with pytest.raises(RegionsError, match="--scenario"):
        plan_neighbourhood(scenarios=["no-ndo"])


def test_noise_lines_can_each_fail():
    good = {"fell": False, "distance_m": 1.23, "ended_at_rest": True}
    assert noise_lines(good) == {"survived": True, "rest": True}
    assert noise_lines({**good, "fell": True})["survived"] is False
    assert noise_lines({**good, "distance_m": 1.31})["survived"] is False
    assert noise_lines({**good, "distance_m": 1.09})["survived"] is False
    assert noise_lines({**good, "ended_at_rest": False}) == {"survived": True, "rest": False}


class _Recording(dict):
    """A summary that records which keys the lines read."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.read = set()

    def __getitem__(self, k):
        self.read.add(k)
        return super().__getitem__(k)

    def get(self, k, default=None):
        self.read.add(k)
        return super().get(k, default)


def test_the_kept_summary_fields_are_all_the_lines_read():
    s = {"fell": False, "distance_m": 1.2, "ended_at_rest": True, "steady_speed_mps": 0.3,
         "steps": 6, "steady_step_lengths_m": [0.2, 0.2], "hip_height_m": [0.69, 0.71],
         "torso_deg": [0.0, 1.0], "max_abs_torque_nm": 100.0, "min_vertical_reaction_n": 5.0,
         "solver_failures": 0, "solves": 100, "observer_rms_error_nm": 1.0,
         "observer_rms_truth_nm": 10.0, "push_step_length_m": 0.1,
         "mean_steady_step_length_m": 0.2}
    for name, fn in LINES.items():
        rec = _Recording(s)
        fn(rec)
        assert rec.read <= set(KEPT), (name, rec.read - set(KEPT))


# -- the departures list ---------------------------------------------------------------------


def test_departure_rows_are_exactly_what_paper_turns_off():
    mine, paper = Departures(), Departures.paper()
    differ = {f.name for f in dataclasses.fields(Departures)
              if getattr(mine, f.name) != getattr(paper, f.name)}
    rows = departure_rows()
    fields_seen = [short(k) for _, values in rows for k in values]
    assert sorted(fields_seen) == sorted(differ)  # each exactly once
    for _, values in rows:
        for k, v in values.items():
            assert _same(v, getattr(paper, short(k))) and k.startswith("controller.departures.")
    names = dict(rows)
    assert set(names["torso regulation"]) == {"controller.departures.w_torso_angle",
                                              "controller.departures.w_torso_rate"}
    assert names["min normal force"] == {"controller.departures.min_normal_force": -math.inf}


def test_each_without_row_changes_exactly_its_departure_on_the_same_draws():
    plan = plan_departures(2, 1)
    assert [r for r, _ in plan.rows] == ["defaults", *[r for r, _ in departure_rows()]]
    ref = {(sc, i): job for (row, sc, i, _), (_, job) in zip(plan.meta, plan.jobs, strict=True)
           if row == "defaults"}
    assert len(ref) == 4
    values = dict(plan.rows)
    for (row, sc, i, d), (_, job) in zip(plan.meta, plan.jobs, strict=True):
        base = ref[(sc, i)]
        assert d == plan.draws[sc][i]
        diff = _controller_diff(base, job)
        want = values[row]
        assert set(diff) == set(want), (row, diff)
        assert all(_same(diff[k], (list(v) if isinstance(v, tuple) else v))
                   for k, v in want.items())
        # the same draw: disturbances (drawn values included), seed, observer, t_max
        assert {k: v for k, v in job.items() if k not in ("controller", "name")} == \
            {k: v for k, v in base.items() if k not in ("controller", "name")}


def test_the_draws_are_montecarlos_and_the_seed_fixes_them():
    a, b, c = plan_departures(3, 1), plan_departures(3, 1, only=["swing_speed_cap"]), \
        plan_departures(3, 2)
    assert a.draws == b.draws and a.draws != c.draws
    for sc in ("slow-disturbance", "push"):
        assert a.draws[sc] == draw(1, 3, factors_for({**SCENARIOS[sc]}, DEFAULT_RANGES))
    assert set(a.draws["push"][0]) >= {"push_time_s", "push_rate_rad_s"}
    assert [r for r, _ in b.rows] == ["defaults", "swing speed cap"]
    with pytest.raises(RegionsError, match="--only"):
        plan_departures(3, 1, only=["no such thing"])
    for bad, word in (((0, 1), "--n"), ((3, -1), "--seed"), ((True, 1), "--n")):
        with pytest.raises(RegionsError, match=word):
            plan_departures(*bad)


def test_mcnemar_exact_p():
    assert mcnemar_p(0, 0) == 1.0 and mcnemar_p(3, 3) == 1.0
    assert mcnemar_p(0, 5) == pytest.approx(2 / 32)
    assert mcnemar_p(6, 1) == pytest.approx(2 * (1 + 7) / 128)


# -- the tables, from synthetic results ------------------------------------------------------


def _run(setting, factor, scenario, lines, value=None, fell=False):
    return {"setting": setting, "factor": factor, "value": value, "scenario": scenario,
            "lines": lines, "all": all(lines.values()), "error": None,
            "summary": {"fell": fell, "fall_time_s": 2.5 if fell else None,
                        "distance_m": 1.2, "ended_at_rest": not fell}}


def test_neighbourhood_table_from_synthetic_runs():
    a, b = "controller.departures.w_torso_angle", "controller.estimate.filter_s"
    c = "controller.departures.w_torque_rate"
    ok = {"survived": True, "shorter_step": True}
    runs = [_run(None, 0.0, "push", ok), _run(None, 0.0, "noise", {"survived": True,
                                                                     "rest": False}),
            _run(a, -0.1, "push", {"survived": False, "shorter_step": False}, 1080.0, True),
            _run(a, -0.1, "noise", {"survived": True, "rest": False}, 1080.0),
            _run(a, 0.1, "push", {"survived": False, "shorter_step": False}, 1320.0, True),
            _run(a, 0.1, "noise", {"survived": True, "rest": True}, 1320.0),
            _run(b, -0.1, "push", ok, 0.135), _run(b, -0.1, "noise",
                                                    {"survived": True, "rest": True}, 0.135),
            _run(c, -0.1, "push", ok, 2.7e-4),
            _run(c, 0.1, "push", {"survived": True, "shorter_step": False}, 3.3e-4)]
    md = neighbourhood_markdown(runs, ["push", "noise"], {"controller.x.y": "why"})
    lines = md.splitlines()
    assert lines[0] == ("| setting | change | value | push: survived | push: shorter step | "
                        "noise: survived | noise: rest | all |")
    assert lines[2] == "| **defaults** |  | — | ✓ | ✓ | ✓ | ✗ | no |"
    assert lines[3] == "| `w_torso_angle` | -10 % | 1080 | ✗ | ✗ | ✓ | ✗ | no |"
    assert lines[5] == "| `filter_s` | -10 % | 0.135 | ✓ | ✓ | ✓ | ✓ | **yes** |"
    assert "| `w_torso_angle` | +10 % | fell 2.50 s | 1.200 m, rest |" in md
    assert "Missed at the defaults already: noise: rest." in md
    assert "push: survived is missed at w_torso_angle -10 %, w_torso_angle +10 %" in md
    assert ("push: shorter_step is missed at w_torque_rate +10 %, w_torso_angle -10 %, "
            "w_torso_angle +10 %") in md
    assert "| `w_torque_rate` | +10 % | 0.00033 | ✓ | ✗ | — | — | no |" in md
    assert ("Holds only at the default (missed at both -10 % and +10 % of one setting): "
            "push: survived at `w_torso_angle`; push: shorter_step at `w_torso_angle`.") in md
    assert "`controller.x.y`: why" in md
    # a filter_s +10 % that broke nothing, missing: no "only at the default" for filter_s
    assert "at `filter_s`" not in md


def test_departures_table_from_synthetic_runs():
    def runs(pattern_ok, pattern_rest):
        return [{"survived": s, "ended_at_rest": r, "fell": not s, "error": None,
                 "fall_reason": None if s else "hip below 0.5 m"}
                for s, r in zip(pattern_ok, pattern_rest, strict=True)]
    rows = [("defaults", {}), ("torso regulation", {"controller.departures.w_torso_angle": 0.0,
                                                    "controller.departures.w_torso_rate": 0.0}),
            ("min normal force", {"controller.departures.min_normal_force": -math.inf})]
    t, f = True, False
    data = {("defaults", "push"): runs([t, t, t, f], [t, t, f, f]),
            ("torso regulation", "push"): runs([f, f, t, t], [f, f, f, f]),
            ("min normal force", "push"): runs([t, t, t, f], [t, t, f, f])}
    res = DeparturesResult(4, 1, rows, ["push"], {"push": []}, {"push": {}}, data, {}, 2,
                           None, 10.0)
    st = res.stats()
    assert st["defaults"]["push"]["survival"]["count"] == 3
    assert st["torso regulation"]["push"]["vs_defaults"]["survival"] == {
        "lost": 2, "gained": 1, "mcnemar_p": pytest.approx(1.0)}
    assert st["torso regulation"]["push"]["vs_defaults"]["at_rest"]["lost"] == 2
    assert st["torso regulation"]["push"]["fall_reasons"] == {"hip below 0.5 m": 2}
    md = res.markdown()
    lo, hi = wilson(3, 4)
    assert (f"| **defaults** | 3/4 = 75 % ({100 * lo:.0f}–{100 * hi:.0f} %) | 2/4 = 50 %"
            in md)
    assert ("| without torso regulation (w_torso_angle = 0, w_torso_rate = 0) | 2/4 = 50 % "
            in md)
    assert "without min normal force (min_normal_force = -inf)" in md
    assert "| without torso regulation | 2/1 (1) | 2/0 (0.5) |" in md
    assert "same draws in every row" in md
    assert md == departures_markdown(st, rows, ["push"], 4, 1, 10.0, 2)
    json.dumps(res.to_json(), allow_nan=False, default=str)


# -- the command line ------------------------------------------------------------------------


@pytest.mark.parametrize(("args", "word"), [
    (["neighbourhood", "--only", "bogus"], "--only"),
    (["neighbourhood", "--scenario", "nominal-literal"], "--scenario"),
    (["neighbourhood", "--set", "controller.departures.bogus=1"], "bogus"),
    (["neighbourhood", "--set", "novalue"], "KEY=VALUE"),
    (["neighbourhood", "--workers", "0"], "--workers"),
    (["departures", "--n", "0"], "--n"),
    (["departures", "--seed", "-1"], "--seed"),
    (["departures", "--only", "bogus"], "--only"),
    (["departures", "--set", "t_max=-1"], "t_max"),
    (["departures", "--workers", "0"], "--workers"),
])
def test_bad_input_exits_2_before_any_run(args, word, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main([*args, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and word in err and "Traceback" not in err, err
    assert not out.exists() and not (tmp_path / "out.journal.jsonl").exists()


_LINE = '{"key": "k", "fn": "f", "value": 1, "error": null, "worker": null}\n'


def test_a_refused_command_keeps_the_journal_even_with_fresh(tmp_path, capsys):
    journal = tmp_path / "out.journal.jsonl"
    journal.write_text(_LINE)
    argv = ["neighbourhood", "--only", "bogus", "--out", str(tmp_path / "out"), "--quiet"]
    assert cli.main(argv) == 2  # refused (an unknown setting) before any run
    assert journal.read_text() == _LINE
    assert cli.main([*argv, "--fresh"]) == 2  # still before any run: nothing is discarded
    assert "--only" in capsys.readouterr().err and journal.read_text() == _LINE
    assert list(tmp_path.iterdir()) == [journal]


def test_fresh_starts_the_run_without_the_journal_and_a_save_removes_it(tmp_path):
    journal = tmp_path / "out.journal.jsonl"
    journal.write_text(_LINE)
    seen = []

    class Result:
        def save(self, out):
            out.mkdir()
            return "saved"

    def run(path):
        seen.append(path.exists())  # the run starts without the old journal
        path.write_text("")
        return Result()

    out = tmp_path / "out"
    _, saved = cli._run_and_save("test", run, out, (ValueError,), fresh=True)
    assert saved == "saved" and seen == [False]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # journal and aside gone
    other = tmp_path / "again.journal.jsonl"  # without --fresh the run gets the journal
    other.write_text(_LINE)
    seen.clear()
    cli._run_and_save("test", run, tmp_path / "again", (ValueError,))
    assert seen == [True] and not other.exists()


@pytest.mark.parametrize("command", ["neighbourhood", "departures"])
def test_out_naming_a_file_is_refused(command, tmp_path, capsys):
    f = tmp_path / "a-file"
    f.write_text("keep me")
    assert cli.main([command, "--out", str(f), "--quiet"]) == 2
    assert "--out" in capsys.readouterr().err and f.read_text() == "keep me"


def test_help_lists_the_options(capsys):
    for command in ("neighbourhood", "departures"):
        assert cli.main([command, "--help"]) == 0
        out = capsys.readouterr().out
        for opt in ("--only", "--set", "--workers", "--scheduler", "--out", "--quiet"):
            assert opt in out, (command, opt)
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "neighbourhood" in out and "departures" in out


# -- tiny real runs, end to end --------------------------------------------------------------


def test_a_tiny_neighbourhood_end_to_end(tmp_path, capsys):
    out = tmp_path / "nb"
    rc = cli.main(["neighbourhood", "--only", "filter_s", "--scenario", "nominal",
                   "--set", "t_max=0.3", "--workers", "1", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "3/3 runs" in captured.err  # a progress line per finished run
    data = json.loads((out / "neighbourhood.json").read_text())
    runs = data["runs"]
    assert [(r["setting"], r["factor"]) for r in runs] == [
        (None, 0.0), ("controller.estimate.filter_s", -0.1),
        ("controller.estimate.filter_s", 0.1)]
    assert [r["value"] for r in runs[1:]] == [pytest.approx(0.135), pytest.approx(0.165)]
    assert data["errors"] == 0 and data["scenarios"] == ["nominal"]
    for r in runs:
        assert r["summary"]["duration_s"] == pytest.approx(0.3) and not r["summary"]["fell"]
        assert set(r["lines"]) == {"walk", "rest", "speed_and_settling", "constraints",
                                   "constraints_as_printed"}
        assert r["lines"]["walk"] is False  # 0.3 s is not a walk
    md = (out / "neighbourhood.md").read_text()
    assert md in captured.out and "| `filter_s` | +10 % | 0.165 |" in md
    assert not (tmp_path / "nb.journal.jsonl").exists()  # deleted once the folder is written


def test_an_interrupted_neighbourhood_resumes_from_its_journal(tmp_path, capsys, monkeypatch):
    from biped_codegen import regions
    from biped_codegen.outputs import json_clean

    out, journal = tmp_path / "nb", tmp_path / "nb.journal.jsonl"
    argv = ["neighbourhood", "--only", "filter_s", "--scenario", "nominal",
            "--set", "t_max=0.3", "--workers", "1", "--out", str(out)]
    first: dict = {}

    def full_disk(folder, stem, data, markdown):
        first.update(data=json_clean(data), markdown=markdown)  # as it would be written
        raise OSError("No space left on device")

    monkeypatch.setattr(regions, "_save_report", full_disk)
    assert cli.main(argv) == 2  # all 3 runs done, then the save fails
    err = capsys.readouterr().err
    assert "No space left" in err and f"kept in {journal}" in err and not out.exists()
    lines = journal.read_text().splitlines()
    assert len(lines) == 3
    # as if killed while the third outcome was being written
    journal.write_text("\n".join(lines[:2]) + "\n" + lines[2][:50])
    monkeypatch.undo()
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert f"resuming 2 of 3 runs from {journal}" in captured.err and "3/3 runs" in captured.err
    assert not journal.exists()  # the folder is written: the journal is gone

    def tables(markdown: str) -> list[str]:  # without the line "N runs in T s on K workers."
        return [line for line in markdown.splitlines() if " runs in " not in line]

    assert tables((out / "neighbourhood.md").read_text()) == tables(first["markdown"])
    data = json.loads((out / "neighbourhood.json").read_text())

    def runs(d: dict) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "worker"} for r in d["runs"]]

    assert runs(data) == runs(first["data"])


def test_a_tiny_departures_report_end_to_end(tmp_path, capsys):
    out = tmp_path / "dep"
    rc = cli.main(["departures", "--n", "1", "--seed", "1", "--only", "liftoff_rule",
                   "--set", "t_max=0.3", "--workers", "1", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "4/4 runs" in captured.err
    data = json.loads((out / "departures.json").read_text())
    assert [r["name"] for r in data["rows"]] == ["defaults", "lift-off rule"]
    assert data["rows"][1]["paper_values"] == {"controller.departures.liftoff_rule":
                                               "reaction"}
    assert data["draws"]["push"] == draw(1, 1, factors_for(SCENARIOS["push"], DEFAULT_RANGES))
    for key, runs in data["runs"].items():
        assert len(runs) == 1 and runs[0]["error"] is None, key
        assert runs[0]["survived"] is False  # 0.3 s: not 1.2 m
    assert data["stats"]["defaults"]["push"]["survival"]["n"] == 1
    md = (out / "departures.md").read_text()
    assert md in captured.out and "without lift-off rule (liftoff_rule = reaction)" in md
