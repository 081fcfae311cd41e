"""Periodic gaits the strict ground allows: does a walk exist within Table 2's limits?

The static budget (:mod:`biped_codegen.budget`) asks what gravity alone takes of the
actuators. This asks the dynamic question behind issue 14's disturbance scenarios: is there a
periodic single-support step, for a robot and its disturbances, that keeps every joint torque
within +-300 N m, every Table 2 limit, and every contact condition the strict plant checks?

One step of period T and length L = speed T, on the robot's true model (the plant's: links
scaled by ``scale``, the joints' Coulomb and viscous friction, a constant joint torque), by
direct multiple shooting (``n_intervals`` intervals, torques held in each, RK4 with
``substeps`` sub-steps, so the friction's tanh near zero rate is resolved) and CasADi/IPOPT
on the generated SX functions (``forward_dynamics``, ``base_reaction``, ``nmpc_outputs``).
Constraints at every node, under the torques held before and after it:

- the ground's vertical force on the base foot >= ``normal_margin``, the friction ratio
  <= ``mu``, and the centre of pressure on the sole with ``cop_margin`` to spare:
  -(toe - m) Fy <= tau1 <= (heel - m) Fy, tau1 the total ankle torque (motor, friction and
  the constant torque);
- Table 2's joint ranges, hip band, torso band and swing height; the swing tip at least
  ``tip_clearance`` up between the step's ends and coming down at its end;
- the touchdown: the tip lands at x = L; the impact with the landing foot held and the old
  base foot free (the plant's released impact, biped_codegen.impact) gives a landing impulse
  with positive normal part inside the friction cone and the old base foot leaving the ground;
- periodicity: after the legs swap roles the state is the step's first.

Minimising the torques' integral of squares picks one gait among those that exist: a solve
shows existence (a local solver cannot prove the converse). :func:`replay` runs the gait's
torques open loop on the hybrid plant with ``strict`` contact, as an independent check.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from biped_codegen.control.nlp import (
    Y_DCOM_X,
    Y_DCOM_Y,
    Y_DTIP_X,
    Y_DTIP_Y,
    Y_HIP_Y,
    Y_TIP_X,
    Y_TIP_Y,
    joint_angles_mx,
)
from biped_codegen.joints import R
from biped_codegen.params import Limits, Params, default_limits, default_params

JOINT_NAMES = ("ankle", "stance knee", "stance hip", "swing hip", "swing knee")


def check_fields(spec: object, checks: dict[str, bool]) -> None:
    """Raise ``ValueError`` naming the first field of ``spec`` whose check is False."""
    for key, ok in checks.items():
        if not ok:
            raise ValueError(f"{type(spec).__name__}.{key}: out of range "
                             f"({getattr(spec, key)!r}); see the field's comment for what "
                             "it takes")


@dataclass(frozen=True)
class GaitSpec:
    """The robot, its disturbances and the gait asked for (SI units)."""

    scale: float = 1.0  # every link's mass, inertia and CoM distance (1.5: case 1's robot)
    friction: tuple[float, float, float] = (0.0, 0.0, 0.05)  # K1 N m, K2 N m s/rad, smoothing
    constant_torque: float = 0.0  # the same torque on every joint, N m (case 1: 30)
    speed: float = 0.3  # L / T, m/s
    period: tuple[float, float] = (0.3, 0.8)  # bounds on T, s (equal bounds fix it)
    mu: float = 0.8  # the ground's friction coefficient
    normal_margin: float = 20.0  # N
    cop_margin: float = 0.01  # m
    tip_clearance: float = 0.005  # m, between the step's ends
    n_intervals: int = 18
    substeps: int = 16

    def __post_init__(self) -> None:
        checks = {"scale": self.scale > 0, "speed": self.speed > 0,
                  "mu": self.mu > 0, "normal_margin": self.normal_margin >= 0,
                  "cop_margin": self.cop_margin >= 0, "tip_clearance": self.tip_clearance >= 0,
                  "n_intervals": self.n_intervals >= 2, "substeps": self.substeps >= 1,
                  "period": 0 < self.period[0] <= self.period[1],
                  "friction": self.friction[0] >= 0 and self.friction[1] >= 0
                  and self.friction[2] > 0}
        check_fields(self, checks)

    @classmethod
    def case1(cls, **kw) -> GaitSpec:
        """Case 1's robot and disturbances (scenarios._CASE1): links x1.5, friction K1 50
        N m and K2 6 N m s/rad, 30 N m on every joint."""
        return cls(scale=1.5, friction=(50.0, 6.0, 0.05), constant_torque=30.0, **kw)


@dataclass
class Gait:
    """A solve's outcome: the gait (nodes theta, dtheta in rad, rad/s; torques u in N m, held
    over each interval) and what it asks of the ground and the motors."""

    spec: GaitSpec
    solved: bool
    status: str
    iterations: int
    period_s: float
    step_m: float
    theta: np.ndarray  # (5, n + 1)
    dtheta: np.ndarray  # (5, n + 1)
    u: np.ndarray  # (5, n)
    figures: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain data (JSON)."""
        return {"spec": asdict(self.spec), "solved": self.solved, "status": self.status,
                "iterations": self.iterations, "period_s": self.period_s,
                "step_m": self.step_m, "figures": self.figures,
                "theta_rad": self.theta.tolist(), "dtheta_rad_s": self.dtheta.tolist(),
                "u_nm": self.u.tolist()}


