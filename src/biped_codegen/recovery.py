"""Push recovery the strict ground allows: from a pushed state, does any torque sequence catch
the robot within a few steps?

Issue 14's push falls in every draw. This asks whether that is the controller or the robot.
From one state just after a push (the plant's push: theta_3 and its rate jumped), direct
multiple shooting over ``steps`` single-support phases, each of free duration and ending in a
touchdown ahead of the base ankle with the plant's released impact (the landing foot held, the
old base foot leaving the ground), on the robot's true model (the draw's links, the joints'
Coulomb and viscous friction, the constant torque), with CasADi/IPOPT on the generated
functions as :mod:`biped_codegen.gait` does. At every node, under the torques held before and
after it:

- every contact row the strict plant checks: the base foot's vertical force >=
  ``normal_margin``, the friction ratio <= ``mu`` and the centre of pressure on the sole
  (``cop_margin`` inside it), tau_1 the total ankle torque;
- the torques within Table 2's +-300 N m and its joint ranges; the hip at least ``hip_min``
  up (the plant's fall line is 0.5 m) and the torso within ``torso_max_deg`` (the push's
  acceptance has no torso band); the swing tip above the ground between touchdowns;
- each touchdown's landing impulse with positive normal part, inside the friction cone, and
  the old base foot leaving the ground.

The robot is *caught* when, after the last impact, its linear-inverted-pendulum capture point
x_CoM + xdot_CoM / omega lies over the new sole (``cop_margin`` inside) with the torso within
``end_torso_deg`` and its rate within ``end_rate``: the ankle alone could then stop the CoM.

Minimising the torques' squares picks one recovery among those that exist. A solve shows that
one exists; failures from every initial guess tried are evidence, not proof, that none does (a
local solver cannot show the converse). Each recovery found is replayed on the hybrid plant open
loop and tracked by time-varying LQR feedback on the plant's exact state
(:func:`tracking_gains`): whether the plan can be followed on the plant's own integrator, impact
and contact check, given the robot's true model (which a controller does not have).

The released impacts are a restriction: a touchdown into double support, whose two feet could
take more of the push, is not in this family.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from biped_codegen.control.nlp import (
    Y_COM_X,
    Y_COM_Y,
    Y_DCOM_X,
    Y_DTIP_Y,
    Y_HIP_X,
    Y_HIP_Y,
    Y_TIP_X,
    Y_TIP_Y,
    joint_angles_mx,
)
from biped_codegen.gait import (
    TrueModel,
    base_foot_rows,
    check_fields,
    relabel_rate,
    relabel_theta,
    released_landing,
    solve_ipopt,
)
from biped_codegen.params import Limits, Params, default_limits, default_params


@dataclass(frozen=True)
class RecoverySpec:
    """The robot, its disturbances and the recovery asked for (SI units; angles in degrees
    only in the ``*_deg`` fields)."""

    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    com_scale: float = 1.0
    friction: tuple[float, float, float] = (0.0, 0.0, 0.05)  # K1 N m, K2 N m s/rad, smoothing
    constant_torque: float = 0.0  # on every joint, N m
    steps: int = 2
    n_intervals: int = 12  # per step
    substeps: int = 8
    duration: tuple[float, float] = (0.06, 0.6)  # bounds on each step's duration, s
    mu: float = 0.6  # every contact row's and landing impulse's cone (contact.mu_plan)
    normal_margin: float = 20.0  # N (contact.normal_margin)
    cop_margin: float = 0.01  # m (contact.cop_margin)
    hip_min: float = 0.68  # m (Table 2's lower edge; the plant's fall line is 0.5 m)
    torso_max_deg: float = 30.0
    min_step: float = 0.02  # the tip lands at least this far ahead of the base ankle, m
    end_torso_deg: float = 6.0
    end_rate: float = 0.5  # rad/s, the torso's at the end

    def __post_init__(self) -> None:
        checks = {"mass_scale": self.mass_scale > 0, "inertia_scale": self.inertia_scale > 0,
                  "com_scale": self.com_scale > 0, "steps": self.steps >= 1,
                  "n_intervals": self.n_intervals >= 2, "substeps": self.substeps >= 1,
                  "duration": 0 < self.duration[0] <= self.duration[1], "mu": self.mu > 0,
                  "normal_margin": self.normal_margin >= 0,
                  "cop_margin": self.cop_margin >= 0, "hip_min": self.hip_min > 0,
                  "torso_max_deg": self.torso_max_deg > 0,
                  "end_torso_deg": self.end_torso_deg > 0, "end_rate": self.end_rate > 0,
                  "friction": self.friction[0] >= 0 and self.friction[1] >= 0
                  and self.friction[2] > 0}
        check_fields(self, checks)

    def params(self) -> Params:
        """Table 1 with this robot's scales."""
        return default_params().perturbed(self.mass_scale, self.inertia_scale, self.com_scale)


