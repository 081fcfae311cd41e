"""The static torque budget of single support: how much of the actuators' range gravity alone
takes, at the best pose Table 2 and the sole allow.

For a robot (:class:`~biped_codegen.params.Params`), a hip position ahead of the stance ankle
and a swing-tip position, :func:`static_budget` finds the pose that needs the least largest
joint torque to hold still (the gravity torques R^-T G(theta), N m), over the poses with the
joint angles in Table 2's ranges, the hip height in its band, the torso within its band, the
swing tip at least ``tip_clearance`` above the ground and the static centre of pressure on the
sole with ``cop_margin`` to spare (-(toe - m) Fy <= u1 <= (heel - m) Fy, Fy the weight). The
ankle is left out of the peak: the sole bounds it, not the actuator. What the walk needs on top
(accelerations, a joint's Coulomb friction once it turns) comes out of the rest of the range.

Solved with CasADi's IPOPT on the generated SX functions (``forward_dynamics`` for the static
torques, ``nmpc_outputs`` for the hip, the swing tip and the CoM), started from the pose whose
legs reach the given points with the knees forward and the torso upright.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from biped_codegen.control.nlp import Y_HIP_X, Y_HIP_Y, Y_TIP_X, Y_TIP_Y, joint_angles_mx
from biped_codegen.joints import joint_torque
from biped_codegen.params import Limits, Params, default_limits

#: Joints in the peak: the stance knee, the stance hip, the swing hip, the swing knee.
PEAK_JOINTS = (1, 2, 3, 4)
JOINT_NAMES = ("ankle", "stance knee", "stance hip", "swing hip", "swing knee")
_SHORT = ("A", "K1", "H1", "H2", "K2")


@dataclass(frozen=True)
class BudgetPoint:
    """One static pose: where it was asked for and what it needs (m, rad, N m)."""

    hip_x: float
    tip_x: float
    feasible: bool
    peak: float  # the least largest |u| over PEAK_JOINTS, N m (nan when infeasible)
    torques: tuple[float, ...]  # u at that pose, N m (nan when infeasible)
    theta: tuple[float, ...]  # the pose, rad (nan when infeasible)
    hip_y: float  # m (nan when infeasible)

    def to_dict(self) -> dict:
        """Plain data (JSON: None for nan)."""
        def clean(v):
            return None if isinstance(v, float) and math.isnan(v) else v
        return {"hip_x": self.hip_x, "tip_x": self.tip_x, "feasible": self.feasible,
                "peak_nm": clean(self.peak), "torques_nm": [clean(v) for v in self.torques],
                "theta_rad": [clean(v) for v in self.theta], "hip_y": clean(self.hip_y)}


def _two_link(target: np.ndarray, length: float, base_angle: float) -> tuple[float, float]:
    """Absolute angles (a, b) of two equal links of ``length`` reaching ``target`` from the
    origin with the middle joint forward (a > b); base_angle is added to the target's angle
    from the upward vertical. The reach is clipped to 99.9 % of 2 length (a start guess)."""
    r = min(float(np.hypot(*target)), 1.998 * length)
    phi = math.atan2(target[0], target[1]) + base_angle
    half = math.acos(r / (2.0 * length))
    return phi + half, phi - half


def reach_pose(params: Params, hip: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """A pose (rad) whose stance leg reaches ``hip`` and whose swing leg reaches ``tip`` from it
    (m, relative to the stance ankle), knees forward, torso upright: a start guess."""
    l1 = params.length[0]
    th1, th2 = _two_link(hip, l1, 0.0)
    v = tip - hip
    th5, th4 = _two_link(-v, params.length[3], math.pi)  # the swing leg points down
    return np.array([th1, th2, 0.0, th4, th5])


class _Solver:
    """The NLP of one robot: parameters (hip_x, tip_x), decision (theta, peak)."""

    def __init__(self, params: Params, limits: Limits, cop_margin: float,
                 tip_clearance: float, model) -> None:
        self.params = params
        fd = model.casadi_function("forward_dynamics")
        out = model.casadi_function("nmpc_outputs")
        p = ca.DM(params.vector())
        th = ca.SX.sym("theta", 5)
        peak = ca.SX.sym("peak")
        where = ca.SX.sym("where", 2)
        u = ca.SX.sym("u", 5)
        acc = fd(th, ca.DM.zeros(5), u, p)
        # acc = D^-1 (R^T u - G) is affine in u: the static torque zeroes it
        jac = ca.jacobian(acc, u)
        self.static = ca.Function("static", [th], [-ca.solve(jac, ca.substitute(acc, u, 0))])
        us = self.static(th)
        y = out(th, ca.DM.zeros(5), p)
        weight = sum(params.mass) * params.gravity
        g, lbg, ubg = [], [], []
        for k in PEAK_JOINTS:
            g += [peak - us[k], peak + us[k]]
            lbg += [0.0, 0.0]
            ubg += [ca.inf, ca.inf]
        for k, qk in enumerate(joint_angles_mx(th)):  # Table 2's joint ranges (eq. 7)
            lo, hi = getattr(limits, f"q{k + 1}")
            g.append(qk)
            lbg.append(lo)
            ubg.append(hi)
        g += [y[Y_HIP_Y], us[0], y[Y_TIP_Y], y[Y_HIP_X] - where[0], y[Y_TIP_X] - where[1]]
        lbg += [limits.hip_height[0], -(params.toe - cop_margin) * weight, tip_clearance,
                0.0, 0.0]
        ubg += [limits.hip_height[1], (params.heel - cop_margin) * weight, ca.inf, 0.0, 0.0]
        self.lbg, self.ubg = lbg, ubg
        self.lbx = [-math.inf, -math.inf, limits.torso[0], -math.inf, -math.inf, 0.0]
        self.ubx = [math.inf, math.inf, limits.torso[1], math.inf, math.inf, math.inf]
        self.nlp = ca.nlpsol("budget", "ipopt",
                             {"x": ca.vertcat(th, peak), "p": where, "f": peak,
                              "g": ca.vertcat(*g)},
                             {"ipopt.print_level": 0, "print_time": False,
                              "ipopt.sb": "yes", "ipopt.max_iter": 500})
        self.hip_fn = ca.Function("hip", [th], [y[Y_HIP_Y]])

    def solve(self, hip_x: float, tip_x: float, hip_y: float) -> BudgetPoint:
        x0 = reach_pose(self.params, np.array([hip_x, hip_y]), np.array([tip_x, 0.05]))
        u0 = np.abs(np.array(self.static(x0)).ravel())
        r = self.nlp(x0=[*x0, float(u0[list(PEAK_JOINTS)].max())], p=[hip_x, tip_x],
                     lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        if not self.nlp.stats()["success"]:
            nan = float("nan")
            return BudgetPoint(hip_x, tip_x, False, nan, (nan,) * 5, (nan,) * 5, nan)
        th = np.array(r["x"][:5]).ravel()
        u = np.array(self.static(th)).ravel()
        return BudgetPoint(hip_x, tip_x, True, float(np.abs(u[list(PEAK_JOINTS)]).max()),
                           tuple(map(float, u)), tuple(map(float, th)),
                           float(self.hip_fn(th)))


def static_budget(params: Params, hip_xs: Sequence[float], tip_xs: Sequence[float], *,
                  limits: Limits | None = None, cop_margin: float = 0.01,
                  tip_clearance: float = 0.02, model=None) -> list[BudgetPoint]:
    """The least largest static joint torque (knees and hips, N m) at each (hip x, swing-tip
    x) pair of the grid, both relative to the stance ankle (m). Infeasible points (no pose
    meets the constraints, or IPOPT did not converge from any start) have feasible False.
    Several starts per point (hip heights across the band); the best converged one is kept."""
    if not 0.0 <= cop_margin <= min(params.heel, params.toe):
        raise ValueError(f"cop_margin (--cop-margin): must lie in [0, min(heel, toe)] = [0, "
                         f"{min(params.heel, params.toe)}] m, got {cop_margin}")
    if tip_clearance < 0.0:
        raise ValueError(f"tip_clearance: must be >= 0 m, got {tip_clearance}")
    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    limits = limits or default_limits()
    solver = _Solver(params, limits, cop_margin, tip_clearance, model)
    lo, hi = limits.hip_height
    out = []
    for hx in hip_xs:
        for tx in tip_xs:
            tries = [solver.solve(float(hx), float(tx), h)
                     for h in (lo, 0.5 * (lo + hi), hi)]
            ok = [t for t in tries if t.feasible]
            out.append(min(ok, key=lambda t: t.peak) if ok else tries[0])
    return out


def check_static(params: Params, point: BudgetPoint, model) -> float:
    """Largest |R^-T G(theta) - torques| at a point's pose, N m (a check of the solver's
    static torques against the compiled model's G)."""
    th = np.array(point.theta)
    u = joint_torque(model.G(th, params.vector()))
    return float(np.abs(u - np.array(point.torques)).max())