class TrueModel:
    """The robot's functions in CasADi: dynamics under the disturbances, ground force,
    outputs, the released impact and the relabelling. ``spec`` gives the disturbances
    (``friction`` (K1, K2, smoothing), ``constant_torque``) and the RK4 ``substeps``
    (a :class:`GaitSpec` or a :class:`biped_codegen.recovery.RecoverySpec`)."""

    def __init__(self, spec: GaitSpec, params: Params, model) -> None:
        self.spec = spec
        self.params = params
        self.p = ca.DM(params.vector())
        self.fd = model.casadi_function("forward_dynamics")
        self.br = model.casadi_function("base_reaction")
        self.out = model.casadi_function("nmpc_outputs")
        self.dsp = model.casadi_function("dsp_dynamics")
        self.mass = float(sum(params.mass))
        th, dth, u = (ca.SX.sym(n, 5) for n in ("th", "dth", "u"))
        acc = self.fd(th, dth, u, self.p)
        # D from forward_dynamics: d(ddtheta)/du = D^-1 R^T; J_com and J_tip from the
        # outputs' velocity rows
        d = ca.mtimes(ca.DM(R).T, ca.inv(ca.jacobian(acc, u)))
        y = self.out(th, dth, self.p)
        j_com = ca.jacobian(y[Y_DCOM_X:Y_DCOM_Y + 1], dth)
        j_tip = ca.jacobian(y[Y_DTIP_X:Y_DTIP_Y + 1], dth)
        rest = ca.vertcat(dth, u)
        self.mats = ca.Function("mats", [th], [ca.substitute(e, rest, ca.DM.zeros(10))
                                               for e in (d, j_com, j_tip)])

    def joint_torque(self, dth, u):
        """Motor torques plus the joints' friction and the constant torque (joint space)."""
        k1, k2, v = self.spec.friction
        w = ca.mtimes(ca.DM(R), dth)
        return u - (k1 * ca.tanh(w / v) + k2 * w) + self.spec.constant_torque

    def f(self, x, u):
        th, dth = x[:5], x[5:]
        return ca.vertcat(dth, self.fd(th, dth, self.joint_torque(dth, u), self.p))

    def rk4(self, x, u, h):
        hh = h / self.spec.substeps
        for _ in range(self.spec.substeps):
            k1 = self.f(x, u)
            k2 = self.f(x + hh / 2 * k1, u)
            k3 = self.f(x + hh / 2 * k2, u)
            k4 = self.f(x + hh * k3, u)
            x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def f_dsp(self, x, u):
        th, dth = x[:5], x[5:]
        return ca.vertcat(dth, self.dsp(th, dth, self.joint_torque(dth, u), self.p)[0])

    def rk4_dsp(self, x, u, h):
        hh = h / self.spec.substeps
        for _ in range(self.spec.substeps):
            k1 = self.f_dsp(x, u)
            k2 = self.f_dsp(x + hh / 2 * k1, u)
            k3 = self.f_dsp(x + hh / 2 * k2, u)
            k4 = self.f_dsp(x + hh * k3, u)
            x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def contact_dsp(self, x, u):
        """(base force (Fx, Fy), rear force (lam_x, lam_y), N) and tau1 (N m) in DSP."""
        th, dth = x[:5], x[5:]
        q = self.joint_torque(dth, u)
        acc, lam = self.dsp(th, dth, q, self.p)
        return self.br(th, dth, acc, lam, self.p), lam, q[0]

    def contact(self, x, u):
        """(Fx, Fy) on the base foot (N) and the total ankle torque tau1 (N m)."""
        th, dth = x[:5], x[5:]
        q = self.joint_torque(dth, u)
        acc = self.fd(th, dth, q, self.p)
        return self.br(th, dth, acc, ca.DM.zeros(2), self.p), q[0]

    def released_impact(self, th, dth):
        """(dtheta+, landing impulse N s, old base foot velocity m/s): the tip held, the base
        free, [[D_e, -E^T], [E, 0]] [q+; L] = [D_e q-; 0] with E = [I, J_tip]."""
        d, j_com, j_tip = self.mats(th)
        de = ca.blockcat([[self.mass * ca.DM.eye(2), self.mass * j_com],
                          [self.mass * j_com.T, d]])
        e = ca.horzcat(ca.DM.eye(2), j_tip)
        kkt = ca.blockcat([[de, -e.T], [e, ca.MX.zeros(2, 2)]])
        q_minus = ca.vertcat(ca.MX.zeros(2), dth)
        sol = ca.solve(kkt, ca.vertcat(ca.mtimes(de, q_minus), ca.MX.zeros(2)))
        return sol[2:7], sol[7:9], sol[0:2]