@dataclass
class Recovery:
    """A solve's outcome: per step its duration (s), the touchdown's x ahead of the base
    ankle (m) and the nodes; ``caught`` is IPOPT's success."""

    spec: RecoverySpec
    caught: bool
    status: str
    iterations: int
    durations_s: list[float]
    step_x_m: list[float]
    theta: list[np.ndarray] = field(default_factory=list)  # per step (5, n + 1), rad
    dtheta: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)  # per step (5, n), N m
    figures: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain data (JSON)."""
        return {"spec": asdict(self.spec), "caught": self.caught, "status": self.status,
                "iterations": self.iterations, "durations_s": self.durations_s,
                "step_x_m": self.step_x_m, "figures": self.figures}


def _guess_nodes(params: Params, theta0: np.ndarray, hip0: np.ndarray, tip0: np.ndarray,
                 hip1: np.ndarray, tip1: np.ndarray, n: int, duration: float,
                 lift: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Poses whose hip and tip move straight from (hip0, tip0) to (hip1, tip1), the tip
    ``lift`` up at mid-step, torso upright; node 0 is ``theta0``; rates by differences."""
    from biped_codegen.budget import reach_pose

    s = np.linspace(0.0, 1.0, n + 1)
    th = [np.asarray(theta0, dtype=float)]
    for si in s[1:]:
        tip = tip0 + si * (tip1 - tip0) + np.array([0.0, lift * math.sin(math.pi * si)])
        pose = reach_pose(params, hip0 + si * (hip1 - hip0), tip)
        th.append(pose if np.all(np.isfinite(pose)) else th[-1])  # out of reach: hold
    th = np.array(th).T
    return th, np.gradient(th, duration / n, axis=1)


#: Initial guesses tried in turn: (first step's x ahead of the base ankle m, duration s).
GUESSES: tuple[tuple[float, float], ...] = ((0.3, 0.25), (0.4, 0.3), (0.25, 0.2), (0.5, 0.35))


def recover(spec: RecoverySpec, theta0: ArrayLike, dtheta0: ArrayLike,
            guesses: Sequence[tuple[float, float]] = GUESSES, limits: Limits | None = None,
            model: Any = None, max_iter: int = 1500) -> Recovery:
    """Solve from the pushed SSP state (``theta0``, ``dtheta0``; rad, rad/s, base labels) for
    a recovery (module docstring), trying each (step x ahead of the base ankle m, duration s)
    initial guess in turn until one solves. The last attempt's outcome is returned if none
    does."""
    if not guesses:
        raise ValueError("recover: guesses is empty; give at least one (step x m, duration s)")
    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    lim = limits or default_limits()
    params = spec.params()
    m = TrueModel(spec, params, model)
    theta0, dtheta0 = np.asarray(theta0, dtype=float), np.asarray(dtheta0, dtype=float)
    y0 = np.array(m.out(theta0, dtheta0, m.p)).ravel()
    out: Recovery | None = None
    for step_x, duration in guesses:
        out = _solve(spec, m, lim, params, theta0, dtheta0, y0, step_x, duration, max_iter)
        if out.caught:
            break
    assert out is not None
    return out


