"""The README's promises: the quick-start commands are ``make sim`` and ``make test``, both
Makefile targets exist and CI runs ``make test``; the Public API examples run as printed (in a
subprocess, with the venv's Python); the command-line examples name real subcommands."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _section(heading: str) -> str:
    """The text of the ``## heading...`` section (up to the next ``## `` heading)."""
    text = README.read_text()
    match = re.search(rf"^## {re.escape(heading)}.*?$(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert match, f"README.md has no '## {heading}' section"
    return match.group(1)


def _blocks(section: str, lang: str) -> list[str]:
    """The fenced code blocks of language ``lang`` in ``section``, in order."""
    return [m.group(1) for m in re.finditer(rf"^```{lang}[ \t]*\n(.*?)^```", section,
                                            re.M | re.S)]


def _commands(block: str) -> list[str]:
    """Shell lines without comments and blank lines."""
    lines = (line.split("#", 1)[0].strip() for line in block.splitlines())
    return [line for line in lines if line]


def _makefile_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return {m.group(1) for m in re.finditer(r"^([A-Za-z0-9_.-]+)\s*:(?!=)", text, re.M)}


def _python() -> str:
    """The venv's Python (the one running the tests when they run through make)."""
    venv = ROOT / ".venv" / "bin" / "python"
    return str(venv) if venv.exists() else sys.executable


def _run(code: str, cwd: Path, timeout: float) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([_python(), "-c", code], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)
    return proc, time.perf_counter() - t0


def test_quick_start_is_make_sim_and_make_test():
    blocks = _blocks(_section("Quick start"), "sh")
    assert blocks, "no ```sh block under '## Quick start'"
    assert _commands(blocks[0]) == ["make sim", "make test"]
    targets = _makefile_targets()
    assert {"sim", "test"} <= targets, f"Makefile targets: {sorted(targets)}"
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in _commands(ci), ".ci/run does not call `make test`"


def test_readme_command_line_examples_name_real_subcommands():
    from biped_codegen import cli

    parser = cli._parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    known = set(sub.choices)
    blocks = _blocks(_section("Command line"), "sh")
    assert blocks, "no ```sh block under '## Command line'"
    for line in _commands(blocks[0]):
        words = line.split()
        assert words[0] == "biped" and words[1] in known, line


@pytest.fixture(scope="module")
def api_blocks() -> list[str]:
    blocks = _blocks(_section("Public API"), "python")
    assert len(blocks) >= 2, "the Public API section should have two ```python blocks"
    return blocks


def test_public_api_first_example_runs(api_blocks, tmp_path):
    code = api_blocks[0] + textwrap.dedent("""
        assert ddtheta.shape == (5,) and ddtheta_dsp.shape == (5,) and lam.shape == (2,)
        assert np.allclose(swapped.theta[2], theta[2])  # the torso keeps its label
        print("ok", float(com[0]), float(com[1]))
    """)
    proc, wall = _run(code, tmp_path, timeout=60)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("ok"), proc.stdout
    assert wall < 20.0, f"the first Public API example took {wall:.1f} s"


def test_public_api_plant_and_controller_example_runs(api_blocks, tmp_path):
    # The second block continues the first (it uses p, start_pose and np from it).
    code = api_blocks[0] + "\n" + api_blocks[1] + textwrap.dedent("""
        print("ok", len(plant.log))
    """)
    proc, wall = _run(code, tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[:1] == ["ok"], proc.stdout
    assert int(proc.stdout.split()[1]) >= 100
    for name in ("log.npz", "log.csv"):
        assert (tmp_path / "out" / name).is_file(), name
    assert wall < 60.0, f"the plant and controller example took {wall:.1f} s"


def test_the_benchmark_tables_are_generated_from_bench_results():
    """The README's benchmark block is exactly `python -m biped_codegen.bench --readme-table`
    of the committed bench/results.json, so the two cannot disagree."""
    import json

    from biped_codegen.bench import readme_table

    text = README.read_text()
    match = re.search(r"^<!-- bench-table:.*?-->\n(.*?)\n<!-- /bench-table -->", text,
                      re.M | re.S)
    assert match, "README.md has no bench-table block"
    results = json.loads((ROOT / "bench" / "results.json").read_text())
    assert match.group(1) == readme_table(results)