def base_foot_rows(opti: ca.Opti, force, tau1, mu: float, normal_margin: float,
                   heel: float, toe: float, cop_margin: float) -> None:
    """The strict plant's rows on the base foot: its vertical force Fy >= ``normal_margin``
    (N), |Fx| <= ``mu`` Fy, and the CoP on the sole, -(toe - m) Fy <= tau1 <= (heel - m) Fy
    (tau1 the total ankle torque, N m; m = ``cop_margin``, m)."""
    opti.subject_to(force[1] >= normal_margin)
    opti.subject_to(opti.bounded(-mu * force[1], force[0], mu * force[1]))
    opti.subject_to(opti.bounded(-(toe - cop_margin) * force[1], tau1,
                                 (heel - cop_margin) * force[1]))


def released_landing(opti: ca.Opti, m: TrueModel, theta, dtheta, mu: float):
    """The touchdown at (``theta``, ``dtheta``) as the plant's released impact, its rows: the
    landing impulse's normal part >= 0 and inside the ``mu`` cone, the old base foot leaving
    the ground. Returns (dtheta+, landing impulse N s, old base foot velocity m/s)."""
    d_plus, landing, base_v = m.released_impact(theta, dtheta)
    opti.subject_to(landing[1] >= 0)
    opti.subject_to(opti.bounded(-mu * landing[1], landing[0], mu * landing[1]))
    opti.subject_to(base_v[1] >= 0)  # the old base foot leaves the ground
    return d_plus, landing, base_v


def solve_ipopt(opti: ca.Opti, max_iter: int):
    """IPOPT (limited-memory Hessian, tol 1e-6, quiet) on ``opti``: (solution, or the last
    iterate if it failed; whether it succeeded; its stats)."""
    opti.solver("ipopt", {"print_time": False},
                {"max_iter": max_iter, "print_level": 0, "sb": "yes", "tol": 1e-6,
                 "hessian_approximation": "limited-memory"})
    try:
        return opti.solve(), True, opti.stats()
    except RuntimeError:
        return opti.debug, False, opti.stats()


def relabel_theta(th):
    """The legs swap roles (the conventions' theta')."""
    return ca.vertcat(th[4] - math.pi, th[3] - math.pi, th[2], th[1] + math.pi,
                      th[0] + math.pi)


def relabel_rate(dth):
    return ca.vertcat(dth[4], dth[3], dth[2], dth[1], dth[0])