#: The report's grid (m): the hip from a step behind the ankle to a step ahead, the swing tip
#: from behind to ahead.
HIP_XS = (-0.10, -0.05, 0.0, 0.05, 0.10)
TIP_XS = (-0.30, -0.15, 0.0, 0.15, 0.30)


@dataclass(frozen=True)
class BudgetReport:
    """:func:`static_budget` over the report's grid for several robots (case 1 scales)."""

    scales: tuple[float, ...]
    hip_band: tuple[float, float]
    torque_limit: float
    cop_margin: float
    points: dict[float, list[BudgetPoint]]

    def table(self) -> str:
        """Per robot, the least largest static |u| (knees and hips, N m) by hip x (rows) and
        swing-tip x (columns), the joint that sets it, and what is left of the range."""
        lines = []
        for s in self.scales:
            pts = self.points[s]
            lines.append(f"robot with mass, inertia and CoM x{s:g}: least largest static "
                         f"|u| of knees and hips (N m), hip height in "
                         f"{self.hip_band[0]:.3f}-{self.hip_band[1]:.3f} m, limit "
                         f"{self.torque_limit:g} N m")
            lines.append("  hip x \\ tip x " + "".join(f"{x:>+10.2f}" for x in TIP_XS))
            for hx in HIP_XS:
                row = [p for p in pts if p.hip_x == hx]
                cells = "".join(f"{p.peak:>6.0f} {_SHORT[_peak_joint(p)]:<3}" if p.feasible
                                else f"{'none':>10}" for p in row)
                lines.append(f"  {hx:>+13.2f} " + cells)
            ok = [p for p in pts if p.feasible]
            if ok:
                worst = max(ok, key=lambda p: p.peak)
                lines.append(f"  left of the range at the worst point (hip {worst.hip_x:+.2f}, "
                             f"tip {worst.tip_x:+.2f}): {self.torque_limit - worst.peak:.0f} "
                             f"N m")
        lines.append("  the joint that sets the peak: K1 stance knee, H1 stance hip, H2 swing hip, "
                     "K2 swing knee; none: no pose keeps the CoP on the sole")
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict:
        """Plain data for budget.json."""
        return {"hip_band_m": list(self.hip_band), "torque_limit_nm": self.torque_limit,
                "cop_margin_m": self.cop_margin,
                "robots": [{"scale": s, "points": [p.to_dict() for p in self.points[s]]}
                           for s in self.scales]}


