"""The CPython extension ``_biped_ext`` (codegen/extension.py): the same numbers as the ctypes
path, the same input checks (NaN/inf and shapes name the argument), batches and other argument
types through ctypes, and ctypes alone when the extension is missing."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import biped_codegen.compiled
from biped_codegen import default_params
from biped_codegen.bench import random_states
from biped_codegen.manifest import LIBRARY_NAME, MANIFEST_NAME

P = default_params().vector()


@pytest.fixture(scope="module")
def ext(model):
    if model.extension is None:
        pytest.skip("the extension is not built (no Python headers?)")
    return model.extension


def _args(spec, rng):
    return [rng.normal(size=rows) if name != "p" else P.copy() for name, rows, _ in spec["in"]]


def test_every_wrapped_function_equals_the_ctypes_path(model, ext):
    rng = np.random.default_rng(3)
    wrapped = [n for n, f in model.functions.items() if f.ext is not None]
    assert "forward_dynamics" in wrapped and len(wrapped) >= 15
    for name in wrapped:
        f = model.functions[name]
        spec = model.manifest["functions"][name]
        for _ in range(20):
            args = _args(spec, rng)
            if name in ("ssp_step", "dsp_step"):
                args[-1] = np.array([1e-4])
            fast = f.ext(*args)
            f.ext, slow = None, None
            try:
                slow = f(*args)
            finally:
                f.ext = getattr(ext, name)
            assert len(fast) == len(slow)
            for a, b in zip(fast, slow, strict=True):
                assert a.shape == b.shape, name
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * (1 + np.abs(b).max()))
                assert np.array_equal(a, b), name  # the same C on the same inputs


def test_forward_dynamics_fast_path_and_batches(model, ext):
    th, dth, u = random_states(50, seed=4)
    batch = model.forward_dynamics(th, dth, u, P)  # ctypes, looped in C
    single = np.array([model.forward_dynamics(th[i], dth[i], u[i], P) for i in range(50)])
    assert np.array_equal(single, batch)
    # lists, Params and non-contiguous views take the ctypes path, same numbers
    params = default_params()
    assert np.array_equal(model.forward_dynamics(list(th[0]), dth[0], u[0], params), batch[0])
    wide = np.zeros((5, 2))
    wide[:, 0] = th[0]
    assert np.array_equal(model.forward_dynamics(wide[:, 0], dth[0], u[0], P), batch[0])


@pytest.mark.parametrize("arg", [0, 1, 2, 3])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_inputs_name_the_argument(model, ext, arg, bad):
    th, dth, u = random_states(1, seed=5)
    args = [th[0], dth[0], u[0], P.copy()]
    args[arg] = args[arg].copy()
    args[arg][1] = bad
    name = ("theta", "dtheta", "u", "p")[arg]
    with pytest.raises(ValueError, match=f"argument '{name}' contains NaN or infinity"):
        model.forward_dynamics(*args)
    with pytest.raises(ValueError, match=f"'{name}'"):
        model.fn("forward_dynamics")(*args)


def test_wrong_shapes_name_the_argument(model, ext):
    th, dth, u = random_states(1, seed=6)
    with pytest.raises(ValueError, match="'dtheta' must have shape"):
        model.forward_dynamics(th[0], dth[0][:4], u[0], P)
    with pytest.raises(ValueError, match="'p' must have shape"):
        model.forward_dynamics(th[0], dth[0], u[0], P[:5])
    with pytest.raises(TypeError, match="expected 4 arguments"):
        model.fn("forward_dynamics")(th[0], dth[0], u[0])
    assert ext.forward_dynamics(th[0], dth[0]) is None  # the ctypes path raises


def test_the_check_switch(ext):
    th, dth, u = random_states(1, seed=7)
    bad = th[0].copy()
    bad[0] = np.nan
    assert ext.set_check(False) is True
    try:
        out = ext.forward_dynamics(bad, dth[0], u[0], P)[0]
        assert np.isnan(out).any()
    finally:
        assert ext.set_check(True) is False


def test_without_the_extension_ctypes_serves(model, tmp_path):
    dst = tmp_path / "generated"
    dst.mkdir()
    for name in (MANIFEST_NAME, LIBRARY_NAME, "runtime.c"):
        shutil.copy2(model.folder / name, dst / name)
    other = biped_codegen.compiled.load_model(dst)
    assert other.extension is None
    th, dth, u = random_states(3, seed=8)
    assert np.array_equal(other.forward_dynamics(th[0], dth[0], u[0], P),
                          model.forward_dynamics(th[0], dth[0], u[0], P))
    with pytest.raises(ValueError, match="'u' contains NaN"):
        other.forward_dynamics(th[0], dth[0], np.full(5, np.nan), P)