def _guess(params: Params, spec: GaitSpec, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses whose hip moves from L/2 behind the ankle to L/2 ahead at 0.70 m while the tip
    swings from L behind to L ahead, 3 cm up at mid-step; rates by finite differences."""
    from biped_codegen.budget import reach_pose

    n, step = spec.n_intervals, spec.speed * period
    s = np.linspace(0.0, 1.0, n + 1)
    th = np.array([reach_pose(params, np.array([(si - 0.5) * step, 0.70]),
                          np.array([(2.0 * si - 1.0) * step, 0.03 * math.sin(math.pi * si)]))
                   for si in s]).T
    return th, np.gradient(th, period / n, axis=1)


def periodic_gait(spec: GaitSpec, limits: Limits | None = None, model=None,
                  max_iter: int = 3000) -> Gait:
    """Solve for one periodic step (module docstring). ``solved`` is IPOPT's success."""
    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    lim = limits or default_limits()
    params = default_params()
    if spec.scale != 1.0:
        params = params.perturbed(spec.scale, spec.scale, spec.scale)
    m = TrueModel(spec, params, model)
    n = spec.n_intervals
    opti = ca.Opti()
    X = opti.variable(10, n + 1)
    U = opti.variable(5, n)
    T = opti.variable()
    h = T / n
    step = spec.speed * T
    heel, toe, mg = params.heel, params.toe, spec.cop_margin
    cost = 0
    for k in range(n):
        opti.subject_to(X[:, k + 1] == m.rk4(X[:, k], U[:, k], h))
        cost += ca.sumsqr(U[:, k]) * h
    opti.subject_to(opti.bounded(lim.torque[0], ca.vec(U), lim.torque[1]))
    opti.subject_to(opti.bounded(spec.period[0], T, spec.period[1]))
    ground = []  # (node, Fx, Fy, tau1) under the torques before and after each node
    for k in range(n + 1):
        th = X[:5, k]
        y = m.out(th, X[5:, k], m.p)
        opti.subject_to(opti.bounded(lim.hip_height[0], y[Y_HIP_Y], lim.hip_height[1]))
        opti.subject_to(opti.bounded(lim.torso[0], th[2], lim.torso[1]))
        opti.subject_to(y[Y_TIP_Y] <= lim.swing_height[1])
        for j, qj in enumerate(joint_angles_mx(th)):
            lo, hi = getattr(lim, f"q{j + 1}")
            opti.subject_to(opti.bounded(lo, qj, hi))
        if 0 < k < n:
            opti.subject_to(y[Y_TIP_Y] >= spec.tip_clearance)
        for uk in ([U[:, k]] if k < n else []) + ([U[:, k - 1]] if k > 0 else []):
            force, tau1 = m.contact(X[:, k], uk)
            base_foot_rows(opti, force, tau1, spec.mu, spec.normal_margin, heel, toe, mg)
            ground.append((force, tau1))
    y_end = m.out(X[:5, n], X[5:, n], m.p)
    opti.subject_to(y_end[Y_TIP_Y] == 0)
    opti.subject_to(y_end[Y_TIP_X] == step)
    opti.subject_to(y_end[Y_DTIP_Y] <= -0.01)  # the tip comes down onto the ground
    d_plus, landing, _ = released_landing(opti, m, X[:5, n], X[5:, n], spec.mu)
    opti.subject_to(X[:5, 0] == relabel_theta(X[:5, n]))
    opti.subject_to(X[5:, 0] == relabel_rate(d_plus))
    opti.minimize(cost)
    period0 = min(max(0.36, spec.period[0]), spec.period[1])
    th0, dth0 = _guess(params, spec, period0)
    opti.set_initial(X, np.vstack((th0, dth0)))
    opti.set_initial(U, np.zeros((5, n)))
    opti.set_initial(T, period0)
    sol, solved, stats = solve_ipopt(opti, max_iter)
    xv, uv, tv = np.array(sol.value(X)), np.array(sol.value(U)), float(sol.value(T))
    forces = np.array([[float(sol.value(f[0])), float(sol.value(f[1])), float(sol.value(t))]
                       for f, t in ground])
    fy = forces[:, 1]
    hips = np.array([float(sol.value(m.out(X[:5, k], X[5:, k], m.p)[Y_HIP_Y]))
                     for k in range(n + 1)])
    tips = np.array([float(sol.value(m.out(X[:5, k], X[5:, k], m.p)[Y_TIP_Y]))
                     for k in range(n + 1)])
    imp = np.array(sol.value(landing)).ravel()
    figures = {
        "max_abs_u_nm": dict(zip(JOINT_NAMES, np.abs(uv).max(axis=1).round(1).tolist(),
                                 strict=True)),
        "min_fy_n": float(fy.min()),
        "max_fy_n": float(fy.max()),
        "max_friction_ratio": float(np.max(np.abs(forces[:, 0]) / fy)),
        "cop_m": [float(np.min(-forces[:, 2] / fy)), float(np.max(-forces[:, 2] / fy))],
        "hip_height_m": [float(hips.min()), float(hips.max())],
        "torso_deg": [float(np.degrees(xv[2].min())), float(np.degrees(xv[2].max()))],
        "max_tip_height_m": float(tips.max()),
        "landing_impulse_ns": imp.tolist(),
        "landing_friction_ratio": float(abs(imp[0]) / imp[1]) if imp[1] > 0 else math.inf,
        "infeasibility": float(stats["iterations"]["inf_pr"][-1]),
    }
    return Gait(spec, solved, stats["return_status"], int(stats["iter_count"]), tv,
                spec.speed * tv, xv[:5], xv[5:], uv, figures)


def replay(gait: Gait, model=None) -> dict:
    """The gait's torques open loop on the hybrid plant with its disturbances and ``strict``
    contact, from the first node off the ground, each held for T / n (the plant integrating at
    its own 1/3 ms sub-steps): the largest state deviation from the gait's nodes before the
    touchdown (rad, rad/s), the touchdown time against T, and the plant's contact figures up
    to the touchdown. Open loop, the touchdown's timing drifts with the deviation."""
    from biped_codegen.disturbances import ConstantTorque, JointFriction, ParameterMismatch
    from biped_codegen.plant import Plant, PlantConfig

    spec = gait.spec
    n = spec.n_intervals
    h = gait.period_s / n
    dist = []
    if spec.scale != 1.0:
        dist.append(ParameterMismatch(spec.scale, spec.scale, spec.scale))
    if spec.friction[0] or spec.friction[1]:
        dist.append(JointFriction(*spec.friction))
    if spec.constant_torque:
        dist.append(ConstantTorque(spec.constant_torque))
    sub = 3 * max(round(h * 3000 / 3), 1)  # the plant's 1/3 ms sub-steps, whole samples
    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    plant = Plant(default_params(), disturbances=tuple(dist), model=model,
                  config=PlantConfig(dt=h, substeps=sub, contact_check="strict",
                                     impact="unilateral"))
    meas = plant.reset(gait.theta[:, 1], gait.dtheta[:, 1], "SSP")
    deviation = 0.0
    for k in range(1, n):
        meas = plant.step(gait.u[:, k])
        if meas.steps or plant.fall is not None:
            break
        node = np.concatenate((gait.theta[:, k + 1], gait.dtheta[:, k + 1]))
        deviation = max(deviation, float(np.abs(np.concatenate((meas.theta, meas.dtheta))
                                                - node).max()))
    tip_end = None if meas.steps else float(
        model.points(meas.theta, plant.p_true)["swing_tip"][1])
    touchdowns = [e for e in plant.log.events if e["kind"] == "touchdown"]
    v = plant.validity
    fall = plant.fall
    return {"max_state_deviation": deviation,
            "touchdown_s": touchdowns[0]["t"] + h if touchdowns else None,
            "period_s": gait.period_s,
            "tip_height_at_end_m": tip_end,
            "fall": None if fall is None else fall.reason,
            "fall_s": None if fall is None else fall.t + h,
            "min_vertical_reaction_n": v.min_vertical_reaction,
            "max_friction_ratio": v.max_friction_ratio,
            "contact_violations": dict(v.contact_violations)}


#: The report's gaits: name -> the spec (the others at their defaults).
REPORT_SPECS: dict[str, GaitSpec] = {
    "nominal": GaitSpec(),
    "case 1": GaitSpec.case1(),
    "case 1, T = 0.36 s": GaitSpec.case1(period=(0.36, 0.36)),
    "case 1, mu 0.6": GaitSpec.case1(mu=0.6),
    "case 1 without friction": GaitSpec(scale=1.5, constant_torque=30.0),
}


#: The report's starts from rest: name -> the spec. Their contact rows keep mu 0.6 (the
#: controller's mu_plan) at the nodes, so the plant's 0.8 holds between them as the rear foot
#: is unloaded.
REPORT_STARTS: dict[str, GaitSpec] = {
    "nominal, from rest": GaitSpec(mu=0.6),
    "case 1, from rest": GaitSpec.case1(mu=0.6),
}


def report(names: tuple[str, ...] | None = None, model=None,
           progress=None) -> dict[str, dict]:
    """Each of :data:`REPORT_SPECS` and :data:`REPORT_STARTS` (or ``names`` of them) solved
    and replayed: name -> {"gait": Gait.to_dict() or "start": start_from_rest(...),
    "replay": replay(...) or None when not solved}."""
    known = (*REPORT_SPECS, *REPORT_STARTS)
    names = known if names is None else names
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"gait names: unknown {unknown}; known: {list(known)}")
    out = {}
    for i, name in enumerate(names):
        if progress:
            progress(f"gait {i + 1}/{len(names)}: {name}")
        if name in REPORT_STARTS:
            st = start_from_rest(REPORT_STARTS[name], model=model)
            out[name] = {"start": st, "replay": replay_start(st, model) if st["solved"]
                         else None}
        else:
            g = periodic_gait(REPORT_SPECS[name], model=model)
            out[name] = {"gait": g.to_dict(), "replay": replay(g, model) if g.solved else None}
    return out


