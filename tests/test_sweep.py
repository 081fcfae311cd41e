"""The push-recovery sweep: a small map on the nominal walk (2 magnitudes x 2 phases, on a
local Dask cluster of 2 workers), its files, its consistency with the reference run, a run
that raised, bad arguments and the CLI."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest

from biped_codegen import cli
from biped_codegen.sweep import (
    CSV_COLUMNS,
    SweepError,
    _failed_record,
    gait_cycle,
    push_map_figure,
    push_sweep,
)

MAGNITUDES = (0.5, 3.0)  # rad/s: a small push and a very large one
PHASES = 2


@pytest.fixture(scope="module")
def sweep():
    lines: list[str] = []
    result = push_sweep("nominal", MAGNITUDES, PHASES, workers=2, progress=lines.append)
    return result, lines


def _touchdowns(summary):
    return [e["t"] for e in summary["events"] if e["kind"] == "touchdown"]


def test_one_row_per_magnitude_and_phase_inside_the_cycle(sweep):
    r, _ = sweep
    c, dt = r.cycle, r.dt
    assert len(r.records) == len(MAGNITUDES) * PHASES
    assert r.phases == (0.0, 0.5)
    assert {(x["phase"], x["magnitude_rad_s"]) for x in r.records} == {
        (p, m) for p in (0.0, 0.5) for m in MAGNITUDES}
    for x in r.records:
        assert x["t_push_s"] == pytest.approx(c.t_start_s + x["phase"] * c.period_s)
        assert c.t_start_s <= x["t_push_s"] < c.t_end_s
        # applied at the start of the control interval holding the requested time
        assert x["t_push_s"] - dt - 1e-9 < x["t_push_applied_s"] <= x["t_push_s"] + 1e-9
        assert x["t_push_applied_s"] >= c.t_touchdown_s  # after touchdown k
        assert x["push_in"] in ("DSP", "SSP")


def test_cycle_is_two_steady_steps_of_the_reference(sweep):
    r, _ = sweep
    c, ref = r.cycle, r.reference
    tds = _touchdowns(ref)
    lo, hi = ref["steady_window_s"]
    assert c.k >= 2
    assert c.t_touchdown_s == tds[c.k - 1]
    assert c.period_s == pytest.approx(tds[c.k + 1] - tds[c.k - 1])
    assert lo - 1e-9 <= tds[c.k - 1] and tds[c.k + 1] <= hi + 1e-9
    assert 0.0 <= c.t_start_s - c.t_touchdown_s < r.dt + 1e-9
    assert r.mean_steady_step_m == pytest.approx(np.mean(ref["steady_step_lengths_m"]))


def test_reference_walks_and_the_pushes_act_only_from_their_time(sweep):
    r, _ = sweep
    ref = r.reference
    # the nominal walk reaches its target distance (1.2 m) without falling, and stops
    assert not ref["fell"]
    assert ref["distance_m"] == pytest.approx(1.2, abs=0.05)  # the controller's target
    assert ref["ended_at_rest"]
    ref_tds = _touchdowns(ref)
    for x in r.records:
        before = [t for t in ref_tds if t < x["t_push_applied_s"]]
        # identical to the reference until the push
        assert x["touchdowns_s"][:len(before)] == pytest.approx(before, abs=1e-12)
        assert x["ref_step_length_m"] == next(
            e["step_length"] for e in ref["events"]
            if e["kind"] == "touchdown" and e["t"] > x["t_push_applied_s"])
        # the push changes the walk afterwards (a fall, or other touchdowns)
        after = x["touchdowns_s"][len(before):len(before) + 2]
        ref_after = ref_tds[len(before):len(before) + 2]
        assert x["fell"] or not np.allclose(after, ref_after, atol=1e-6, rtol=0)
        if x["fell"]:  # (a pushed robot may fall after walking further than the reference)
            assert x["fall_time_s"] > x["t_push_applied_s"]


def test_step_change_is_relative_to_the_mean_steady_step(sweep):
    r, _ = sweep
    mean = r.mean_steady_step_m
    for x in r.records:
        if x["push_step_length_m"] is None:
            assert x["step_change_pct"] is None
        else:
            assert x["step_change_pct"] == pytest.approx(
                100 * (x["push_step_length_m"] - mean) / mean)
            assert x["step_change_vs_ref_pct"] == pytest.approx(
                100 * (x["push_step_length_m"] / x["ref_step_length_m"] - 1))


def test_largest_survived_by_phase_matches_the_rows(sweep):
    r, _ = sweep
    best = r.largest_survived_by_phase()
    assert set(best) == set(r.phases)
    for ph, m in best.items():
        ok = [x["magnitude_rad_s"] for x in r.records if x["phase"] == ph and not x["fell"]]
        assert m == (max(ok) if ok else None)
    text = r.table()
    assert "largest push survived at each phase" in text
    for ph, m in best.items():
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"phase {ph:.3f}"))
        assert (f"{m:g} rad/s" if m is not None else "all fell") in line
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert len(rows) == 1 + len(r.records)  # header + one per run


def test_progress_bar_counts_to_the_number_of_runs(sweep):
    _, lines = sweep
    n = len(MAGNITUDES) * PHASES
    bars = [ln for ln in lines if ln.startswith("[")]
    assert bars[-1].split("]")[1].split()[0] == f"{n}/{n}"
    assert "0 failed" in bars[-1] and "s left" in bars[-1]


def test_each_run_names_its_worker(sweep):
    r, _ = sweep
    assert r.workers == 2
    assert all(x["error"] is None and x["worker"].startswith("tcp://") for x in r.records)


def test_a_run_that_raised_is_a_row_with_its_error(sweep, tmp_path):
    r, _ = sweep
    first = r.records[0]
    bad = _failed_record(first["phase"], first["t_push_s"], first["magnitude_rad_s"],
                         "RuntimeError: boom", "tcp://127.0.0.1:1")
    failed = dataclasses.replace(r, records=[bad, *r.records[1:]])
    others = [x["magnitude_rad_s"] for x in r.records[1:]
              if x["phase"] == first["phase"] and x["fell"] is False]
    assert failed.largest_survived_by_phase()[first["phase"]] == (max(others) if others
                                                                  else None)
    text = failed.table()
    assert "error: RuntimeError: boom" in text and "raised" in text
    push_map_figure(failed)
    failed.save(tmp_path / "out")
    with open(tmp_path / "out" / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["error"] == "RuntimeError: boom" and rows[0]["fell"] == ""


def test_save_writes_csv_json_png(sweep, tmp_path):
    r, _ = sweep
    paths = r.save(tmp_path / "out")
    assert [p.name for p in paths] == ["sweep.csv", "sweep.json", "push_map.png"]
    with open(tmp_path / "out" / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(r.records) and tuple(rows[0]) == CSV_COLUMNS
    assert {float(x["magnitude_rad_s"]) for x in rows} == set(MAGNITUDES)
    data = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert data["base"] == "nominal"
    assert data["gait_cycle"]["k"] == r.cycle.k
    assert data["gait_cycle"]["period_s"] == pytest.approx(r.cycle.period_s)
    assert len(data["runs"]) == len(r.records)
    best = {d["phase"]: d["largest_survived_rad_s"] for d in data["largest_survived_by_phase"]}
    assert best == r.largest_survived_by_phase()
    png = (tmp_path / "out" / "push_map.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    from matplotlib.image import imread

    img = imread(tmp_path / "out" / "push_map.png")
    assert img.shape[0] > 200 and img.shape[1] > 400
    assert np.std(img[..., :3]) > 0.05  # not blank


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"magnitudes": []}, "magnitudes"),
        ({"magnitudes": [1.0, 0.0]}, "magnitudes"),
        ({"magnitudes": [-1.0]}, "magnitudes"),
        ({"magnitudes": [math.nan]}, "magnitudes"),
        ({"magnitudes": [math.inf]}, "magnitudes"),
        ({"magnitudes": ["x"]}, "magnitudes"),
        ({"phases": 0}, "phases"),
        ({"phases": 2.5}, "phases"),
        ({"phases": True}, "phases"),
        ({"workers": 0}, "workers"),
        ({"base": "no-such-scenario"}, "nominal"),  # the known names are listed
    ],
)
def test_bad_arguments_raise_value_error(kwargs, word):
    with pytest.raises(ValueError, match=word):
        push_sweep(**kwargs)


def test_gait_cycle_needs_a_steady_walk_without_a_fall():
    def td(t, length=0.2):
        return {"t": t, "kind": "touchdown", "step_length": length}

    short = {"fell": False, "events": [td(0.7), td(1.3), td(2.0)],
             "steady_window_s": [1.3, 3.0]}
    with pytest.raises(ValueError, match=r"'mine'.* 3 steps"):
        gait_cycle(short, 0.02, "mine")
    fell = {"fell": True, "fall_time_s": 1.5, "events": [td(0.7)], "steady_window_s": None}
    with pytest.raises(SweepError, match=r"'mine'.*fell.* 1 steps"):
        gait_cycle(fell, 0.02, "mine")
    ok = {"fell": False, "events": [td(0.7), td(1.31), td(2.0), td(2.6), td(3.2), td(3.9)],
          "steady_window_s": [1.31, 3.5]}
    c = gait_cycle(ok, 0.02, "mine")  # k = 2 (2.6 <= 3.5) or 3 (3.2 <= 3.5): the earlier
    assert (c.k, c.t_touchdown_s, c.t_start_s) == (2, 1.31, pytest.approx(1.32))
    assert c.period_s == pytest.approx(2.6 - 1.31)


@pytest.mark.parametrize("bad", ["1,abc", "0.5,-1", "", "nan", "1,,2"])
def test_cli_bad_magnitudes_exit_2(bad, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["push-sweep", "--magnitudes", bad, "--out", str(out), "--quiet"]) == 2
    assert "magnitudes" in capsys.readouterr().err
    assert not out.exists()


def test_cli_bad_base_and_phases_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["push-sweep", "--base", "nope", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "nominal" in err
    assert cli.main(["push-sweep", "--phases", "0", "--out", str(out), "--quiet"]) == 2
    assert cli.main(["push-sweep", "--phases", "x", "--out", str(out), "--quiet"]) == 2
    assert not out.exists()


def test_cli_help_explains_every_option(capsys):
    assert cli.main(["--help"]) == 0
    assert "push-sweep" in capsys.readouterr().out
    assert cli.main(["push-sweep", "--help"]) == 0
    out = capsys.readouterr().out
    for opt in ("--base", "--magnitudes", "--phases", "--workers", "--scheduler", "--out",
                "--quiet",
                "results/push-sweep", "0.5,1,1.5,2,2.5,3", "rad/s"):
        assert opt in out
