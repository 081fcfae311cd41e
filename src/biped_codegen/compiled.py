"""Loader of the generated library and typed numpy wrappers around its functions.

Three paths into the same ``.so``:

* single states: the CPython extension ``_biped_ext`` that codegen emits beside the library
  (codegen/extension.py), about 0.2 us a call, when the arguments are float64 1-D arrays of
  the right lengths; it checks them for NaN/inf like the ctypes path;
* the ctypes path calls the generated C directly, with a preallocated call plan per function
  (one crossing into C per call, batches looped in C): batches, other argument types, and the
  fallback when the extension is missing;
* :meth:`CompiledModel.external` returns a ``casadi.external`` for building NLPs.

The library is refused when it is missing, or when the derivation sources or the parameter
layout differ from the manifest: run ``make codegen``.
"""

from __future__ import annotations

import ctypes
import importlib.util
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from biped_codegen.manifest import (
    MANIFEST_NAME,
    ROOT,
    file_sha256,
    generated_dir,
    hash_sources,
    read_manifest,
)
from biped_codegen.params import N_PARAMS, PARAM_LAYOUT, Params
from biped_codegen.types import POINT_NAMES

_MAX_IN, _MAX_OUT = 8, 4
_c_int_p = ctypes.POINTER(ctypes.c_longlong)
_c_double_p = ctypes.POINTER(ctypes.c_double)


class LibraryError(RuntimeError):
    """The compiled library is missing, stale or unusable; the message says what to run."""


class _Plan(ctypes.Structure):
    _fields_ = [
        ("f", ctypes.c_void_p),
        ("n_in", ctypes.c_int),
        ("n_out", ctypes.c_int),
        ("inp", ctypes.c_void_p * _MAX_IN),
        ("in_size", ctypes.c_longlong * _MAX_IN),
        ("in_stride", ctypes.c_longlong * _MAX_IN),
        ("out", ctypes.c_void_p * _MAX_OUT),
        ("out_stride", ctypes.c_longlong * _MAX_OUT),
        ("iw", ctypes.c_void_p),
        ("w", ctypes.c_void_p),
        ("arg", ctypes.c_void_p),
        ("res", ctypes.c_void_p),
    ]


#: Batch layouts whose buffers a CFunction keeps (the plant uses a handful of sizes).
_MAX_PLANS = 64