def table(results: dict[str, dict]) -> str:
    """The report as text: per gait, whether it exists, its period and step, the largest
    torque per joint, what it asks of the ground, and its open-loop replay."""
    lines = ["periodic single-support gaits within Table 2's limits on a ground that only "
             "pushes (0.3 m/s)"]
    for name, r in results.items():
        if "start" in r:
            lines.extend(_start_lines(name, r))
            continue
        g, f = r["gait"], r["gait"]["figures"]
        head = (f"{name}: " + ("found" if g["solved"] else f"not found ({g['status']})")
                + f", T {g['period_s']:.3f} s, step {g['step_m']:.3f} m")
        lines.append(head)
        u = ", ".join(f"{k} {v:.0f}" for k, v in f["max_abs_u_nm"].items())
        lines.append(f"  max |u| (N m): {u}")
        lines.append(f"  ground: Fy {f['min_fy_n']:.0f}-{f['max_fy_n']:.0f} N, friction ratio "
                     f"<= {f['max_friction_ratio']:.2f}, CoP {f['cop_m'][0]:+.3f}..."
                     f"{f['cop_m'][1]:+.3f} m, landing impulse ratio "
                     f"{f['landing_friction_ratio']:.2f}; hip {f['hip_height_m'][0]:.3f}-"
                     f"{f['hip_height_m'][1]:.3f} m, torso {f['torso_deg'][0]:+.1f}..."
                     f"{f['torso_deg'][1]:+.1f} deg")
        rp = r["replay"]
        if rp is not None:
            end = (f"touchdown at {rp['touchdown_s']:.3f} s" if rp["touchdown_s"] is not None
                   else f"the tip {1e6 * rp['tip_height_at_end_m']:.1f} um up at the step's "
                   "end")
            viol = sum(rp["contact_violations"].values())
            lines.append(f"  open loop on the strict plant: state within "
                         f"{rp['max_state_deviation']:.1e} of the nodes, {end}, "
                         f"{viol} violations" + (f", {rp['fall']}" if rp["fall"] else ""))
    return "\n".join(lines) + "\n"


