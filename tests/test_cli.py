"""The ``biped`` command line: help, scenario listing, bad configs (exit 2, key named), a
short TOML-override run writing its files, compare, bench forwarding, library errors, the
paper's figures (on short runs) and compare on their run folders."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from biped_codegen import cli
from biped_codegen.compiled import LibraryError


def test_help_lists_the_subcommands(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for word in ("simulate", "scenarios", "bench", "compare", "figures", "push-sweep",
                 "family", "montecarlo", "--scheduler", "BIPED_SCHEDULER"):
        assert word in out


@pytest.mark.parametrize("command", ["simulate", "compare", "scenarios", "figures"])
def test_subcommand_help_explains_every_option(command, capsys):
    assert cli.main([command, "--help"]) == 0
    out = capsys.readouterr().out
    if command == "simulate":
        for opt in ("--scenario", "--config", "--out", "--no-plots", "--animate",
                    "--no-animate", "--quiet"):
            assert opt in out
        assert out.count("--out DIR") >= 1 and "results/<scenario name>" in out
    if command == "compare":
        assert "--out FILE.png" in out and "DIR" in out
    if command == "figures":
        assert "--out DIR" in out and "results/paper" in out and "--quiet" in out


def test_console_script_help_in_a_subprocess():
    script = Path(sys.executable).parent / "biped"
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "biped_codegen.cli"]
    proc = subprocess.run([*cmd, "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "simulate" in proc.stdout and "bench" in proc.stdout


def test_scenarios_lists_nominal_with_description(capsys):
    assert cli.main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    nominal = [ln for ln in lines if ln.split()[0] == "nominal"]
    assert nominal and "walk" in nominal[0]


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('base = "nominal"\nt_max = 0.5\nbogus_key = 3\n', "bogus_key"),
        ("[controller]\nw_stanse_speed = 5.0\n", "w_stanse_speed"),
        ("[params]\nmass = [-5.93, 10.9, 48.0, 10.9, 5.93]\n", "mass"),
    ],
)
def test_bad_config_exits_2_naming_the_key(text, key, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    rc = cli.main(["simulate", "--config", str(bad), "--out", str(tmp_path / "out"),
                   "--quiet"])
    assert rc == 2
    assert key in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_unknown_scenario_and_bad_usage_exit_2(capsys):
    assert cli.main(["simulate", "--scenario", "no-such-scenario"]) == 2
    assert "no-such-scenario" in capsys.readouterr().err
    assert cli.main(["simulate"]) == 2  # neither --scenario nor --config
    assert cli.main(["simulate", "--scenario", "nominal", "--config", "x.toml"]) == 2
    assert cli.main([]) == 2


def test_library_error_exits_1_with_its_message(monkeypatch, tmp_path, capsys):
    import biped_codegen.scenarios as scenarios

    def broken(*args, **kwargs):
        raise LibraryError("compiled library is missing: run `make codegen`")

    monkeypatch.setattr(scenarios, "run_scenario", broken)
    rc = cli.main(["simulate", "--scenario", "nominal", "--out", str(tmp_path / "o")])
    assert rc == 1
    assert "make codegen" in capsys.readouterr().err


@pytest.fixture(scope="module")
def override_run(tmp_path_factory):
    """One short run of a TOML override file through the CLI (default output folder)."""
    work = tmp_path_factory.mktemp("cli")
    cfg = work / "short_walk.toml"
    # a plant override (not a controller one: the controller's keys are being regrouped)
    cfg.write_text('base = "nominal"\nt_max = 0.5\n\n[plant]\nsubsteps = 48\n')
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    try:
        rc = cli.main(["simulate", "--config", str(cfg)])
    finally:
        mp.undo()
    return rc, work, work / "results" / "short_walk"


def test_toml_override_run_writes_the_result(override_run):
    rc, _, folder = override_run
    assert rc == 0
    for name in ("summary.json", "log.npz", "log.csv", "scenario.json", "animation.gif",
                 "com.png", "hip_swing.png", "torques.png", "disturbance.png", "torso.png"):
        assert (folder / name).is_file() and (folder / name).stat().st_size > 0, name
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["scenario"] == "short_walk"
    assert summary["duration_s"] == pytest.approx(0.5, abs=0.03)
    raw = json.loads((folder / "scenario.json").read_text())
    assert raw["plant"]["substeps"] == 48
    assert raw["t_max"] == 0.5


def test_simulate_prints_table_and_progress(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("t_max = 0.1\n")
    rc = cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "tiny"),
                   "--no-plots", "--no-animate"])
    assert rc == 0
    cap = capsys.readouterr()
    for row in ("distance", "steady speed", "steps", "step lengths", "fell", "torso range",
                "hip height range", "min vertical reaction", "solver failures / solves",
                "control step median / p99", "wall time"):
        assert row in cap.out, row
    assert "solves/s" in cap.err and "steps" in cap.err
    assert not list((tmp_path / "tiny").glob("*.png"))
    assert not (tmp_path / "tiny" / "animation.gif").exists()
    assert (tmp_path / "tiny" / "log.csv").is_file()


def test_compare_overlays_saved_runs(override_run, tmp_path, capsys):
    _, _, folder = override_run
    out = tmp_path / "cmp.png"
    assert cli.main(["compare", str(folder), str(folder), "--out", str(out)]) == 0
    assert out.is_file() and out.read_bytes()[:4] == b"\x89PNG"
    assert cli.main(["compare", str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    assert "summary.json" in capsys.readouterr().err


def test_bench_forwards_its_arguments(capsys):
    assert cli.main(["bench", "--help"]) == 0
    assert "--quick" in capsys.readouterr().out
    assert cli.main(["bench", "--sections", "nope"]) == 2


@pytest.fixture()
def short_scenarios(monkeypatch):
    """``run_scenario(name)`` cut to 0.4 s, for the figures command."""
    import biped_codegen.scenarios as scenarios

    real = scenarios.run_scenario
    calls = []

    def short(name, *args, **kwargs):
        calls.append(name)
        return real({**scenarios.SCENARIOS[name], "name": name, "t_max": 0.4}, *args, **kwargs)

    monkeypatch.setattr(scenarios, "run_scenario", short)
    return calls


def test_figures_writes_the_paper_figures_and_runs(short_scenarios, tmp_path, capsys):
    from biped_codegen.paper_figures import PAPER_FIGURE_FILES, PAPER_SCENARIOS

    out = tmp_path / "paper"
    assert cli.main(["figures", "--out", str(out)]) == 0
    assert short_scenarios == list(PAPER_SCENARIOS)  # each scenario run once
    for name in PAPER_FIGURE_FILES:
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    cap = capsys.readouterr()
    for name in PAPER_SCENARIOS:
        assert (out / name / "summary.json").is_file() and (out / name / "log.npz").is_file()
        assert any(line.split()[:1] == [name] for line in cap.out.splitlines()), name
        assert f"running {name}" in cap.err
    assert "fig04_com_slow_disturbance.png" in cap.out
    # `biped compare` reads the run folders the figures command wrote.
    cmp_png = tmp_path / "cmp.png"
    dirs = [str(out / name) for name in PAPER_SCENARIOS]
    assert cli.main(["compare", *dirs, "--out", str(cmp_png)]) == 0
    assert cmp_png.read_bytes()[:4] == b"\x89PNG"


def test_figures_quiet_and_library_error(monkeypatch, tmp_path, capsys):
    import biped_codegen.scenarios as scenarios

    def broken(*args, **kwargs):
        raise LibraryError("compiled library is stale: run `make codegen`")

    monkeypatch.setattr(scenarios, "run_scenario", broken)
    assert cli.main(["figures", "--out", str(tmp_path / "p"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "make codegen" in err and "running" not in err


def test_simulate_takes_the_plant_and_dotted_overrides(tmp_path, capsys):
    import json

    pytest.importorskip("mujoco")
    out = tmp_path / "mj"
    rc = cli.main(["simulate", "--scenario", "nominal", "--plant", "mujoco", "--set",
                   "t_max=0.1", "--set", "plant.contact_check=strict", "--out", str(out),
                   "--no-plots", "--no-animate", "--quiet"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert (s["plant"], s["contact_check"]) == ("mujoco", "strict")
    assert s["duration_s"] <= 0.1 + 1e-9
    rc = cli.main(["simulate", "--scenario", "nominal", "--set", "plant.contact_check=loose",
                   "--out", str(tmp_path / "bad")])
    assert rc == 2
    assert "plant.contact_check" in capsys.readouterr().err