def _ptr(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


@dataclass(frozen=True)
class _Port:
    name: str
    rows: int
    cols: int

    @property
    def size(self) -> int:
        return self.rows * self.cols

    @property
    def shape(self) -> tuple[int, ...]:
        """numpy shape of one element: vectors are 1-D, matrices (rows, cols)."""
        return (self.rows,) if self.cols == 1 else (self.rows, self.cols)


class CFunction:
    """One generated function, callable on numpy arrays (single state or a leading batch axis).

    Inputs are checked for shape and finiteness (``ValueError`` naming the argument). Matrices
    are stored column-major by CasADi and returned in numpy's (rows, cols) orientation.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, spec: dict) -> None:
        self.name = name
        self.inputs = tuple(_Port(*s) for s in spec["in"])
        self.outputs = tuple(_Port(*s) for s in spec["out"])
        if len(self.inputs) > _MAX_IN or len(self.outputs) > _MAX_OUT:
            raise LibraryError(f"{name}: too many inputs/outputs for the runtime plan")
        try:
            self._fptr = ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
            work = getattr(lib, name + "_work")
        except AttributeError:
            raise LibraryError(
                f"generated library has no function {name!r}: run `make codegen`"
            ) from None
        work.restype = ctypes.c_int
        sz = [ctypes.c_longlong() for _ in range(4)]
        work(*[ctypes.byref(s) for s in sz])
        sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sz)
        # Work arrays owned by this object, shared by all calls (not thread-safe).
        self._iw = np.zeros(sz_iw, dtype=np.int64)
        self._w = np.zeros(sz_w)
        self._arg = np.zeros(sz_arg, dtype=np.uint64)
        self._res = np.zeros(sz_res, dtype=np.uint64)
        # Single-call buffers and their plan.
        self._in1 = [np.zeros(p.size) for p in self.inputs]
        self._out1 = [np.zeros(p.size) for p in self.outputs]
        self._plan1 = self._make_plan(self._in1, [0] * len(self.inputs), self._out1,
                                      [0] * len(self.outputs))
        self._plan1_ref = ctypes.byref(self._plan1)
        self._shapes = tuple(p.shape for p in self.inputs)
        self._vectors_only = all(p.cols == 1 for p in self.inputs)
        self._vector_out = all(p.cols == 1 for p in self.outputs)
        self._run = lib.biped_run
        self._run.restype = ctypes.c_longlong
        self._run.argtypes = [ctypes.c_void_p, ctypes.c_longlong, ctypes.c_int]
        #: The extension's wrapper (single states, checked), or None.
        self.ext: Any = None
        #: Batch buffers and plans by (batch size, input strides), see :meth:`_batch`.
        self._plans: dict[tuple, tuple] = {}

    def _make_plan(self, ins, in_strides, outs, out_strides) -> _Plan:
        plan = _Plan()
        plan.f = self._fptr
        plan.n_in = len(ins)
        plan.n_out = len(outs)
        for i, (a, s) in enumerate(zip(ins, in_strides, strict=True)):
            plan.inp[i] = _ptr(a)
            plan.in_size[i] = self.inputs[i].size
            plan.in_stride[i] = s
        for i, (a, s) in enumerate(zip(outs, out_strides, strict=True)):
            plan.out[i] = _ptr(a)
            plan.out_stride[i] = s
        plan.iw = _ptr(self._iw)
        plan.w = _ptr(self._w)
        plan.arg = _ptr(self._arg)
        plan.res = _ptr(self._res)
        return plan

    def _raise_for(self, rc: int) -> None:
        if rc < 0:
            port = self.inputs[-rc - 1]
            raise ValueError(f"{self.name}: argument {port.name!r} contains NaN or infinity")
        raise FloatingPointError(f"{self.name}: evaluation failed at batch element {rc - 1}")

    def _shape_out(self, port: _Port, flat: np.ndarray, batch: int | None) -> np.ndarray:
        if port.cols == 1:
            return flat.reshape((port.rows,) if batch is None else (batch, port.rows))
        if batch is None:
            return flat.reshape(port.cols, port.rows).T
        return flat.reshape(batch, port.cols, port.rows).transpose(0, 2, 1)

    def __call__(self, *args: Any, check: bool = True) -> tuple[np.ndarray, ...]:
        """Evaluate; each argument has the port's shape, or a leading batch axis N."""
        if len(args) != len(self.inputs):
            names = ", ".join(p.name for p in self.inputs)
            raise TypeError(f"{self.name}({names}): expected {len(self.inputs)} arguments")
        ext = self.ext
        if ext is not None and check:  # the extension: float64 1-D arrays of the lengths
            out = ext(*args)
            if out is not None:
                return out
        # Fast path: one state, float64 arrays of the exact shapes (vectors only).
        if self._vectors_only:
            for buf, shape, a in zip(self._in1, self._shapes, args, strict=True):
                if type(a) is not np.ndarray or a.shape != shape:
                    break
                buf[:] = a
            else:
                rc = self._run(self._plan1_ref, 1, check)
                if rc:
                    self._raise_for(rc)
                return self._single_result()
        arrays, batch = self._validate(args)
        if batch is None:
            for buf, a in zip(self._in1, arrays, strict=True):
                buf[:] = a.ravel(order="F")
            rc = self._run(self._plan1_ref, 1, check)
            if rc:
                self._raise_for(rc)
            return self._single_result()
        return self._batch(arrays, batch, check)

    def _single_result(self) -> tuple[np.ndarray, ...]:
        if self._vector_out:
            return tuple(o.copy() for o in self._out1)
        return tuple(
            self._shape_out(p, o.copy(), None)
            for p, o in zip(self.outputs, self._out1, strict=True)
        )

    def _validate(self, args) -> tuple[list[np.ndarray], int | None]:
        arrays = []
        batch: int | None = None
        for port, a in zip(self.inputs, args, strict=True):
            a = np.asarray(a, dtype=float)
            if a.ndim == 0 and port.size == 1:
                a = a.reshape(port.shape)
            if a.shape != port.shape:
                if a.ndim == len(port.shape) + 1 and a.shape[1:] == port.shape:
                    if batch is not None and a.shape[0] != batch:
                        raise ValueError(
                            f"{self.name}: argument {port.name!r} has batch size {a.shape[0]}, "
                            f"others {batch}"
                        )
                    batch = a.shape[0]
                else:
                    raise ValueError(
                        f"{self.name}: argument {port.name!r} must have shape {port.shape} "
                        f"or (N, {', '.join(map(str, port.shape))}), got {a.shape}"
                    )
            arrays.append(a)
        return arrays, batch

    def _batch(self, arrays: list[np.ndarray], n: int, check: bool) -> tuple[np.ndarray, ...]:
        strides = tuple(0 if a.shape == port.shape else port.size
                        for port, a in zip(self.inputs, arrays, strict=True))
        key = (n, strides)
        cached = self._plans.get(key)
        if cached is None:  # buffers and their plan, made once per batch layout
            ins = [np.empty(port.size * (n if st else 1))
                   for port, st in zip(self.inputs, strides, strict=True)]
            outs = [np.empty(n * p.size) for p in self.outputs]
            plan = self._make_plan(ins, list(strides), outs, [p.size for p in self.outputs])
            if len(self._plans) >= _MAX_PLANS:
                self._plans.clear()
            cached = self._plans[key] = (ins, outs, plan, ctypes.byref(plan))
        ins, outs, _plan, ref = cached
        for port, a, buf, st in zip(self.inputs, arrays, ins, strides, strict=True):
            if not st:  # shared by the whole batch
                buf[:] = a.ravel(order="F")
            elif port.cols == 1:
                buf.reshape(n, port.rows)[:] = a
            else:
                buf.reshape(n, port.cols, port.rows)[:] = a.transpose(0, 2, 1)
        rc = self._run(ref, n, check)
        if rc:
            self._raise_for(rc)
        return tuple(self._shape_out(p, o.copy(), n)
                     for p, o in zip(self.outputs, outs, strict=True))


def _params_vector(p: Params | Sequence[float] | np.ndarray) -> np.ndarray:
    if isinstance(p, Params):
        return p.vector()
    v = np.asarray(p, dtype=float)
    if v.shape[-1:] != (N_PARAMS,):
        raise ValueError(f"argument 'p' must have shape ({N_PARAMS},) (see PARAM_LAYOUT)")
    return v


def _none(*args: Any) -> None:
    return None


def load_extension(folder: Path, manifest: dict) -> Any:
    """The CPython extension the manifest names (its sha256 checked), or None when it is
    absent, changed or does not load (the ctypes path then serves every call)."""
    info = manifest.get("extension")
    if not info:
        return None
    path = folder / info["file"]
    try:
        if not path.is_file() or file_sha256(path) != info["sha256"]:
            return None
        spec = importlib.util.spec_from_file_location(info["module"], path)
        if spec is None or spec.loader is None:
            return None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (OSError, ImportError):
        return None
    if getattr(module, "SOURCE_HASH", None) != manifest.get("source_hash"):
        return None
    return module


class CompiledModel:
    """The compiled five-link model. Every method takes the parameters ``p`` (a
    :class:`~biped_codegen.params.Params` or its vector) and accepts a leading batch axis."""

    POINT_NAMES = POINT_NAMES  # biped_codegen.types.POINT_NAMES

    def __init__(self, folder: Path, manifest: dict) -> None:
        self.folder = folder
        self.manifest = manifest
        self.library_path = folder / manifest["library"]
        self.n_substeps = int(manifest["n_substeps"])
        self._lib = ctypes.CDLL(str(self.library_path))
        self.functions = {
            name: CFunction(self._lib, name, spec)
            for name, spec in manifest["functions"].items()
            if not spec.get("external_only")
        }
        #: The CPython extension (None: ctypes only).
        self.extension = load_extension(folder, manifest)
        for name, f in self.functions.items():
            f.ext = getattr(self.extension, name, None)
        self._fd_ext = getattr(self.extension, "forward_dynamics", _none)
        self._saved: dict[str, Any] = {}  # casadi_function's cache

    def fn(self, name: str) -> CFunction:
        """The raw wrapper of a generated function (inputs in the manifest's order)."""
        try:
            return self.functions[name]
        except KeyError:
            have = ", ".join(sorted(self.functions))
            raise KeyError(f"no generated function {name!r}; have {have}") from None

    def external(self, name: str) -> Any:
        """``casadi.external`` of a generated function, for symbolic use in NLPs."""
        import casadi

        return casadi.external(name, str(self.library_path))

    def casadi_function(self, name: str) -> Any:
        """The CasADi (SX) function codegen saved beside the library (``Function.save``), for
        inlining in an NLP's expression graph; loaded once per model, checked against the
        manifest's sha256. Raises :class:`LibraryError` when not saved (run `make codegen`)."""
        import casadi

        if name in self._saved:
            return self._saved[name]
        entry = (self.manifest.get("casadi_functions") or {}).get(name)
        if entry is None:
            raise LibraryError(f"no saved CasADi function {name!r} in the manifest: run "
                               "`make codegen`")
        path = self.folder / entry["file"]
        if not path.is_file() or file_sha256(path) != entry["sha256"]:
            raise LibraryError(f"{path} is missing or does not match its manifest: run "
                               "`make codegen`")
        f = casadi.Function.load(str(path))
        self._saved[name] = f
        return f

    # -- the public model API (SI units, radians) -------------------------------------------
    def D(self, theta, p) -> np.ndarray:  # noqa: N802 - the paper's name
        """Inertia matrix D(theta), (5, 5), kg m^2."""
        return self.functions["D"](theta, _params_vector(p))[0]

    def H(self, theta, dtheta, p) -> np.ndarray:  # noqa: N802
        """Coriolis/centrifugal matrix H(theta, dtheta), (5, 5); H @ dtheta in N m."""
        return self.functions["H"](theta, dtheta, _params_vector(p))[0]

    def G(self, theta, p) -> np.ndarray:  # noqa: N802
        """Gravity term G(theta), (5,), N m."""
        return self.functions["G"](theta, _params_vector(p))[0]

    def bias(self, theta, dtheta, p) -> np.ndarray:
        """H(theta, dtheta) dtheta + G(theta), (5,), N m."""
        return self.functions["bias"](theta, dtheta, _params_vector(p))[0]

    def forward_dynamics(self, theta, dtheta, u, p) -> np.ndarray:
        """SSP accelerations (eq. 1) under actuator torques u (N m): theta'' (5,), rad/s^2."""
        out = self._fd_ext(theta, dtheta, u, p)  # one state of float64 arrays: ~0.2 us
        if out is not None:
            return out[0]
        return self.functions["forward_dynamics"](theta, dtheta, u, _params_vector(p))[0]

    def dsp_dynamics(self, theta, dtheta, u, p) -> tuple[np.ndarray, np.ndarray]:
        """DSP (eq. 3) with the swing tip held where it is: (theta'' (5,), lambda (2,) N),
        lambda the ground force on the constrained (rear) foot."""
        return self.functions["dsp_dynamics"](theta, dtheta, u, _params_vector(p))

    def impact(self, theta, dtheta_minus, p) -> np.ndarray:
        """Post-impact velocities of eq. 5 (before relabelling), (5,), rad/s."""
        return self.functions["impact"](theta, dtheta_minus, _params_vector(p))[0]

    def impact_impulse(self, theta, dtheta_minus, p) -> tuple[np.ndarray, np.ndarray]:
        """(theta'+ (5,), impulse Lambda (2,) N s) with D (theta'+ - theta'-) = J^T Lambda."""
        return self.functions["impact"](theta, dtheta_minus, _params_vector(p))

    def points(self, theta, p) -> dict[str, np.ndarray]:
        """Positions relative to the base foot, m: ankle, knee1, hip, torso_top, knee2,
        swing_tip, com, each (2,) (or (N, 2))."""
        pts = self.functions["points"](theta, _params_vector(p))[0]
        return {name: pts[..., :, i] for i, name in enumerate(self.POINT_NAMES)}

    def points_array(self, theta, p) -> np.ndarray:
        """The same points as an array (2, 7) (or (N, 2, 7)), columns in POINT_NAMES order."""
        return self.functions["points"](theta, _params_vector(p))[0]

    def com_velocity(self, theta, dtheta, p) -> np.ndarray:
        """Whole-body CoM velocity, (2,), m/s."""
        return self.functions["com_velocity"](theta, dtheta, _params_vector(p))[0]

    def tip_jacobian(self, theta, p) -> np.ndarray:
        """Swing-tip Jacobian J = d tip / d theta, (2, 5), m/rad."""
        return self.functions["tip_jacobian"](theta, _params_vector(p))[0]

    def tip_bias(self, theta, dtheta, p) -> np.ndarray:
        """Jdot dtheta of the swing tip, (2,), m/s^2."""
        return self.functions["tip_bias"](theta, dtheta, _params_vector(p))[0]

    def base_reaction(self, theta, dtheta, ddtheta, p, lam=None) -> np.ndarray:
        """Ground force on the base foot, (2,), N, from the whole-body CoM acceleration;
        ``lam`` is the force at the other foot in DSP (zero in SSP)."""
        theta = np.asarray(theta, dtype=float)
        if lam is None:
            lam = np.zeros(theta.shape[:-1] + (2,))
        return self.functions["base_reaction"](theta, dtheta, ddtheta, lam, _params_vector(p))[0]

    def energy(self, theta, dtheta, p) -> tuple[Any, Any]:
        """(kinetic, potential) energy, J (floats, or (N,) arrays for a batch)."""
        k, v = self.functions["energy"](theta, dtheta, _params_vector(p))
        if k.ndim == 1 and k.shape == (1,):
            return float(k[0]), float(v[0])
        return k[..., 0], v[..., 0]


def _check(folder: Path) -> dict:
    manifest = read_manifest(folder)
    if manifest is None:
        raise LibraryError(
            f"no generated model in {folder} ({MANIFEST_NAME} missing): run `make codegen`"
        )
    lib = folder / manifest.get("library", "")
    if not lib.is_file():
        raise LibraryError(f"compiled library {lib} is missing: run `make codegen`")
    if file_sha256(lib) != manifest.get("library_sha256"):
        raise LibraryError(f"{lib} does not match its manifest: run `make codegen`")
    if tuple(manifest.get("param_layout", ())) != PARAM_LAYOUT:
        raise LibraryError(
            "the library's parameter layout differs from biped_codegen.params.PARAM_LAYOUT: "
            "run `make codegen`"
        )
    sources = manifest.get("sources", [])
    try:
        current = hash_sources(ROOT, sources)
    except FileNotFoundError as exc:
        raise LibraryError(
            f"derivation source missing ({exc.filename}): run `make codegen`"
        ) from None
    if current != manifest.get("source_hash"):
        raise LibraryError(
            "the compiled library is stale (the derivation sources changed since it was "
            "built): run `make codegen`"
        )
    return manifest


@cache
def _load(folder: str) -> CompiledModel:
    path = Path(folder)
    return CompiledModel(path, _check(path))


def load_model(folder: str | Path | None = None) -> CompiledModel:
    """Load (once per process) and check the compiled model; raises :class:`LibraryError`
    saying ``make codegen`` when it is missing or stale."""
    return _load(str(Path(folder or generated_dir()).resolve()))