def _solve(spec, m, lim, params, theta0, dtheta0, y0, step_x, duration, max_iter):
    n, heel, toe, cm = spec.n_intervals, params.heel, params.toe, spec.cop_margin
    torso_max = math.radians(spec.torso_max_deg)
    opti = ca.Opti()
    xs, us, ts, impacts, ground = [], [], [], [], []
    cost = 0
    x_start = ca.DM(np.concatenate((theta0, dtheta0)))
    for _ in range(spec.steps):
        X, U, T = opti.variable(10, n + 1), opti.variable(5, n), opti.variable()
        xs.append(X)
        us.append(U)
        ts.append(T)
        opti.subject_to(X[:, 0] == x_start)
        h = T / n
        for k in range(n):
            opti.subject_to(X[:, k + 1] == m.rk4(X[:, k], U[:, k], h))
            cost += ca.sumsqr(U[:, k]) * h
        opti.subject_to(opti.bounded(lim.torque[0], ca.vec(U), lim.torque[1]))
        opti.subject_to(opti.bounded(spec.duration[0], T, spec.duration[1]))
        for k in range(n + 1):
            th = X[:5, k]
            y = m.out(th, X[5:, k], m.p)
            if k > 0:  # node 0 is given (the push's state or an impact's)
                opti.subject_to(y[Y_HIP_Y] >= spec.hip_min)
                opti.subject_to(opti.bounded(-torso_max, th[2], torso_max))
                for i, qi in enumerate(joint_angles_mx(th)):
                    lo, hi = getattr(lim, f"q{i + 1}")
                    opti.subject_to(opti.bounded(lo, qi, hi))
                if k < n:
                    opti.subject_to(y[Y_TIP_Y] >= 0.0)
            for uk in ([U[:, k]] if k < n else []) + ([U[:, k - 1]] if k > 0 else []):
                force, tau1 = m.contact(X[:, k], uk)
                base_foot_rows(opti, force, tau1, spec.mu, spec.normal_margin, heel, toe, cm)
                ground.append((force, tau1))
        y_end = m.out(X[:5, n], X[5:, n], m.p)
        opti.subject_to(y_end[Y_TIP_Y] == 0)
        opti.subject_to(y_end[Y_DTIP_Y] <= -0.01)
        opti.subject_to(y_end[Y_TIP_X] >= spec.min_step)
        d_plus, landing, _ = released_landing(opti, m, X[:5, n], X[5:, n], spec.mu)
        impacts.append((y_end[Y_TIP_X], landing))
        x_start = ca.vertcat(relabel_theta(X[:5, n]), relabel_rate(d_plus))
    th_e, dth_e = x_start[:5], x_start[5:]
    y_e = m.out(th_e, dth_e, m.p)
    omega = ca.sqrt(params.gravity / y_e[Y_COM_Y])
    cp = y_e[Y_COM_X] + y_e[Y_DCOM_X] / omega
    opti.subject_to(opti.bounded(-(heel - cm), cp, toe - cm))
    end_torso = math.radians(spec.end_torso_deg)
    opti.subject_to(opti.bounded(-end_torso, th_e[2], end_torso))
    opti.subject_to(opti.bounded(-spec.end_rate, dth_e[2], spec.end_rate))
    opti.minimize(cost)
    # the guess: each step's hip advances as far as its tip lands, at 0.70 m
    th_j, hip, tip = theta0, y0[[Y_HIP_X, Y_HIP_Y]], y0[[Y_TIP_X, Y_TIP_Y]]
    for j in range(spec.steps):
        hip1, tip1 = np.array([hip[0] + 0.5 * step_x + 0.1, 0.70]), np.array([step_x, 0.0])
        th_g, dth_g = _guess_nodes(params, th_j, hip, tip, hip1, tip1, n, duration)
        if j == 0:
            dth_g[:, 0] = dtheta0
        opti.set_initial(xs[j], np.vstack((th_g, dth_g)))
        opti.set_initial(us[j], np.zeros((5, n)))
        opti.set_initial(ts[j], duration)
        th_j = np.array(relabel_theta(ca.DM(th_g[:, -1]))).ravel()
        hip, tip = hip1 - np.array([step_x, 0.0]), np.array([-step_x, 0.0])
    sol, caught, stats = solve_ipopt(opti, max_iter)
    xv = [np.array(sol.value(X)) for X in xs]
    forces = np.array([[float(sol.value(f[0])), float(sol.value(f[1])), float(sol.value(t))]
                       for f, t in ground])
    hips = [float(sol.value(m.out(x[:5, k], x[5:, k], m.p)[Y_HIP_Y]))
            for x in xv for k in range(n + 1)]
    figures = {
        "max_abs_u_nm": float(max(np.abs(np.array(sol.value(U))).max() for U in us)),
        "min_fy_n": float(forces[:, 1].min()),
        "torso_deg": [float(np.degrees(min(x[2].min() for x in xv))),
                      float(np.degrees(max(x[2].max() for x in xv)))],
        "hip_height_m": [min(hips), max(hips)],
        "end_capture_point_m": float(sol.value(cp)),
        "landing_impulses_ns": [np.array(sol.value(imp)).ravel().tolist()
                                for _, imp in impacts],
        "infeasibility": float(stats["iterations"]["inf_pr"][-1]),
        "guess": [step_x, duration],
    }
    return Recovery(spec, caught, stats["return_status"], int(stats["iter_count"]),
                    [float(sol.value(T)) for T in ts],
                    [float(sol.value(sx)) for sx, _ in impacts],
                    [x[:5] for x in xv], [x[5:] for x in xv],
                    [np.array(sol.value(U)) for U in us], figures)


