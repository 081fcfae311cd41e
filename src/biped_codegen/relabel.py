"""The leg swap at touchdown: the one place where labels change.

With the new base foot at the old swing tip, the new coordinates are
theta' = (theta5 - pi, theta4 - pi, theta3, theta2 + pi, theta1 + pi): the old swing shank
becomes the stance shank (pointing the other way along the same line), and so on.
Velocities and generalized forces on theta (e.g. an observer's disturbance estimate) are
reversed in order. Actuator torques map so that the same physical torques act: the power
u^T phi' is preserved, where the old ankle torque (ground on the old stance shank, now link 5)
becomes u1 on every joint of the new chain.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

_PI = np.pi
_SHIFT = np.array([-_PI, -_PI, 0.0, _PI, _PI])


class Swap(NamedTuple):
    """Quantities in the new labels (None where nothing was given)."""

    theta: np.ndarray | None
    dtheta: np.ndarray | None
    u: np.ndarray | None
    force: np.ndarray | None
    base_x: float | None
    rear_x: float | None


def _rev(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else np.asarray(a, dtype=float)[..., ::-1].copy()


def relabel(
    theta: np.ndarray | None,
    dtheta: np.ndarray | None = None,
    u: np.ndarray | None = None,
    *,
    force: np.ndarray | None = None,
    base_x: float | None = None,
    tip_x: float | None = None,
) -> Swap:
    """Swap the legs' roles.

    theta (or None), dtheta (rad, rad/s), u (N m, actuator torques), force (a generalized
    force on theta, N m), each (5,) or (N, 5). ``base_x`` is the old base foot's world x and
    ``tip_x`` the old swing tip's x relative to it (m); the new base is at base_x + tip_x and
    the old base becomes the rear foot.
    """
    new_theta = None
    if theta is not None:
        th = np.asarray(theta, dtype=float)
        if th.shape[-1:] != (5,):
            raise ValueError(f"relabel: theta must have shape (5,) or (N, 5), got {th.shape}")
        new_theta = th[..., ::-1] + _SHIFT
    new_u = None
    if u is not None:
        u = np.asarray(u, dtype=float)
        # phi'_1 = theta5 - pi; phi'_k = -phi_{7-k} (+ pi) for k = 2..5.
        new_u = np.empty_like(u)
        new_u[..., 0] = u[..., 0]
        new_u[..., 1:] = u[..., 0:1] - u[..., :0:-1]
    new_base = rear = None
    if base_x is not None:
        if tip_x is None:
            raise ValueError("relabel: base_x needs tip_x, the swing tip's x relative to it")
        new_base, rear = float(base_x) + float(tip_x), float(base_x)
    return Swap(new_theta, _rev(dtheta), new_u, _rev(force), new_base, rear)


def relabel_held(u: np.ndarray) -> np.ndarray:
    """Actuator torques held across a touchdown, in the new labels: the old stance ankle is
    now the passive rear ankle of DSP, so its torque is dropped, and the rest keep acting
    where they did: (0, -u5, -u4, -u3, -u2). u is (5,) or (N, 5)."""
    u = np.array(u, dtype=float)
    u[..., 0] = 0.0
    return relabel(None, u=u).u
