"""Numeric pose helpers: the paper's start pose by inverse kinematics, Table 2 joint angles."""

from __future__ import annotations

import math

import numpy as np

from biped_codegen.params import Params, default_params


def _wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def _knee_angle(l_a: float, l_b: float, r: float, what: str) -> float:
    c = (l_a**2 + r**2 - l_b**2) / (2.0 * l_a * r)
    if not -1.0 <= c <= 1.0:
        raise ValueError(f"{what}: out of reach (distance {r:.4f} m, links {l_a} + {l_b} m)")
    return math.acos(c)


def start_pose(
    params: Params | None = None,
    hip: tuple[float, float] = (-0.05, 0.7),
    rear_foot: tuple[float, float] = (-0.1, 0.0),
    theta3: float = 0.0,
) -> np.ndarray:
    """theta (rad) with the base foot at the origin, the hip and the other foot at the given
    points (m), knees bent forward. Defaults: the paper's initial pose (section 5)."""
    p = params or default_params()
    l1, l2, _, l4, l5 = p.length
    hx, hy = hip
    r = math.hypot(hx, hy)
    th1 = math.atan2(hx, hy) + _knee_angle(l1, l2, r, "stance leg")
    kx, ky = l1 * math.sin(th1), l1 * math.cos(th1)
    th2 = math.atan2(hx - kx, hy - ky)
    vx, vy = rear_foot[0] - hx, rear_foot[1] - hy
    beta = math.atan2(vx, vy) % (2.0 * math.pi)  # direction hip -> foot, ~pi when below
    th4 = beta - _knee_angle(l4, l5, math.hypot(vx, vy), "swing leg")
    k2x, k2y = hx + l4 * math.sin(th4), hy + l4 * math.cos(th4)
    th5_raw = math.atan2(rear_foot[0] - k2x, rear_foot[1] - k2y)
    th5 = th4 + _wrap(th5_raw - th4)
    return np.array([th1, th2, theta3, th4, th5])


def joint_angles(theta: np.ndarray) -> np.ndarray:
    """Table 2 joint angles q1..q5 (rad) from theta (..., 5):
    q1 = pi/2 - th1, q2 = pi + th1 - th2, q3 = pi + th2 - th3, q4 = th4 - th3,
    q5 = pi + th5 - th4."""
    th = np.asarray(theta, dtype=float)
    t1, t2, t3, t4, t5 = (th[..., i] for i in range(5))
    return np.stack(
        [np.pi / 2 - t1, np.pi + t1 - t2, np.pi + t2 - t3, t4 - t3, np.pi + t5 - t4], axis=-1
    )