#: The tracking's weights (:func:`tracking_gains`): per interval on each angle (1/rad^2) and
#: each rate ((s/rad)^2), on each torque (1/(N m)^2), and at the last impact's state. Chosen
#: once, not tuned: a stiffer set (10x the state weights, R 1e-5) tracks fewer draws.
TRACK_WEIGHTS: dict[str, tuple[float, ...]] = {"q": (100.0, 1.0), "r": (1e-4,),
                                                "q_end": (1000.0, 10.0)}


def tracking_gains(rec: Recovery, model: Any = None,
                   weights: dict[str, tuple[float, ...]] | None = None) -> list[list[np.ndarray]]:
    """Time-varying LQR gains along the recovery: per step, per interval, K (5 x 10; N m per
    rad on the angles, N m s per rad on the rates) with u = u_k - K (x - x_k) at the
    interval's start. A discrete Riccati recursion on the solve's own interval maps (its RK4
    over T_j / n, linearized at the nodes), carried back through each touchdown by the
    released impact's and the relabelling's Jacobian; ``weights`` override
    :data:`TRACK_WEIGHTS`'s entries (each value > 0)."""
    bad = sorted(set(weights or {}) - set(TRACK_WEIGHTS))
    if bad:
        raise ValueError(f"tracking_gains: weights[{bad[0]!r}] is not a weight; the keys: "
                         f"{', '.join(TRACK_WEIGHTS)}")
    w = {**TRACK_WEIGHTS, **(weights or {})}
    for key, shape in TRACK_WEIGHTS.items():
        if len(w[key]) != len(shape) or not all(float(v) > 0 for v in w[key]):
            raise ValueError(f"tracking_gains: weights[{key!r}] = {w[key]!r}; give "
                             f"{len(shape)} number(s) > 0, like {shape}")
    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    m = TrueModel(rec.spec, rec.spec.params(), model)
    x, u, h = ca.MX.sym("x", 10), ca.MX.sym("u", 5), ca.MX.sym("h")
    x_next = m.rk4(x, u, h)
    lin = ca.Function("lin", [x, u, h], [ca.jacobian(x_next, x), ca.jacobian(x_next, u)])
    d_plus, _, _ = m.released_impact(x[:5], x[5:])
    jump = ca.Function("jump", [x], [ca.jacobian(
        ca.vertcat(relabel_theta(x[:5]), relabel_rate(d_plus)), x)])
    q = np.diag([w["q"][0]] * 5 + [w["q"][1]] * 5)
    r = w["r"][0] * np.eye(5)
    p = np.diag([w["q_end"][0]] * 5 + [w["q_end"][1]] * 5)
    out: list[list[np.ndarray]] = [[] for _ in rec.u]
    for j in reversed(range(len(rec.u))):
        xs, us = np.vstack((rec.theta[j], rec.dtheta[j])), rec.u[j]
        n = us.shape[1]
        if j < len(rec.u) - 1:  # the next step's cost-to-go, back through this touchdown
            g = np.array(jump(xs[:, n]))
            p = g.T @ p @ g
        ks = []
        for k in reversed(range(n)):
            a, b = (np.array(v) for v in lin(xs[:, k], us[:, k], rec.durations_s[j] / n))
            gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
            p = q + a.T @ p @ (a - b @ gain)
            p = 0.5 * (p + p.T)
            ks.append(gain)
        out[j] = ks[::-1]
    return out


