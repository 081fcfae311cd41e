"""The loader: refusing missing or stale libraries, and checking the inputs of every call."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from conftest import STANDING

import biped_codegen.compiled
from biped_codegen import LibraryError, default_params
from biped_codegen.manifest import LIBRARY_NAME, MANIFEST_NAME

P = default_params().vector()
ZERO = np.zeros(5)


# -- missing and stale libraries -------------------------------------------------------------------
def _copy_generated(model, tmp_path):
    """The manifest and library of the loaded model, copied to a fresh folder."""
    dst = tmp_path / "generated"
    dst.mkdir()
    for name in (MANIFEST_NAME, LIBRARY_NAME):
        shutil.copy2(model.folder / name, dst / name)
    return dst


def _edit_manifest(folder, **changes):
    path = folder / MANIFEST_NAME
    manifest = json.loads(path.read_text())
    manifest.update(changes)
    path.write_text(json.dumps(manifest))


def test_missing_library(tmp_path, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("BIPED_GENERATED", str(empty))
    with pytest.raises(LibraryError, match="make codegen"):
        biped_codegen.compiled.load_model(empty)
    with pytest.raises(LibraryError, match="make codegen"):
        biped_codegen.compiled.load_model()  # from $BIPED_GENERATED


def test_library_file_missing(model, tmp_path):
    folder = _copy_generated(model, tmp_path)
    (folder / LIBRARY_NAME).unlink()
    with pytest.raises(LibraryError, match="make codegen"):
        biped_codegen.compiled.load_model(folder)


def test_unreadable_manifest(model, tmp_path):
    folder = _copy_generated(model, tmp_path)
    (folder / MANIFEST_NAME).write_text("{ not json")
    with pytest.raises(LibraryError, match="make codegen"):
        biped_codegen.compiled.load_model(folder)


def test_copy_loads(model, tmp_path):
    """The control for the staleness tests: an unedited copy is accepted."""
    folder = _copy_generated(model, tmp_path)
    copy = biped_codegen.compiled.load_model(folder)
    np.testing.assert_array_equal(copy.D(STANDING, P), model.D(STANDING, P))


def test_stale_source_hash(model, tmp_path):
    folder = _copy_generated(model, tmp_path)
    _edit_manifest(folder, source_hash="0" * 64)
    with pytest.raises(LibraryError, match="stale.*make codegen"):
        biped_codegen.compiled.load_model(folder)


def test_library_hash_mismatch(model, tmp_path):
    folder = _copy_generated(model, tmp_path)
    _edit_manifest(folder, library_sha256="0" * 64)
    with pytest.raises(LibraryError, match="make codegen"):
        biped_codegen.compiled.load_model(folder)


def test_parameter_layout_mismatch(model, tmp_path):
    folder = _copy_generated(model, tmp_path)
    layout = json.loads((folder / MANIFEST_NAME).read_text())["param_layout"]
    _edit_manifest(folder, param_layout=layout[::-1])
    with pytest.raises(LibraryError, match="layout.*make codegen"):
        biped_codegen.compiled.load_model(folder)


def test_library_error_is_runtime_error():
    assert issubclass(LibraryError, RuntimeError)


def test_unknown_function(model):
    with pytest.raises(KeyError, match="nope"):
        model.fn("nope")


# -- argument checks -------------------------------------------------------------------------------
BAD_SHAPES = [
    ("D", lambda m: m.D(np.zeros(4), P), "theta"),
    ("D", lambda m: m.D(np.zeros((5, 1)), P), "theta"),
    ("D", lambda m: m.D(np.zeros((2, 3, 5)), P), "theta"),
    ("H", lambda m: m.H(STANDING, np.zeros(6), P), "dtheta"),
    ("G", lambda m: m.G(STANDING, P[:20]), "p"),
    ("bias", lambda m: m.bias(STANDING, [0.0, 0.0], P), "dtheta"),
    ("forward_dynamics", lambda m: m.forward_dynamics(STANDING, ZERO, np.zeros(3), P), "u"),
    ("dsp_dynamics", lambda m: m.dsp_dynamics(STANDING, ZERO, np.zeros((2, 4)), P), "u"),
    ("impact", lambda m: m.impact(STANDING, np.zeros(4), P), "dtheta"),
    ("points", lambda m: m.points(np.zeros(6), P), "theta"),
    ("tip_bias", lambda m: m.tip_bias(STANDING, np.zeros((3, 4)), P), "dtheta"),
    ("base_reaction",
     lambda m: m.base_reaction(STANDING, ZERO, ZERO, P, lam=np.zeros(3)), "lam"),
    ("base_reaction", lambda m: m.base_reaction(STANDING, ZERO, np.zeros(2), P), "ddtheta"),
    ("energy", lambda m: m.energy(STANDING, np.zeros(4), P), "dtheta"),
    # batch sizes that disagree
    ("H", lambda m: m.H(np.zeros((3, 5)), np.zeros((4, 5)), P), "dtheta"),
    # raw functions
    ("ssp_steps", lambda m: m.fn("ssp_steps")(np.zeros(10), ZERO, P, np.array([0, 0, 1.0, 0]),
                                              np.zeros(m.n_substeps)), "hs"),
    ("ssp_step", lambda m: m.fn("ssp_step")(np.zeros(9), ZERO, P, np.array([0, 0, 1.0, 0]),
                                            np.array([1e-3])), "x"),
    ("friction", lambda m: m.fn("friction")(STANDING, ZERO, np.zeros(3)), "fric"),
]


@pytest.mark.parametrize(("fn", "call", "arg"), BAD_SHAPES,
                         ids=[f"{f}-{a}-{i}" for i, (f, _, a) in enumerate(BAD_SHAPES)])
def test_wrong_shape_names_argument(model, fn, call, arg):
    with pytest.raises(ValueError, match=rf"'{arg}'") as info:
        call(model)
    assert "shape" in str(info.value) or "batch size" in str(info.value)


def _nonfinite_calls():
    """(function, argument, call with that argument poisoned) for every input of the API."""
    out = []
    for bad in (math.nan, math.inf, -math.inf):
        def poison(v, bad=bad):
            v = np.array(v, dtype=float)
            v.flat[-1] = bad
            return v

        out += [
            ("D", "theta", lambda m, f=poison: m.D(f(STANDING), P)),
            ("D", "p", lambda m, f=poison: m.D(STANDING, f(P))),
            ("H", "dtheta", lambda m, f=poison: m.H(STANDING, f(ZERO), P)),
            ("G", "theta", lambda m, f=poison: m.G(f(STANDING), P)),
            ("bias", "dtheta", lambda m, f=poison: m.bias(STANDING, f(ZERO), P)),
            ("forward_dynamics", "u",
             lambda m, f=poison: m.forward_dynamics(STANDING, ZERO, f(ZERO), P)),
            ("dsp_dynamics", "dtheta",
             lambda m, f=poison: m.dsp_dynamics(STANDING, f(ZERO), ZERO, P)),
            ("impact", "theta", lambda m, f=poison: m.impact(f(STANDING), ZERO, P)),
            ("points", "theta", lambda m, f=poison: m.points(f(STANDING), P)),
            ("com_velocity", "dtheta", lambda m, f=poison: m.com_velocity(STANDING, f(ZERO), P)),
            ("tip_jacobian", "p", lambda m, f=poison: m.tip_jacobian(STANDING, f(P))),
            ("tip_bias", "dtheta", lambda m, f=poison: m.tip_bias(STANDING, f(ZERO), P)),
            ("base_reaction", "ddtheta",
             lambda m, f=poison: m.base_reaction(STANDING, ZERO, f(ZERO), P)),
            ("base_reaction", "lam",
             lambda m, f=poison: m.base_reaction(STANDING, ZERO, ZERO, P, lam=f(np.zeros(2)))),
            ("energy", "theta", lambda m, f=poison: m.energy(f(STANDING), ZERO, P)),
            # a batch with one bad element, and a list instead of an array
            ("D batch", "theta",
             lambda m, f=poison: m.D(np.vstack([STANDING, f(STANDING), STANDING]), P)),
            ("H list", "theta", lambda m, f=poison: m.H(list(f(STANDING)), ZERO, P)),
            ("ssp_step", "h", lambda m, f=poison: m.fn("ssp_step")(
                np.zeros(10), ZERO, P, np.array([0, 0, 1.0, 0]), f([1e-3]))),
            ("dsp_steps", "contact", lambda m, f=poison: m.fn("dsp_steps")(
                np.zeros(10), ZERO, P, np.array([0, 0, 1.0, 0]), f([0.0, 0.0]), np.zeros(1),
                np.zeros((1, m.n_substeps)))),
        ]
    return out


NONFINITE = _nonfinite_calls()


@pytest.mark.parametrize(("fn", "arg", "call"), NONFINITE,
                         ids=[f"{f}-{a}-{i}" for i, (f, a, _) in enumerate(NONFINITE)])
def test_nonfinite_input_names_argument(model, fn, arg, call):
    with pytest.raises(ValueError, match=rf"'{arg}'.*NaN or infinity"):
        call(model)


def test_wrong_argument_count(model):
    with pytest.raises(TypeError, match="theta"):
        model.fn("D")(STANDING)


def test_batch_shapes(model):
    """Leading batch axis: shapes of every output, shared (unbatched) inputs broadcast."""
    n = 3
    th = np.tile(STANDING, (n, 1))
    dth = np.ones((n, 5))
    assert model.D(th, P).shape == (n, 5, 5)
    assert model.H(th, ZERO, P).shape == (n, 5, 5)
    assert model.G(th, P).shape == (n, 5)
    assert model.bias(th, dth, P).shape == (n, 5)
    assert model.forward_dynamics(th, dth, ZERO, P).shape == (n, 5)
    dd, lam = model.dsp_dynamics(th + 0.1, dth, ZERO, P)
    assert dd.shape == (n, 5) and lam.shape == (n, 2)
    plus, imp = model.impact_impulse(th + 0.1, dth, P)
    assert plus.shape == (n, 5) and imp.shape == (n, 2)
    assert model.points_array(th, P).shape == (n, 2, 7)
    assert all(v.shape == (n, 2) for v in model.points(th, P).values())
    assert model.tip_jacobian(th, P).shape == (n, 2, 5)
    assert model.base_reaction(th, dth, dth, P).shape == (n, 2)
    k, v = model.energy(th, dth, P)
    assert k.shape == v.shape == (n,)
    # a batch of parameter vectors
    ps = np.vstack([P, default_params().perturbed(1.5, 1.5, 1.5).vector(), P])
    np.testing.assert_array_equal(model.D(STANDING, ps)[0], model.D(STANDING, P))
    # single-state outputs
    assert model.D(STANDING, P).shape == (5, 5)
    assert model.points(STANDING, P)["hip"].shape == (2,)
    assert isinstance(model.energy(STANDING, ZERO, P)[0], float)


def test_batched_matrix_input(model):
    """A per-element step-size row (N, 1, N_SUBSTEPS) equals element-by-element calls."""
    steps = model.fn("ssp_steps")
    rng = np.random.default_rng(3)
    n = 4
    x = np.hstack([STANDING + rng.uniform(-0.3, 0.3, (n, 5)), rng.uniform(-1, 1, (n, 5))])
    hs = rng.uniform(0.0, 1e-3, (n, 1, model.n_substeps))
    fric = np.array([0.5, 0.1, 0.1, 0.0])
    X = steps(x, ZERO, P, fric, hs)[0]
    for i in range(n):
        np.testing.assert_array_equal(X[i], steps(x[i], ZERO, P, fric, hs[i])[0])


def test_inputs_not_modified(model):
    th = STANDING + 0.1
    keep = th.copy()
    model.D(th, P)
    model.D(np.vstack([th, th]), P)
    np.testing.assert_array_equal(th, keep)
