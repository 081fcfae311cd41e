"""Disturbances the plant applies: small composable objects, each recorded by ``describe()``.

The plant asks every disturbance, through the hooks of :class:`Disturbance`, for its part:
true parameters, joint-space torques, friction, state jumps and sensor corruption. Joint-space
torques act on the relative angles phi = R theta and enter as Q = R^T tau, like the actuators.

The constant torque and the friction take a ``space``: "joint" (default) acts on the joints,
"generalized" is eq. 1's T read as printed, a generalized torque on every absolute angle
theta_i (the same as joint torques tau = R^-T Q; for 30 N m on every theta_i that is
(150, 120, 90, 60, 30) N m, most of it at the stance ankle).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass

import numpy as np

from biped_codegen.joints import generalized_force, joint_torque
from biped_codegen.params import Params

#: Where a torque disturbance acts: on the joints phi, or on the absolute angles theta.
SPACES = ("joint", "generalized")


def _check(obj: object, name: str, lo: float | None = None, lo_open: bool = False) -> None:
    """A field must be a finite number (and >= or > ``lo``); ValueError names it."""
    v = getattr(obj, name)
    key = f"{type(obj).__name__}.{name}"
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        raise ValueError(f"{key} must be a finite number, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{key} must be {'>' if lo_open else '>='} {lo:g}, got {v}")


def _check_space(owner: str, v: object) -> None:
    """``space`` must be one of :data:`SPACES`; ValueError names ``owner``.space."""
    if v not in SPACES:
        raise ValueError(f"{owner}.space must be one of "
                         f"{', '.join(repr(x) for x in SPACES)}, got {v!r}")


class Disturbance:
    """Base class: every hook does nothing."""

    def params(self, params: Params) -> Params:
        """The plant's true parameters given the running ones."""
        return params

    def joint_torque(self) -> np.ndarray:
        """Constant joint-space torque added to the actuators, (5,), N m."""
        return np.zeros(5)

    def friction(self) -> np.ndarray | None:
        """Friction coefficients (K1, K2, v_smooth, literal) for the compiled integrator."""
        return None

    def jump(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(d theta, d dtheta) to add at the start of the interval [t0, t1), or None."""
        return None

    def corrupt(
        self, theta: np.ndarray, dtheta: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sensor readings (K, 5) from the true ones; never changes the plant's state."""
        return theta, dtheta

    def describe(self) -> dict:
        """Plain-data record of this disturbance (for logs and summaries)."""
        return {"type": type(self).__name__, **asdict(self)}  # type: ignore[call-overload]


@dataclass(frozen=True)
class ParameterMismatch(Disturbance):
    """The plant's links are heavier / their CoMs displaced (case 1: 1.5, 1.5, 1.5)."""

    mass_scale: float = 1.5
    inertia_scale: float = 1.5
    com_scale: float = 1.5

    def __post_init__(self) -> None:
        for name in ("mass_scale", "inertia_scale", "com_scale"):
            _check(self, name, 0.0, lo_open=True)

    def params(self, params: Params) -> Params:
        return params.perturbed(self.mass_scale, self.inertia_scale, self.com_scale)


@dataclass(frozen=True)
class JointFriction(Disturbance):
    """Coulomb + viscous friction opposing the joint rates: -(K1 sign(w) + K2 w).

    ``sign`` is smoothed as tanh(w / smoothing) so the fixed-step integrator does not chatter
    (smoothing = 0.05 rad/s: 76 % of K1 at 0.05 rad/s, 99.9 % at 0.2 rad/s).
    ``space = "joint"`` (default) uses the relative joint rates w = phi' = R theta' and joint
    torques (Q = R^T tau), the physical reading; ``"generalized"`` is the paper's printed
    reading, w = theta'_i and the torque on each absolute angle (Q = tau).
    K1 in N m, K2 in N m s/rad, smoothing in rad/s.
    """

    k1: float = 50.0
    k2: float = 6.0
    smoothing: float = 0.05
    space: str = "joint"

    def __post_init__(self) -> None:
        _check(self, "k1", 0.0)
        _check(self, "k2", 0.0)
        _check(self, "smoothing", 0.0, lo_open=True)
        _check_space(type(self).__name__, self.space)

    def friction(self) -> np.ndarray:
        return np.array([self.k1, self.k2, self.smoothing,
                         1.0 if self.space == "generalized" else 0.0])


@dataclass(frozen=True)
class ConstantTorque(Disturbance):
    """The same constant torque (N m) on every joint (``space = "joint"``, default: Q = R^T
    tau = (0, 0, 0, 0, tau), equal joint torques cancel but on the swing shank) or on every
    absolute angle theta_i (``"generalized"``: Q = tau (1, 1, 1, 1, 1), eq. 1's T as printed).
    Case 1: 30 N m."""

    torque: float = 30.0
    space: str = "joint"

    def __post_init__(self) -> None:
        _check(self, "torque")
        _check_space(type(self).__name__, self.space)

    def generalized_torque(self) -> np.ndarray:
        """Q on theta, (5,), N m."""
        tau = np.full(5, float(self.torque))
        return tau if self.space == "generalized" else generalized_force(tau)

    def joint_torque(self) -> np.ndarray:
        """Joint torques with R^T tau = Q, (5,), N m (the stance ankle's share is tau[0])."""
        if self.space == "generalized":
            return joint_torque(np.full(5, float(self.torque)))
        return np.full(5, float(self.torque))


@dataclass(frozen=True)
class Push(Disturbance):
    """An instantaneous jump of theta3 and its rate at time ``t`` (case 2: +5 deg, +1 rad/s)."""

    t: float = 2.0
    dtheta3_deg: float = 5.0
    ddtheta3: float = 1.0

    def __post_init__(self) -> None:
        for name in ("t", "dtheta3_deg", "ddtheta3"):  # huge but finite is allowed
            _check(self, name)

    def jump(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray] | None:
        if t0 - 1e-9 <= self.t < t1 - 1e-9:
            d_th = np.zeros(5)
            d_dth = np.zeros(5)
            d_th[2] = math.radians(self.dtheta3_deg)
            d_dth[2] = self.ddtheta3
            return d_th, d_dth
        return None


@dataclass(frozen=True)
class MeasurementNoise(Disturbance):
    """Zero-mean Gaussian noise on the measured theta3 and its rate, drawn per sensor sample
    (case 3: variances 0.01 rad^2 and 0.1 rad^2/s^2)."""

    theta3_var: float = 0.01
    dtheta3_var: float = 0.1
    joint: int = 3

    def __post_init__(self) -> None:
        _check(self, "theta3_var", 0.0)
        _check(self, "dtheta3_var", 0.0)
        if isinstance(self.joint, bool) or self.joint not in range(1, 6):
            raise ValueError(f"MeasurementNoise.joint must be 1..5, got {self.joint!r}")

    def corrupt(
        self, theta: np.ndarray, dtheta: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        i = self.joint - 1
        theta = theta.copy()
        dtheta = dtheta.copy()
        n = theta.shape[0]
        theta[:, i] += rng.normal(0.0, math.sqrt(self.theta3_var), n)
        dtheta[:, i] += rng.normal(0.0, math.sqrt(self.dtheta3_var), n)
        return theta, dtheta


def combined_friction(disturbances: tuple[Disturbance, ...]) -> np.ndarray:
    """The one friction vector for the integrator (zeros when there is none)."""
    found = [f for d in disturbances if (f := d.friction()) is not None]
    if len(found) > 1:
        raise ValueError("at most one friction disturbance can be applied")
    return found[0] if found else np.array([0.0, 0.0, 1.0, 0.0])