def replay(rec: Recovery, theta0: ArrayLike, dtheta0: ArrayLike, model: Any = None,
           dt: float = 0.001, mu: float = 0.8,
           gains: list[list[np.ndarray]] | None = None) -> dict:
    """The recovery's torques on the hybrid plant (its own integrator at 1/3 ms, its impact
    and its ``strict`` contact check) with the spec's disturbances, from the pushed state:
    each step's torques held for T_j / n each, the next step's from the plant's own
    touchdown on. Open loop without ``gains``; with them (:func:`tracking_gains`) each
    interval starts from u_k - K (x - x_k) at the plant's state then, within Table 2's
    torque range (the intervals cut counted in ``intervals_clipped``): the plan tracked by
    feedback on the exact state and the exact model (a check that the plan can be followed,
    not a controller). Returns per step the touchdown
    time against T_j (s), the plant's fall if any, its contact figures, and after the last
    touchdown the capture point ahead of the new base ankle (m) and the torso (rad, rad/s).
    Open loop the state drifts from the nodes; a clean replay is an independent check of the
    solve, a fall is not proof against it. ``mu`` is the plant's ground (the solve's rows may
    keep a smaller one)."""
    from biped_codegen.disturbances import ConstantTorque, JointFriction, ParameterMismatch
    from biped_codegen.plant import Plant, PlantConfig

    spec = rec.spec
    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    dist = [ParameterMismatch(spec.mass_scale, spec.inertia_scale, spec.com_scale)]
    if spec.friction[0] or spec.friction[1]:
        dist.append(JointFriction(spec.friction[0], spec.friction[1]))
    if spec.constant_torque:
        dist.append(ConstantTorque(spec.constant_torque))
    plant = Plant(default_params(), disturbances=tuple(dist), model=model,
                  config=PlantConfig(dt=dt, substeps=3, contact_check="strict",
                                     impact="unilateral", mu=mu))
    if gains is not None and [len(g) for g in gains] != [u.shape[1] for u in rec.u]:
        raise ValueError(f"replay: gains has {[len(g) for g in gains]} intervals per step, the "
                         f"recovery {[u.shape[1] for u in rec.u]}; compute them with "
                         "tracking_gains(rec)")
    lo, hi = default_limits().torque
    meas = plant.reset(theta0, dtheta0, "SSP")
    touchdowns, clipped = [], 0
    for j, (T, u) in enumerate(zip(rec.durations_s, rec.u, strict=True)):
        n, before, t, k_held = u.shape[1], meas.steps, 0.0, -1
        nodes = np.vstack((rec.theta[j], rec.dtheta[j]))
        while meas.steps == before and plant.fall is None and t < T + 0.1:
            k = min(int(t / (T / n)), n - 1)
            if k != k_held:  # an interval starts: its torques, with feedback if tracked
                held, k_held = u[:, k], k
                if gains is not None:
                    x = np.concatenate((meas.theta, meas.dtheta))
                    wanted = held - gains[j][k] @ (x - nodes[:, k])
                    held = np.clip(wanted, lo, hi)
                    clipped += int(np.any(held != wanted))
            meas = plant.step(held)
            t += dt
        if meas.steps == before:
            break
        touchdowns.append({"t_s": t, "planned_s": T, "phase": str(meas.phase)})
    out = {"touchdowns": touchdowns, "fall": None if plant.fall is None else plant.fall.reason,
           "min_vertical_reaction_n": plant.validity.min_vertical_reaction,
           "max_friction_ratio": plant.validity.max_friction_ratio,
           "contact_violations": dict(plant.validity.contact_violations)}
    if gains is not None:
        out["intervals_clipped"] = clipped  # feedback torques cut to +-300 N m
    if len(touchdowns) == len(rec.durations_s) and plant.fall is None:
        th, dth = np.asarray(meas.theta), np.asarray(meas.dtheta)
        y = np.array(model.casadi_function("nmpc_outputs")(th, dth, plant.p_true)).ravel()
        omega = math.sqrt(default_params().gravity / y[Y_COM_Y])
        out.update(end_capture_point_m=float(y[Y_COM_X] + y[Y_DCOM_X] / omega),
                   end_torso_rad=float(th[2]), end_torso_rate=float(dth[2]))
    return out