def start_from_rest(spec: GaitSpec, dsp_period: tuple[float, float] = (0.1, 1.5),
                    limits: Limits | None = None, model=None, max_iter: int = 3000) -> dict:
    """A start the strict ground allows: from the standing start pose at rest in double
    support (``poses.start_pose``, the rear foot 0.1 m behind), a DSP phase (15 intervals,
    its length in ``dsp_period``) whose rear foot is unloaded to <= 1 N at its end, then one
    single-support step (``spec.n_intervals``) to a touchdown the ground accepts, with the
    constraints of :func:`periodic_gait` at every node (in DSP also the rear foot's force
    >= ``normal_margin`` before its last node and inside the cone). The step's length is free
    (>= 0.03 m) and no speed is asked. Returns the solve's outcome and figures (SI)."""
    from biped_codegen.poses import start_pose

    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    lim = limits or default_limits()
    params = default_params()
    if spec.scale != 1.0:
        params = params.perturbed(spec.scale, spec.scale, spec.scale)
    m = TrueModel(spec, params, model)
    n1, n2 = 15, spec.n_intervals
    opti = ca.Opti()
    X1, U1, T1 = opti.variable(10, n1 + 1), opti.variable(5, n1), opti.variable()
    X2, U2, T2 = opti.variable(10, n2 + 1), opti.variable(5, n2), opti.variable()
    step = opti.variable()
    th0 = start_pose(default_params())
    opti.subject_to(X1[:, 0] == np.concatenate((th0, np.zeros(5))))
    opti.subject_to(X2[:, 0] == X1[:, n1])
    opti.subject_to(opti.bounded(dsp_period[0], T1, dsp_period[1]))
    opti.subject_to(T1 * n2 == T2 * n1)  # one interval length, as the plant's control interval
    opti.subject_to(opti.bounded(spec.period[0], T2, spec.period[1]))
    opti.subject_to(step >= 0.03)
    heel, toe, mg, mu = params.heel, params.toe, spec.cop_margin, spec.mu
    cost = 0
    worst = {"rear_min": [], "ratio": [], "cop": []}

    def posture(x, tip_min=None):
        th = x[:5]
        y = m.out(th, x[5:], m.p)
        opti.subject_to(opti.bounded(lim.hip_height[0], y[Y_HIP_Y], lim.hip_height[1]))
        opti.subject_to(opti.bounded(lim.torso[0], th[2], lim.torso[1]))
        opti.subject_to(y[Y_TIP_Y] <= lim.swing_height[1])
        for j, qj in enumerate(joint_angles_mx(th)):
            lo, hi = getattr(lim, f"q{j + 1}")
            opti.subject_to(opti.bounded(lo, qj, hi))
        if tip_min is not None:
            opti.subject_to(y[Y_TIP_Y] >= tip_min)
        return y

    def base_rows(force, tau1):
        base_foot_rows(opti, force, tau1, mu, spec.normal_margin, heel, toe, mg)
        worst["ratio"].append(ca.fabs(force[0]) / force[1])
        worst["cop"].append(-tau1 / force[1])

    for k in range(n1):
        opti.subject_to(X1[:, k + 1] == m.rk4_dsp(X1[:, k], U1[:, k], T1 / n1))
        cost += ca.sumsqr(U1[:, k]) * T1 / n1
    for k in range(n1 + 1):
        posture(X1[:, k])
        for uk, last in ([(U1[:, k], False)] if k < n1 else []) + (
                [(U1[:, k - 1], k == n1)] if k > 0 else []):
            force, lam, tau1 = m.contact_dsp(X1[:, k], uk)
            base_rows(force, tau1)
            opti.subject_to(lam[1] >= (0.0 if last else spec.normal_margin))
            opti.subject_to(opti.bounded(-mu * lam[1], lam[0], mu * lam[1]))
            worst["rear_min"].append(lam[1])
            if last:
                opti.subject_to(lam[1] <= 1.0)  # the lift-off the plant accepts
    for k in range(n2):
        opti.subject_to(X2[:, k + 1] == m.rk4(X2[:, k], U2[:, k], T2 / n2))
        cost += ca.sumsqr(U2[:, k]) * T2 / n2
    for k in range(n2 + 1):
        y = posture(X2[:, k], spec.tip_clearance if 0 < k < n2 else None)
        if k == 0:
            opti.subject_to(y[Y_DTIP_Y] >= 0)  # the rear foot leaves the ground
        for uk in ([U2[:, k]] if k < n2 else []) + ([U2[:, k - 1]] if k > 0 else []):
            base_rows(*m.contact(X2[:, k], uk))
    y_end = m.out(X2[:5, n2], X2[5:, n2], m.p)
    opti.subject_to(y_end[Y_TIP_Y] == 0)
    opti.subject_to(y_end[Y_TIP_X] == step)
    opti.subject_to(y_end[Y_DTIP_Y] <= -0.01)
    _, landing, base_v = released_landing(opti, m, X2[:5, n2], X2[5:, n2], mu)
    opti.subject_to(opti.bounded(lim.torque[0], ca.vec(ca.horzcat(U1, U2)), lim.torque[1]))
    opti.minimize(cost)
    # start: standing still through DSP, then the periodic guess's swing from 0.1 m behind
    opti.set_initial(X1, np.tile(np.concatenate((th0, np.zeros(5)))[:, None], (1, n1 + 1)))
    opti.set_initial(U1, np.zeros((5, n1)))
    opti.set_initial(T1, 0.5)
    th_g, dth_g = _guess(params, spec, 0.36)
    opti.set_initial(X2, np.vstack((th_g, dth_g)))
    opti.set_initial(U2, np.zeros((5, n2)))
    opti.set_initial(T2, 0.36)
    opti.set_initial(step, 0.1)
    sol, solved, st = solve_ipopt(opti, max_iter)
    u = np.hstack((np.array(sol.value(U1)), np.array(sol.value(U2))))
    val = lambda e: float(sol.value(e))  # noqa: E731
    return {"spec": asdict(spec), "solved": solved, "status": st["return_status"],
            "iterations": int(st["iter_count"]),
            "dsp_s": val(T1), "ssp_s": val(T2), "step_m": val(step),
            "max_abs_u_nm": dict(zip(JOINT_NAMES, np.abs(u).max(axis=1).round(1).tolist(),
                                     strict=True)),
            "min_rear_load_before_liftoff_n": min(val(r) for r in worst["rear_min"][:-1]),
            "max_friction_ratio": max(val(r) for r in worst["ratio"]),
            "cop_m": [min(val(c) for c in worst["cop"]), max(val(c) for c in worst["cop"])],
            "infeasibility": float(st["iterations"]["inf_pr"][-1]),
            "interval_s": val(T2) / n2,
            "x_rad": np.hstack((np.array(sol.value(X1)), np.array(sol.value(X2))[:, 1:])).tolist(),
            "u_nm": u.tolist(), "dsp_intervals": n1}


