"""Symbolic (sympy) derivation of the planar five-link biped.

Coordinates: theta_i is the absolute angle of link i from the upward vertical, positive
clockwise (toward +x, the walking direction). x forward, y up, base (stance) foot at the origin.
Links point away from the base foot: 1 ankle->knee, 2 knee->hip, 3 hip->torso top,
4 hip->swing knee, 5 swing knee->swing tip. A unit vector along link i is
(sin theta_i, cos theta_i).

The CoM of link i lies at distance d_i from its *lower* end (ankle end of a shank, knee end of a
thigh, hip end of the torso), so on the swing leg it is measured back from the far end of the link.

This module is used by the code generator and by the tests only; nothing at run time imports it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

from biped_codegen.params import N_LINKS, PARAM_LAYOUT

POINT_NAMES = ("ankle", "knee1", "hip", "torso_top", "knee2", "swing_tip", "com")


@dataclass(frozen=True)
class SymbolicModel:
    """The model as sympy expressions (column matrices unless noted)."""

    theta: sp.Matrix  # (5, 1) generalized coordinates, rad
    dtheta: sp.Matrix  # (5, 1) rad/s
    p: sp.Matrix  # (21, 1) parameters in PARAM_LAYOUT order
    R: sp.Matrix  # (5, 5) phi = R theta, relative joint angles; Q = R^T u
    points: dict[str, sp.Matrix]  # (2, 1) each, relative to the base foot, m
    link_coms: tuple[sp.Matrix, ...]  # (2, 1) each, m
    com: sp.Matrix  # (2, 1) whole-body CoM, m
    com_velocity: sp.Matrix  # (2, 1) m/s
    J_com: sp.Matrix  # (2, 5)
    Jdot_com_dtheta: sp.Matrix  # (2, 1) dJ_com/dt * dtheta, m/s^2
    J_tip: sp.Matrix  # (2, 5) swing-tip Jacobian
    Jdot_tip_dtheta: sp.Matrix  # (2, 1) m/s^2
    D: sp.Matrix  # (5, 5) inertia matrix, kg m^2
    H: sp.Matrix  # (5, 5) Coriolis/centrifugal matrix, H*dtheta the velocity term
    G: sp.Matrix  # (5, 1) gravity term, N m
    kinetic: sp.Expr  # J
    potential: sp.Expr  # J

    @property
    def total_mass(self) -> sp.Expr:
        return sum(self.p[5:10])


def _unit(angle: sp.Expr) -> sp.Matrix:
    return sp.Matrix([sp.sin(angle), sp.cos(angle)])


def relative_angle_matrix() -> sp.Matrix:
    """R with phi = R theta = (th1, th2 - th1, th3 - th2, th4 - th3, th5 - th4)."""
    R = sp.zeros(N_LINKS, N_LINKS)
    for i in range(N_LINKS):
        R[i, i] = 1
        if i > 0:
            R[i, i - 1] = -1
    return R


def _time_derivative(expr: sp.Matrix, theta: sp.Matrix, dtheta: sp.Matrix) -> sp.Matrix:
    """d/dt of an expression in theta only: (d expr / d theta) * dtheta."""
    return expr.jacobian(theta) * dtheta


@cache
def derive() -> SymbolicModel:
    """Derive kinematics, D, H, G, Jacobians and energies by the Lagrangian method."""
    theta = sp.Matrix(sp.symbols("theta1:6", real=True))
    dtheta = sp.Matrix(sp.symbols("dtheta1:6", real=True))
    p = sp.Matrix(sp.symbols(" ".join(PARAM_LAYOUT), real=True))
    l = p[0:5]
    m = p[5:10]
    inertia = p[10:15]
    d = p[15:20]
    g = p[20]
    e = [_unit(theta[i]) for i in range(N_LINKS)]

    ankle = sp.zeros(2, 1)
    knee1 = ankle + l[0] * e[0]
    hip = knee1 + l[1] * e[1]
    torso_top = hip + l[2] * e[2]
    knee2 = hip + l[3] * e[3]
    swing_tip = knee2 + l[4] * e[4]

    link_coms = (
        ankle + d[0] * e[0],  # stance shank, from the ankle
        knee1 + d[1] * e[1],  # stance thigh, from the knee
        hip + d[2] * e[2],  # torso, from the hip
        knee2 - d[3] * e[3],  # swing thigh, from its (lower) knee end
        swing_tip - d[4] * e[4],  # swing shank, from its (lower) ankle end
    )
    total_mass = sum(m)
    com = sum((m[i] * link_coms[i] for i in range(N_LINKS)), sp.zeros(2, 1)) / total_mass

    # Inertia matrix from K = 1/2 dtheta^T D dtheta. Each CoM Jacobian column i is
    # a_i * (cos theta_i, -sin theta_i), so entries reduce to c_ij cos(theta_i - theta_j);
    # we build the general sum and let trigsimp find that form (keeps the C code small).
    D = sp.zeros(N_LINKS, N_LINKS)
    for k in range(N_LINKS):
        Jk = link_coms[k].jacobian(theta)
        D += m[k] * (Jk.T * Jk)
        D[k, k] += inertia[k]
    for i in range(N_LINKS):
        for j in range(i, N_LINKS):
            entry = sp.trigsimp(sp.expand(D[i, j]))
            D[i, j] = entry
            D[j, i] = entry

    # Coriolis/centrifugal matrix from the Christoffel symbols of the first kind.
    dD = [D.diff(theta[i]) for i in range(N_LINKS)]
    H = sp.zeros(N_LINKS, N_LINKS)
    for k in range(N_LINKS):
        for j in range(N_LINKS):
            H[k, j] = sp.simplify(
                sum(
                    sp.Rational(1, 2) * (dD[i][k, j] + dD[j][k, i] - dD[k][i, j]) * dtheta[i]
                    for i in range(N_LINKS)
                )
            )

    potential = g * sum(m[i] * link_coms[i][1] for i in range(N_LINKS))
    G = sp.Matrix([potential]).jacobian(theta).T
    kinetic = (dtheta.T * D * dtheta)[0, 0] / 2

    J_com = com.jacobian(theta)
    J_tip = swing_tip.jacobian(theta)
    points = {
        "ankle": ankle,
        "knee1": knee1,
        "hip": hip,
        "torso_top": torso_top,
        "knee2": knee2,
        "swing_tip": swing_tip,
        "com": com,
    }
    return SymbolicModel(
        theta=theta,
        dtheta=dtheta,
        p=p,
        R=relative_angle_matrix(),
        points=points,
        link_coms=link_coms,
        com=com,
        com_velocity=J_com * dtheta,
        J_com=J_com,
        Jdot_com_dtheta=_time_derivative(J_com * dtheta, theta, dtheta),
        J_tip=J_tip,
        Jdot_tip_dtheta=_time_derivative(J_tip * dtheta, theta, dtheta),
        D=D,
        H=H,
        G=G,
        kinetic=kinetic,
        potential=potential,
    )