#: The recovery's constraint fields a study may set (``RecoverySpec``'s, not the robot's).
STUDY_FIELDS = ("steps", "n_intervals", "substeps", "duration", "mu", "normal_margin",
                "cop_margin", "hip_min", "torso_max_deg", "min_step", "end_torso_deg",
                "end_rate")


def pushed_state(scenario: dict) -> dict:
    """Run ``scenario`` (a closed-loop run with one Push) without its push up to the push's
    time and apply the push's jump (theta_3 and its rate, as the plant does): the state the
    recovery starts from (rad, rad/s), the phase then and the robot's spec fields (the
    scenario's ParameterMismatch, JointFriction in joint space and ConstantTorque in joint
    space; other disturbances raise ``ValueError`` naming the type)."""
    from biped_codegen import disturbances as dist
    from biped_codegen.scenarios import get_scenario, run_scenario

    resolved = get_scenario(scenario).disturbances  # the defaults of every field filled in
    pushes = [i for i, d in enumerate(resolved) if isinstance(d, dist.Push)]
    if len(pushes) != 1:
        raise ValueError(f"scenario {scenario.get('name')!r}: expected one Push disturbance, "
                         f"got {len(pushes)}")
    push = resolved[pushes[0]]
    robot: dict = {}
    for d in resolved:
        space = getattr(d, "space", "joint")
        if isinstance(d, dist.ParameterMismatch):
            robot.update(mass_scale=d.mass_scale, inertia_scale=d.inertia_scale,
                         com_scale=d.com_scale)
        elif isinstance(d, dist.JointFriction) and space == "joint":
            robot["friction"] = (d.k1, d.k2, d.smoothing)
        elif isinstance(d, dist.ConstantTorque) and space == "joint":
            robot["constant_torque"] = d.torque
        elif not isinstance(d, dist.Push):
            raise ValueError(f"scenario {scenario.get('name')!r}: disturbance "
                             f"{type(d).__name__} ({space} space) is not in the recovery's "
                             f"model")
    run = dict(scenario, disturbances=[d for i, d in enumerate(scenario["disturbances"])
                                       if i != pushes[0]],
               t_max=push.t + 1e-6)
    result = run_scenario(run)
    a = result.log.arrays()
    i = int(np.argmin(np.abs(a["t"] - push.t)))
    theta, dtheta = a["theta"][i].copy(), a["dtheta"][i].copy()
    theta[2] += math.radians(push.dtheta3_deg)
    dtheta[2] += push.ddtheta3
    return {"theta": theta, "dtheta": dtheta, "t_s": float(a["t"][i]),
            "phase": int(a["phase"][i]), "fell": bool(result.summary["fell"]),
            "push_rate": float(push.ddtheta3), "robot": robot}


