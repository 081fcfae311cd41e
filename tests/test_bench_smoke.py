"""Smoke test of ``python -m biped_codegen.bench --quick``: it runs and writes the JSON keys.

No timing assertions (the machine is shared and noisy); the codegen section is not run.
"""

from __future__ import annotations

import json

from biped_codegen import bench


def test_bench_quick_writes_results_and_keeps_other_sections(tmp_path, capsys):
    out = tmp_path / "bench" / "results.json"
    out.parent.mkdir()
    out.write_text(json.dumps({"controller": {"kept": True}}))

    rc = bench.main(["--quick", "--sections", "model,plant", "--out", str(out)])
    assert rc == 0

    data = json.loads(out.read_text())
    assert data["controller"] == {"kept": True}
    assert {"machine", "model", "plant", "codegen"} <= set(data)
    for key in ("cpu", "cores", "python", "numpy", "casadi", "sympy", "pinocchio", "date"):
        assert key in data["machine"]

    model = data["model"]
    assert model["quick"] is True
    for name in ("ours", "ours_ctypes", "lambdify", "casadi_external"):
        assert {"median", "p99"} <= set(model["single"][name])
    if model["extension"]:  # the CPython extension's price of the NaN/inf check
        assert {"extension_raw", "extension_raw_no_check"} <= set(model["single"])
        assert "validation_us" in model and "method_layer_us" in model
    assert model["ratios"]["ctypes_over_ours_single"]["of_medians"] > 0
    for name in ("ours", "lambdify_vectorised"):
        assert {"median", "p99"} <= set(model["batched"][name])
    for name in ("lambdify_over_ours_single", "lambdify_vec_over_ours_batched"):
        assert model["ratios"][name]["of_medians"] > 0
    # All contenders compute the same accelerations.
    for name, diff in model["checks"].items():
        assert diff < 1e-9, name

    plant = data["plant"]
    for key in ("wall_s", "sim_over_wall", "us_per_substep"):
        assert {"median", "p99"} <= set(plant[key])
    assert plant["substeps_per_run"] == round(plant["sim_seconds"] / plant["substep_s"])
    assert "codegen" in data and "skipped" in data["codegen"]
    checks = plant["contact_checks"]  # the hybrid plant replaying the nominal, ideal / strict
    for mode in ("ideal", "strict"):
        assert checks[mode]["sim_over_wall"]["median"] > 0
    assert "sim_over_wall" in plant["mujoco"] or "skipped" in plant["mujoco"]

    table = capsys.readouterr().out
    assert "forward_dynamics" in table and "simulated / wall" in table


def test_bench_prediction_quick(tmp_path, capsys):
    out = tmp_path / "results.json"
    assert bench.main(["--quick", "--sections", "prediction", "--out", str(out)]) == 0
    pr = json.loads(out.read_text())["prediction"]
    default, one = pr["variants"]["rk4x2_external_auto"], pr["variants"]["rk4x1_external_auto"]
    assert default["options"] == {} and default["vs_default"]["max_abs_dU_nm"] == 0.0
    assert {"median", "p99"} <= set(default["resjac_us"]) and default["solve_us"]["median"] > 0
    # one RK4 sub-step integrates less accurately than two (the same plan, the same plant)
    assert one["max_dtheta_vs_model_rad"] > default["max_dtheta_vs_model_rad"] > 0
    assert "prediction: cost against accuracy" in capsys.readouterr().out


def test_readme_table_from_the_results(tmp_path, capsys):
    out = tmp_path / "results.json"
    out.write_text(json.dumps({"controller": {
        "default": {"scenario": "nominal", "t_max_s": None, "solver_failures": 0, "solves": 9,
                    "fell": False, "distance_m": 1.2, "control_step_ms": {"median": 0.9,
                                                                          "p99": 2.0},
                    "walk_wall_s": 1.5},
        "ratios": {"realtime_factor_default_median": 22.2}, "nlp_cold_build_s": 17.0}}))
    assert bench.main(["--readme-table", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert ("| control step, default (C Gauss–Newton, series) (`nominal`: 0 of 9 solves failed; "
            "walks 1.20 m) | 0.9 ms | 2 ms | 22× real time |") in table
    assert "cold build (six problems) | 17.0 s" in table


def test_bench_rejects_unknown_section(tmp_path, capsys):
    try:
        bench.main(["--sections", "nope", "--out", str(tmp_path / "r.json")])
    except SystemExit as exc:
        assert exc.code == 2
    else:
        raise AssertionError("an unknown section must be refused")


def test_pre_issue_baseline_names_a_missing_commit(tmp_path):
    # a commit git does not know: the error says which and what to do, nothing is timed
    out = bench.bench_pre_issue("0" * 40)
    assert out["commit"] == "0" * 40 and "control_step_ms" not in out
    assert "git archive 000000000000 failed" in out["error"] and "history" in out["error"]
    # a folder that is no repository at all
    out = bench.bench_pre_issue(bench.PRE_ISSUE14_COMMIT, repo=tmp_path)
    assert "failed" in out["error"]


def test_strict_speed_line_is_judged_against_the_version_before_issue_14(tmp_path, capsys):
    step = {"median": 1.2, "p99": 3.0}
    run = {"t_max_s": None, "solver_failures": 0, "solves": 9, "fell": False,
           "distance_m": 1.19, "nmpc_ms": {}, "control_step_ms": step}
    results = {"controller": {
        "default": {**run, "scenario": "nominal", "control_step_ms": {"median": 0.9,
                                                                     "p99": 2.0}},
        "capture": {**run, "scenario": "nominal-capture"},
        "pre_issue14": {"commit": bench.PRE_ISSUE14_COMMIT, "solver_failures": 0,
                        "solves": 795, "fell": False, "distance_m": 1.1993,
                        "control_step_ms": {"median": 1.0, "p99": 2.5}},
        "ratios": {"capture_over_default_step_median": 1.2 / 0.9,
                   "capture_over_pre_issue14_step_median": 1.2,
                   "default_over_pre_issue14_step_median": 0.9,
                   "realtime_factor_default_median": 22.2},
        "meets": {"capture_over_pre_issue14_step_median": True,
                  "controller_step_median_ms": True, "controller_step_p99_ms": True}}}
    out = tmp_path / "results.json"
    out.write_text(json.dumps(results))
    assert bench.main(["--readme-table", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "1.33× the default; 1.20× the version before issue 14 (≤ 1.3×)" in table
    assert ("| control step, the version before issue 14 (`c6f3b78`, rebuilt from git; "
            "`nominal`: 0 of 795 solves failed; walks 1.20 m) | 1 ms | 2.5 ms | 1.11× the "
            "default |") in table
    printed = bench.format_table(results)
    assert "1.33x the default; 1.20x before issue 14, <= 1.3" in printed
    assert "before issue 14 (c6f3b78, nominal): control step" in printed
