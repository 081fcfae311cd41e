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
    for name in ("ours", "lambdify", "casadi_external"):
        assert {"median", "p99"} <= set(model["single"][name])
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

    table = capsys.readouterr().out
    assert "forward_dynamics" in table and "simulated / wall" in table


def test_bench_rejects_unknown_section(tmp_path, capsys):
    try:
        bench.main(["--sections", "nope", "--out", str(tmp_path / "r.json")])
    except SystemExit as exc:
        assert exc.code == 2
    else:
        raise AssertionError("an unknown section must be refused")