def _peak_joint(p: BudgetPoint) -> int:
    return max(PEAK_JOINTS, key=lambda k: abs(p.torques[k]))


def report(scales: Sequence[float] = (1.0, 1.5), *, hip_band: tuple[float, float] | None = None,
           cop_margin: float = 0.01, model=None) -> BudgetReport:
    """The budget over the report's grid for the Table 1 robot with its mass, inertia and CoM
    distance each scaled by each of ``scales`` (1.5: case 1's robot); ``hip_band`` (m)
    replaces Table 2's."""
    from dataclasses import replace

    from biped_codegen.params import default_params

    for s in scales:
        if not (isinstance(s, int | float) and math.isfinite(s) and s > 0):
            raise ValueError(f"scales (--scale): expected positive numbers, got {s!r}")
    limits = default_limits()
    if hip_band is not None:
        lo, hi = hip_band
        if not 0.0 < lo <= hi:
            raise ValueError(f"hip_band (--hip-band): expected 0 < LO <= HI m, got {lo} {hi}")
        limits = replace(limits, hip_height=(float(lo), float(hi)))
    points = {float(s): static_budget(default_params().perturbed(s, s, s), HIP_XS, TIP_XS,
                                      limits=limits, cop_margin=cop_margin, model=model)
              for s in scales}
    return BudgetReport(tuple(float(s) for s in scales), limits.hip_height,
                        limits.torque[1], cop_margin, points)