def replay_start(start: dict, model=None) -> dict:
    """:func:`start_from_rest`'s torques open loop on the hybrid plant (strict contact, its
    disturbances): placed at rest in the start pose in DSP, each torque held for the solve's
    interval, the lift-off asked at the first single-support interval. The largest state
    deviation from the nodes before the touchdown (rad, rad/s), whether the plant lifted the
    rear foot there, the touchdown time against the solve's and the contact figures."""
    from biped_codegen.disturbances import ConstantTorque, JointFriction, ParameterMismatch
    from biped_codegen.plant import Plant, PlantConfig
    from biped_codegen.poses import start_pose

    spec = GaitSpec(**{k: tuple(v) if isinstance(v, list) else v
                       for k, v in start["spec"].items()})
    h, n1 = start["interval_s"], start["dsp_intervals"]
    x, u = np.array(start["x_rad"]), np.array(start["u_nm"])
    dist = []
    if spec.scale != 1.0:
        dist.append(ParameterMismatch(spec.scale, spec.scale, spec.scale))
    if spec.friction[0] or spec.friction[1]:
        dist.append(JointFriction(*spec.friction))
    if spec.constant_torque:
        dist.append(ConstantTorque(spec.constant_torque))
    plant = Plant(default_params(), disturbances=tuple(dist), model=model,
                  config=PlantConfig(dt=h, substeps=3 * max(round(h * 1000), 1),
                                     contact_check="strict", impact="unilateral"))
    meas = plant.reset(start_pose(default_params()), np.zeros(5), "DSP")
    deviation, lifted = 0.0, None
    for k in range(u.shape[1]):
        meas = plant.step(u[:, k], lift_off=(k == n1))
        if k == n1:
            lifted = str(meas.phase) not in ("1", "DSP", "Phase.DSP")
        if meas.steps or plant.fall is not None:
            break
        deviation = max(deviation, float(np.abs(np.concatenate((meas.theta, meas.dtheta))
                                                - x[:, k + 1]).max()))
    touchdowns = [e for e in plant.log.events if e["kind"] == "touchdown"]
    tip_end = None if meas.steps or plant.fall is not None else float(
        plant.model.points(meas.theta, plant.p_true)["swing_tip"][1])
    v = plant.validity
    return {"max_state_deviation": deviation, "lifted_off": lifted,
            "tip_height_at_end_m": tip_end,
            "touchdown_s": touchdowns[0]["t"] if touchdowns else None,
            "solve_touchdown_s": h * u.shape[1],
            "fall": None if plant.fall is None else plant.fall.reason,
            "fall_s": None if plant.fall is None else plant.fall.t,
            "min_vertical_reaction_n": v.min_vertical_reaction,
            "max_friction_ratio": v.max_friction_ratio,
            "max_liftoff_rear_load_n": v.max_liftoff_rear_load,
            "contact_violations": dict(v.contact_violations)}


