"""The joint algebra shared by every part: relative joint angles and torques.

The actuators act on the relative angles φ = Rθ = (θ1, θ2−θ1, θ3−θ2, θ4−θ3, θ5−θ4); a joint
torque vector u (N·m) is the generalized force Q = Rᵀu on the absolute angles θ.
"""

from __future__ import annotations

import numpy as np

N_JOINTS = 5

#: φ = R θ (relative joint angles from absolute link angles); Q = Rᵀ u.
R: np.ndarray = np.eye(N_JOINTS) - np.eye(N_JOINTS, k=-1)
R.setflags(write=False)


def generalized_force(u: np.ndarray) -> np.ndarray:
    """Generalized force Q = Rᵀu on θ (N·m) of joint torques u (N·m); ``(..., 5)``."""
    return np.asarray(u, dtype=float) @ R


def joint_torque(q: np.ndarray) -> np.ndarray:
    """Joint torques u with Rᵀu = Q (N·m) for a generalized force Q (N·m); ``(..., 5)``."""
    q = np.asarray(q, dtype=float)
    return np.linalg.solve(R.T, q.T).T if q.ndim > 1 else np.linalg.solve(R.T, q)