def study_one(job: tuple[dict, dict]) -> dict:
    """One draw of a study (module-level for the parallel runner): ``job`` = (scenario,
    RecoverySpec fields of :data:`STUDY_FIELDS`). The pushed state, whether a recovery exists
    and, if so, its open-loop replay on the hybrid plant. Draws that fell before their push or
    were in double support at it are not studied (``studied`` False)."""
    scenario, fields = job
    state = pushed_state(scenario)
    row = {"name": scenario.get("name"), "push_rate": state["push_rate"],
           "push_t_s": state["t_s"], "studied": not state["fell"] and state["phase"] == 0}
    if not row["studied"]:
        row["why_not"] = "fell before the push" if state["fell"] else "double support at the push"
        return row
    spec = RecoverySpec(**state["robot"], **fields)
    rec = recover(spec, state["theta"], state["dtheta"])
    row.update(caught=rec.caught, status=rec.status, durations_s=rec.durations_s,
               step_x_m=rec.step_x_m, figures=rec.figures)
    if rec.caught:
        rp = replay(rec, state["theta"], state["dtheta"])
        tr = replay(rec, state["theta"], state["dtheta"], gains=tracking_gains(rec))
        row.update(replay=rp, replay_clean=_clean(rp), tracked=tr, tracked_clean=_clean(tr))
    else:
        row.update(replay_clean=False, tracked_clean=False)
    return row


def _clean(replayed: dict) -> bool:
    """Every step landed and nothing fell (:func:`replay`'s outcome)."""
    return replayed["fall"] is None and "end_capture_point_m" in replayed


def summarize(rows: list[dict]) -> dict:
    """Rates over the studied draws (95 % Wilson intervals): caught, and caught with a clean
    replay open loop and tracked; and the same by push rate (rad/s) in quarter bands from
    0.5. A row without ``tracked_clean`` (a study from before the tracking) counts as not
    tracked."""
    from biped_codegen.montecarlo import rate

    studied = [r for r in rows if r["studied"]]
    out = {"draws": len(rows), "studied": len(studied),
           "caught": rate(sum(r["caught"] for r in studied), len(studied)),
           "replay_clean": rate(sum(r["replay_clean"] for r in studied), len(studied)),
           "tracked_clean": rate(sum(r.get("tracked_clean", False) for r in studied),
                                 len(studied)),
           "by_push_rate": []}
    for lo in (0.5, 0.75, 1.0, 1.25):
        band = [r for r in studied if lo <= r["push_rate"] < lo + 0.25 or (
            lo == 1.25 and r["push_rate"] >= 1.5)]
        out["by_push_rate"].append({
            "rad_s": [lo, lo + 0.25], "n": len(band),
            "caught": sum(r["caught"] for r in band),
            "replay_clean": sum(r["replay_clean"] for r in band),
            "tracked_clean": sum(r.get("tracked_clean", False) for r in band)})
    return out


def read_draws(folder: str | Path, n: int | None = None) -> list[dict]:
    """The pushed draws' scenarios of a ``biped montecarlo`` folder (its montecarlo.json),
    the first ``n`` of them; ``ValueError`` naming the file when it is missing or its runs
    have no Push."""
    import json

    path = Path(folder) / "montecarlo.json"
    if not path.is_file():
        raise ValueError(f"--from: {path} not found; run `biped montecarlo --base ... --out "
                         f"{folder}` with a Push in its disturbances first")
    runs = json.loads(path.read_text())["runs"]
    scenarios = [r["scenario"] for r in runs[:n]]
    for sc in scenarios:
        if not any(d.get("type") == "Push" for d in sc.get("disturbances", [])):
            raise ValueError(f"--from: {path}: run {sc.get('name')!r} has no Push disturbance")
    return scenarios