def _start_lines(name: str, r: dict) -> list[str]:
    st, rp = r["start"], r["replay"]
    u = ", ".join(f"{k} {v:.0f}" for k, v in st["max_abs_u_nm"].items())
    out = [f"{name}: " + ("found" if st["solved"] else f"not found ({st['status']})")
           + f", DSP {st['dsp_s']:.3f} s (the rear foot unloaded to <= 1 N), then a step of "
           f"{st['step_m']:.3f} m in {st['ssp_s']:.3f} s",
           f"  max |u| (N m): {u}",
           f"  ground: friction ratio <= {st['max_friction_ratio']:.2f}, CoP "
           f"{st['cop_m'][0]:+.3f}...{st['cop_m'][1]:+.3f} m"]
    if rp is not None:
        end = (f"touchdown at {rp['touchdown_s']:.3f} s" if rp["touchdown_s"] is not None
               else "no touchdown yet at the step's end" if rp["tip_height_at_end_m"] is None
               else f"the tip {1e3 * rp['tip_height_at_end_m']:.2f} mm up at the step's end")
        viol = sum(rp["contact_violations"].values())
        out.append(f"  open loop on the strict plant from rest: state within "
                   f"{rp['max_state_deviation']:.1e} of the nodes, lift-off "
                   f"{'accepted' if rp['lifted_off'] else 'refused'}, {end}, {viol} violations"
                   + (f", {rp['fall']}" if rp["fall"] else ""))
    return out

