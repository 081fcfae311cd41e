"""Staleness of the NMPCs' compiled-C cache (``control/jit.py``): a cached library is reused
only for the same function text, the same ``runtime.c`` and the same generated library (its
manifest sha256, which the loader checks against the library's bytes); any change builds a
new one. Run on a tiny CasADi function and a temporary copy of the model folder."""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import pytest

from biped_codegen.compiled import load_model
from biped_codegen.control import jit


@pytest.fixture
def model_copy(tmp_path):
    """A stand-in model over a temporary copy of runtime.c and the library."""
    real = load_model()
    shutil.copy(real.folder / "runtime.c", tmp_path / "runtime.c")
    lib = tmp_path / real.library_path.name
    shutil.copy(real.library_path, lib)
    return SimpleNamespace(folder=tmp_path, library_path=lib,
                           manifest={"library_sha256": real.manifest["library_sha256"]})


@pytest.fixture
def compiles(monkeypatch):
    """Counts the compiler runs of jit._build."""
    calls = []
    run = jit.subprocess.run

    def counting(cmd, *args, **kwargs):
        calls.append(cmd)
        return run(cmd, *args, **kwargs)

    monkeypatch.setattr(jit.subprocess, "run", counting)
    return calls


def tiny(factor: float = 2.0) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("tiny", [x], [factor * x], ["x"], ["y"])


def test_a_cached_library_is_reused_for_the_same_inputs(model_copy, compiles):
    first = jit._build(model_copy, "grp", [tiny()])
    assert first.is_file() and first.parent == model_copy.folder / "nlp" and len(compiles) == 1
    assert jit._build(model_copy, "grp", [tiny()]) == first and len(compiles) == 1
    # ... and it is the function: loads and evaluates.
    (fn,) = jit.compile_all(model_copy, {"grp": [tiny()]}).values()
    assert len(compiles) == 1
    assert [float(v) for v in fn([1.0, -3.0])[0]] == [2.0, -6.0]


@pytest.mark.parametrize("change", ["function", "runtime.c", "library sha", "compiler",
                                    "flags"])
def test_the_cache_key_changes_with_each_input(model_copy, compiles, change, monkeypatch):
    first = jit._build(model_copy, "grp", [tiny()])
    fns = [tiny()]
    if change == "compiler":
        monkeypatch.setenv("CC", shutil.which("gcc") or "gcc")  # another name, same compiler
    elif change == "flags":
        monkeypatch.setattr(jit, "CFLAGS", ("-O0", "-fPIC", "-shared"))
    elif change == "function":
        fns = [tiny(3.0)]
    elif change == "runtime.c":
        path = Path(model_copy.folder) / "runtime.c"
        path.write_text(path.read_text() + "\n/* changed */\n")
    else:
        model_copy.manifest["library_sha256"] = "0" * 64  # a rebuilt library
    second = jit._build(model_copy, "grp", fns)
    assert second != first and second.is_file() and len(compiles) == 2
    assert first.is_file()  # the old entry stays (another checkout may still use it)


def test_restoring_the_inputs_finds_the_old_entry(model_copy, compiles):
    first = jit._build(model_copy, "grp", [tiny()])
    sha = model_copy.manifest["library_sha256"]
    model_copy.manifest["library_sha256"] = "f" * 64
    jit._build(model_copy, "grp", [tiny()])
    model_copy.manifest["library_sha256"] = sha
    assert jit._build(model_copy, "grp", [tiny()]) == first and len(compiles) == 2


def mx_tiny(factor: float = 2.0) -> ca.Function:
    x = ca.MX.sym("x", 2)
    return ca.Function("tiny", [x], [factor * ca.sin(x)], ["x"], ["y"])


def test_an_expanded_group_is_found_without_expanding_or_generating_c(model_copy, compiles,
                                                                      monkeypatch):
    """The key is computed from the functions as serialized, so a cached library of the
    inlined prediction costs no expansion (seconds for the NMPCs) and no C generation."""
    first = jit._build(model_copy, "grp", [mx_tiny()], expand=True)
    assert len(compiles) == 1
    assert jit._build(model_copy, "grp", [mx_tiny()], expand=False) != first  # not the same C
    assert len(compiles) == 2

    def refuse(*args, **kwargs):
        raise AssertionError("expanded or generated although cached")

    monkeypatch.setattr(ca.Function, "expand", refuse)
    monkeypatch.setattr(ca.CodeGenerator, "dump", refuse)
    assert jit._build(model_copy, "grp", [mx_tiny()], expand=True) == first
    assert len(compiles) == 2
    (fn,) = jit.compile_all(model_copy, {"grp": [mx_tiny()]}).values()  # not expanded: new
    assert len(compiles) == 2  # ... but that is the second entry, already built
    assert fn([0.5, -1.0])[0][0] == pytest.approx(2.0 * math.sin(0.5))


def test_each_group_is_compiled_with_its_flags(model_copy, compiles):
    """Functions as CasADi graphs get CFLAGS; expanded ones (megabytes of C) CFLAGS_EXPANDED."""
    jit._build(model_copy, "grp", [mx_tiny()])
    jit._build(model_copy, "grp", [mx_tiny()], expand=True)
    assert jit.CFLAGS != jit.CFLAGS_EXPANDED
    assert [c[1:1 + len(jit.CFLAGS)] for c in compiles] == [list(jit.CFLAGS),
                                                            list(jit.CFLAGS_EXPANDED)]
