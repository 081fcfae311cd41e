"""Physical parameters (Table 1) and constraint limits (Table 2), validated, in SI units.

The generated C functions take every physical quantity at run time as one flat vector ``p``
(layout :data:`PARAM_LAYOUT`), so one compiled library serves the nominal model used by the
controller and observer and a perturbed model used by the plant.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

N_LINKS = 5
LINK_NAMES = ("stance shank", "stance thigh", "torso", "swing thigh", "swing shank")

#: Suffix of the generated functions whose Jacobian (``jac_<name>``, for ``casadi.external``)
#: holds the parameter vector fixed (its block structurally zero): the NMPCs' prediction, where
#: the parameters are data. Shared, like PARAM_LAYOUT, by the symbolic side and the runtime.
FIXED_P_SUFFIX = "_fixed_p"

#: Order of the entries of the parameter vector ``p`` fed to every generated function.
PARAM_LAYOUT: tuple[str, ...] = (
    *(f"l{i}" for i in range(1, 6)),
    *(f"m{i}" for i in range(1, 6)),
    *(f"I{i}" for i in range(1, 6)),
    *(f"d{i}" for i in range(1, 6)),
    "g",
)
N_PARAMS = len(PARAM_LAYOUT)
#: Index of gravity in ``p``.
P_GRAVITY = PARAM_LAYOUT.index("g")

#: The paper's control interval Delta t (s): the plant's default, passed to the controller.
CONTROL_DT = 0.02


def param_index(name: str) -> int:
    """Index of a :data:`PARAM_LAYOUT` entry (e.g. ``"m3"``) in ``p``."""
    try:
        return PARAM_LAYOUT.index(name)
    except ValueError:
        raise ParamsError(f"p: no entry {name!r} (entries: {', '.join(PARAM_LAYOUT)})") from None

_LINK_KEYS = ("length", "mass", "inertia", "com_distance")


class ParamsError(ValueError):
    """A parameter set or parameter file is invalid; the message names the key."""


def _five(key: str, value: Any) -> tuple[float, ...]:
    """Validate a five-element list of finite floats."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ParamsError(f"params.{key}: expected a list of {N_LINKS} numbers, got {value!r}")
    if len(value) != N_LINKS:
        raise ParamsError(f"params.{key}: expected {N_LINKS} values (links 1-5), got {len(value)}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
            raise ParamsError(f"params.{key}[{i}]: expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise ParamsError(f"params.{key}[{i}]: must be finite, got {v}")
        out.append(v)
    return tuple(out)


def read_toml(path: Path, error: type[Exception], what: str) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file raises ``error`` naming the path."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None


@dataclass(frozen=True)
class Params:
    """Physical parameters of the five links (Table 1 of the paper), SI units.

    Link order: 1 stance shank, 2 stance thigh, 3 torso, 4 swing thigh, 5 swing shank.
    ``inertia`` is about each link's own centre of mass (kg m^2); ``com_distance`` (m) is measured
    from the link's lower end: the ankle end of a shank, the knee end of a thigh, the hip end of
    the torso. It may exceed the link length (a displaced CoM), up to twice the length.
    The foot: ``heel`` and ``toe`` (m) are its extents behind and in front of the ankle, which
    lies on the sole. They bound the centre of pressure and the support band (FL = toe); they
    are not part of the vector ``p``.
    """

    length: tuple[float, ...] = (0.41, 0.41, 0.5, 0.41, 0.41)
    mass: tuple[float, ...] = (5.93, 10.9, 48.0, 10.9, 5.93)
    inertia: tuple[float, ...] = (0.69, 1.31, 18.99, 1.31, 0.69)
    com_distance: tuple[float, ...] = (0.258, 0.258, 0.391, 0.258, 0.258)
    gravity: float = 9.81
    heel: float = 0.05
    toe: float = 0.2

    def __post_init__(self) -> None:
        for key in _LINK_KEYS:
            object.__setattr__(self, key, _five(key, getattr(self, key)))
        for key in ("length", "mass", "inertia"):
            for i, v in enumerate(getattr(self, key)):
                if v <= 0.0:
                    raise ParamsError(f"params.{key}[{i}]: must be > 0, got {v}")
        for i, (d, l) in enumerate(zip(self.com_distance, self.length, strict=True)):
            if not 0.0 <= d <= 2.0 * l:
                raise ParamsError(
                    f"params.com_distance[{i}]: must lie in [0, 2*length] = [0, {2 * l}] m, got {d}"
                )
        for key in ("gravity", "heel", "toe"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ParamsError(f"params.{key}: expected a finite number, got {v!r}")
            if v < 0.0 or (v == 0.0 and key != "heel"):
                raise ParamsError(f"params.{key}: must be {'>= 0' if key == 'heel' else '> 0'}"
                                  f", got {v}")
            object.__setattr__(self, key, float(v))

    # -- packing ---------------------------------------------------------------------------
    def vector(self) -> np.ndarray:
        """The flat parameter vector ``p`` in :data:`PARAM_LAYOUT` order, shape (21,)."""
        return np.array(
            [*self.length, *self.mass, *self.inertia, *self.com_distance, self.gravity],
            dtype=float,
        )

    @classmethod
    def from_vector(cls, p: Sequence[float] | np.ndarray, heel: float = 0.05,
                    toe: float = 0.2) -> Params:
        """Inverse of :meth:`vector`, with the foot's extents (m)."""
        p = np.asarray(p, dtype=float)
        if p.shape != (N_PARAMS,):
            raise ParamsError(f"p: expected shape ({N_PARAMS},), got {p.shape}")
        return cls(
            length=tuple(p[0:5]),
            mass=tuple(p[5:10]),
            inertia=tuple(p[10:15]),
            com_distance=tuple(p[15:20]),
            gravity=float(p[P_GRAVITY]),
            heel=heel,
            toe=toe,
        )

    @property
    def total_mass(self) -> float:
        """Total mass (kg)."""
        return float(sum(self.mass))

    def perturbed(
        self, mass_scale: float = 1.0, inertia_scale: float = 1.0, com_scale: float = 1.0
    ) -> Params:
        """A copy with every link's mass, inertia and CoM distance scaled (case 1: 1.5 each)."""
        return replace(
            self,
            mass=tuple(m * mass_scale for m in self.mass),
            inertia=tuple(i * inertia_scale for i in self.inertia),
            com_distance=tuple(d * com_scale for d in self.com_distance),
        )

    # -- TOML ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as stored under ``[params]`` in a TOML file."""
        return {
            "length": list(self.length),
            "mass": list(self.mass),
            "inertia": list(self.inertia),
            "com_distance": list(self.com_distance),
            "gravity": self.gravity,
            "heel": self.heel,
            "toe": self.toe,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, partial: bool = False) -> Params:
        """Build from plain data; unknown keys are rejected, missing ones too unless ``partial``
        (then they keep the Table 1 values)."""
        if not isinstance(data, Mapping):
            raise ParamsError(f"params: expected a table, got {type(data).__name__}")
        allowed = set(_LINK_KEYS) | {"gravity", "heel", "toe"}
        unknown = sorted(set(data) - allowed)
        if "foot_length" in unknown:
            raise ParamsError("params.foot_length: replaced by params.toe (the foot's extent in "
                              "front of the ankle, m) and params.heel (behind it)")
        if unknown:
            raise ParamsError(
                f"params.{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})"
            )
        if not partial:
            for key in _LINK_KEYS:
                if key not in data:
                    raise ParamsError(f"params.{key}: missing key")
        return replace(cls(), **dict(data))

    def save(self, path: str | Path) -> None:
        """Write a TOML file with a ``[params]`` table."""
        d = self.to_dict()
        lines = ["# biped_codegen parameters, SI units; link order 1-5", "[params]"]
        for key, value in d.items():
            if isinstance(value, list):
                value = "[" + ", ".join(repr(float(v)) for v in value) + "]"
            else:
                value = repr(float(value))
            lines.append(f"{key} = {value}")
        Path(path).write_text("\n".join(lines) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> Params:
        """Read a TOML file written by :meth:`save` (table ``[params]``, all link keys present)."""
        path = Path(path)
        data = read_toml(path, ParamsError, "parameter file")
        if "params" not in data:
            raise ParamsError(f"{path}: params: missing table [params]")
        try:
            return cls.from_dict(data["params"])
        except ParamsError as exc:
            raise ParamsError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class Limits:
    """Constraint bounds of Table 2, in radians, metres and N m (joint angles as in eq. 7)."""

    q1: tuple[float, float] = (math.radians(30.0), math.radians(120.0))
    q2: tuple[float, float] = (math.radians(190.0), math.radians(270.0))
    q3: tuple[float, float] = (math.radians(100.0), math.radians(240.0))
    q4: tuple[float, float] = (math.radians(100.0), math.radians(240.0))
    q5: tuple[float, float] = (math.radians(190.0), math.radians(270.0))
    hip_height: tuple[float, float] = (0.68, 0.72)
    torso: tuple[float, float] = (math.radians(-3.0), math.radians(3.0))
    swing_height: tuple[float, float] = (0.0, 0.05)
    torque: tuple[float, float] = (-300.0, 300.0)


def default_params() -> Params:
    """Table 1 of the paper (BIP2000)."""
    return Params()


def default_limits() -> Limits:
    """Table 2 of the paper."""
    return Limits()