@dataclass
class Study:
    """A study's outcome: the spec fields used, the :func:`summarize` figures, one row per
    draw (:func:`study_one`), where it ran and how long it took (s)."""

    fields: dict
    summary: dict
    rows: list[dict]
    workers: int
    wall_s: float
    source: str | None = None  # the Monte-Carlo folder the draws came from

    def to_dict(self) -> dict:
        """Plain data (JSON)."""
        return asdict(self)

    def table(self) -> str:
        """The summary as a markdown table (:func:`table`)."""
        return table(self.to_dict())

    def save(self, folder: str | Path) -> Path:
        """Write ``folder``/recovery.json atomically; returns its path."""
        import json

        from biped_codegen.outputs import write_atomic

        path = Path(folder) / "recovery.json"
        write_atomic(path, (json.dumps(self.to_dict(), indent=1) + "\n").encode())
        return path


def run_study(scenarios: list[dict], fields: dict | None = None, scheduler: str | None = None,
              workers: int | None = None, progress: Callable[[str], None] | None = None,
              journal: Path | None = None, source: str | None = None) -> Study:
    """:func:`study_one` for every scenario on the parallel runner (``journal``: resume an
    interrupted study, see :func:`~biped_codegen.parallel.run_jobs`); a bad field raises
    ``ValueError`` naming it before any run, a draw that raised ``RuntimeError``."""
    from biped_codegen.parallel import run_jobs

    fields = dict(fields or {})
    bad = sorted(set(fields) - set(STUDY_FIELDS))
    if bad:
        raise ValueError(f"--set {bad[0]}: not a recovery field; the fields: "
                         f"{', '.join(STUDY_FIELDS)}")
    RecoverySpec(**fields)  # a bad value raises here, before any run
    from biped_codegen.compiled import load_model

    load_model()  # the client's own library first: LibraryError (make codegen) if missing
    batch = run_jobs(study_one, [(sc, fields) for sc in scenarios], scheduler=scheduler,
                     workers=workers, progress=progress, label="draws", journal=journal)
    errors = [(sc.get("name"), o.error) for sc, o in zip(scenarios, batch.outcomes,
                                                         strict=True) if o.error]
    if errors:
        raise RuntimeError(f"{len(errors)} draws raised; the first, {errors[0][0]}: "
                           f"{errors[0][1]}")
    rows = [o.value for o in batch.outcomes]
    used = {**asdict(RecoverySpec(**fields)), **fields, "robot": "per draw, from its scenario"}
    return Study(used, summarize(rows), rows, batch.workers, batch.wall_s, source)


def table(result: dict) -> str:
    """The study's summary as a markdown table."""
    s = result["summary"]

    def pct(r):
        return (f"{r['count']} ({100 * r['rate']:.0f} %, {100 * r['ci_low']:.0f}–"
                f"{100 * r['ci_high']:.0f} %)" if r["n"] else "—")

    lines = [f"steps {result['fields']['steps']}; {s['studied']} of {s['draws']} draws "
             "studied (alive and in single support at their push)", "",
             "| push rate, rad/s | n | caught | replay clean, open loop | replay clean, "
             "tracked |", "|---|---|---|---|---|"]
    for b in s["by_push_rate"]:
        lines.append(f"| {b['rad_s'][0]:.2f}–{b['rad_s'][1]:.2f} | {b['n']} | {b['caught']} "
                     f"| {b['replay_clean']} | {b.get('tracked_clean', '—')} |")
    tracked = s.get("tracked_clean")
    lines.append(f"| all | {s['studied']} | {pct(s['caught'])} | {pct(s['replay_clean'])} "
                 f"| {pct(tracked) if tracked else '—'} |")
    return "\n".join(lines) + "\n"
