"""Shared NMPC machinery: the packed problem data, the prediction, and the terms.

Each NMPC decides the torques of its own joints over the horizon; the other joints' torques
are fixed (the latest plan). The prediction integrates the nominal model (RK4, two sub-steps
per interval) through ``casadi.external`` calls into the generated library, whose generated
Jacobians give the derivatives (of the ``*_fixed_p`` twins: no block for the parameters). A
problem is built once per (NMPC, phase); the state, plan and phase data are NLP parameters.
The solvers are in :mod:`biped_codegen.control.solvers`.

Terms of a problem: least-squares residuals ``r`` (cost r^T r), a smooth scalar ``c`` (the
linear-in-height terms of eq. 13), and soft constraints ``v <= 0`` (normalised by their
scale), penalised by rho * max(v, 0)^2 (as penalised slacks in the nlpsol formulation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from biped_codegen.compiled import CompiledModel
from biped_codegen.control.config import ControllerConfig
from biped_codegen.params import FIXED_P_SUFFIX, N_PARAMS

N_PRED_SUBSTEPS = 2  # RK4 sub-steps per prediction interval

#: The prediction's options, in ``controller.solver.options`` (defaults: today's graph).
#: substeps: RK4 sub-steps per interval; dynamics: "external" (casadi.external calls into the
#: library) or "inline" (the saved CasADi functions, the whole graph expanded to SX with CSE
#: across the horizon); jacobian: "auto" (CasADi's choice), "forward" or "reverse" mode.
PREDICTION_OPTIONS: dict[str, object] = {
    "prediction_substeps": N_PRED_SUBSTEPS,
    "prediction_dynamics": "external",
    "prediction_jacobian": "auto",
}
_PREDICTION_CHOICES = {"prediction_substeps": (1, 2, 3, 4),
                       "prediction_dynamics": ("external", "inline"),
                       "prediction_jacobian": ("auto", "forward", "reverse")}


def prediction_options(cfg: ControllerConfig) -> dict[str, object]:
    """The prediction's options from ``cfg.solver.options`` (the rest of that dict belongs
    to the solver), checked; defaults from :data:`PREDICTION_OPTIONS`."""
    out = dict(PREDICTION_OPTIONS)
    for key, value in cfg.solver.options.items():
        if key in out:
            if value not in _PREDICTION_CHOICES[key] or isinstance(value, bool):
                raise ValueError(f"controller.solver.options.{key}: expected one of "
                                 f"{', '.join(map(repr, _PREDICTION_CHOICES[key]))}, got "
                                 f"{value!r}")
            out[key] = value
    return out

#: Outputs of the generated ``nmpc_outputs`` (base-relative, m and m/s).
Y_COM_X, Y_COM_Y, Y_DCOM_X, Y_DCOM_Y, Y_HIP_X, Y_HIP_Y = range(6)
Y_TIP_X, Y_TIP_Y, Y_DTIP_X, Y_DTIP_Y = range(6, 10)


#: The parameter fields with controller.contact on, each 0 when not given to Layout.pack:
#: unload, 1 while the rear foot is unloaded for lift-off (DSP); rear_load0, its load at the
#: measured state under the last torques (N), where the unload ramp starts; stop_stage
#: (capture_stepping), 0 walking, 1 the last step, 2 the last step landed; unload_offset, how
#: much more than the nominal model the rear foot carries (N), from the lift-offs the ground
#: refused (contact.refusal_step); force_bias (contact.force_feedback), the feet's last
#: sensor reading minus the nominal model's forces there: base (Fx, Fy), rear (lam_x, lam_y),
#: N, and the ankle torque tau1, N m; load_share (contact.dsp_load_share), the static torques
#: that hold the measured DSP pose with the least sum of squares (N m, nominal model);
#: force_reading (contact.change_margin), the last reading itself, in force_bias's order.
CONTACT_FIELDS = {"unload": 1, "rear_load0": 1, "stop_stage": 1, "unload_offset": 1,
                  "force_bias": 5, "load_share": 5, "force_reading": 5}


@dataclass(frozen=True)
class Layout:
    """Offsets of the packed NLP parameter vector."""

    horizon: int
    contact: bool = False  # with controller.contact on: the unload flag

    @property
    def fields(self) -> dict[str, int]:
        extra = CONTACT_FIELDS if self.contact else {}
        return {
            "x0": 10,  # measured theta, dtheta
            "plan": 5 * self.horizon,  # torque plan, column k = interval k (N m)
            "p": N_PARAMS,  # nominal parameters
            "tau_hat": 5,  # disturbance estimate as joint torques (N m), 0 without observer
            "rear_rel": 1,  # rear foot x relative to the base foot (DSP), m
            "s_offset": 1,  # base_x - initial CoM x, m (x travelled = com_rel + s_offset)
            "step_length": 1,  # L of eq. 18, m
            "u_prev": 5,  # torques applied over the last interval (N m), for the rate term
            **extra,
        }

    @property
    def size(self) -> int:
        return sum(self.fields.values())

    def pack(self, **values) -> np.ndarray:
        out = np.zeros(self.size)
        i = 0
        for name, n in self.fields.items():
            v = np.asarray(values.get(name, 0.0) if name in CONTACT_FIELDS
                           else values[name], dtype=float)
            out[i : i + n] = v.ravel(order="F")
            i += n
        return out

    def span(self, name: str) -> slice:
        """Where field ``name`` lies in the packed vector."""
        i = 0
        for key, n in self.fields.items():
            if key == name:
                return slice(i, i + n)
            i += n
        raise KeyError(f"Layout: no field {name!r} (fields: {', '.join(self.fields)})")

    def unpack(self, P: ca.MX) -> dict[str, ca.MX]:
        out = {}
        i = 0
        for name, n in self.fields.items():
            out[name] = P[i : i + n]
            i += n
        return out


@dataclass
class Context:
    """Symbolic quantities available to the terms of an NMPC."""

    cfg: ControllerConfig
    dsp: bool
    theta: list[ca.MX]  # predicted theta at the end of intervals 1..N
    dtheta: list[ca.MX]
    y: list[ca.MX]  # nmpc_outputs at those states
    torques: ca.MX  # (5, N) torques over the horizon (own ones are decision variables)
    data: dict[str, ca.MX]
    forces: list[tuple[ca.MX, ca.MX]]  # (base, rear foot) ground forces at interval starts
    toe: float  # the nominal foot's extent in front of the ankle (FL of Fig. 2), m
    heel: float  # ... behind it, m
    #: the same at the end of each interval, still under u_k (N)
    forces_end: list[tuple[ca.MX, ca.MX]] = field(default_factory=list)
    y0: ca.MX | None = None  # nmpc_outputs at the measured state (unused nodes leave the graph)
    dt: float = 0.0  # the control interval, s

    def u(self, joints: Sequence[int]) -> ca.MX:
        """Applied torques of the given joints (0-based) over the horizon, as one vector."""
        return ca.vec(self.torques[list(joints), :])

    def energy_u(self, joints: Sequence[int]) -> ca.MX:
        """The torques the energy terms weigh: the applied ones plus the disturbance estimate,
        what the nominal robot would need (Fig. 3's reading: an exact estimate gives the
        nominal problem back)."""
        tau = ca.repmat(self.data["tau_hat"], 1, self.torques.shape[1])
        return ca.vec(self.torques[list(joints), :] + tau[list(joints), :])


@dataclass
class Terms:
    """Part of a cost: residuals ``r`` (cost r^T r), a scalar ``c``, soft constraints ``v``
    (each <= 0, normalised). Terms add up by concatenation and sum, in order."""

    r: list[ca.MX] = field(default_factory=list)
    c: ca.MX | float = 0.0
    v: list[ca.MX] = field(default_factory=list)

    def __add__(self, other: Terms) -> Terms:
        zero = isinstance(other.c, int | float) and other.c == 0  # adds no node to the graph
        return Terms(self.r + other.r, self.c if zero else self.c + other.c, self.v + other.v)


def per_step(ctx: Context, total: Terms, terms: Sequence[Callable[[Context, int], Terms]]
             ) -> Terms:
    """``total`` plus each of ``terms`` at every prediction step k, in the order step by step
    (the order of the residuals and soft constraints in the problem)."""
    for k in range(len(ctx.theta)):
        for term in terms:
            total = total + term(ctx, k)
    return total


def torque_rate(ctx: Context, own: Sequence[int]) -> Terms:
    """Departure ``w_torque_rate``: sqrt(w) (u_k - u_{k-1}) for the own joints, with u_{-1}
    the torques applied last (none at w = 0, the paper)."""
    w = ctx.cfg.departures.w_torque_rate
    if w <= 0:
        return Terms()
    torques = ctx.torques
    prev = ca.horzcat(ctx.data["u_prev"], torques[:, :-1])
    own = list(own)
    return Terms([math.sqrt(w) * ca.vec(torques[own, :] - prev[own, :])])


def soft_range(value, bounds: tuple[float, float] | tuple, scale: float) -> list:
    """Soft lo <= value <= hi as two normalised v <= 0 entries."""
    lo, hi = bounds
    return [(lo - value) / scale, (value - hi) / scale]


def joint_angles_mx(th: ca.MX) -> list[ca.MX]:
    """Table 2 joint angles q1..q5 (rad), as in biped_codegen.poses.joint_angles."""
    pi = math.pi
    return [pi / 2 - th[0], pi + th[0] - th[1], pi + th[1] - th[2], th[3] - th[2],
            pi + th[4] - th[3]]


def prediction_function(model: CompiledModel, cfg: ControllerConfig, name: str) -> ca.Function:
    """The generated function ``name`` as the prediction calls it: inlined (the saved SX
    function, ``prediction_dynamics = "inline"``) or ``casadi.external`` of its
    ``FIXED_P_SUFFIX`` twin, whose compiled Jacobian leaves out the parameters (data here)."""
    if prediction_options(cfg)["prediction_dynamics"] == "inline":
        return model.casadi_function(name)
    return model.external(name + FIXED_P_SUFFIX)


class Problem:
    """One NMPC for one phase: the prediction and the cost terms over decision variables =
    its joints' torques over the horizon. The solvers (control/solvers.py) use
    :attr:`objective`, :attr:`resjac`, :attr:`lb`, :attr:`ub` and :attr:`symbols`."""

    def __init__(
        self,
        name: str,
        own: Sequence[int],
        dsp: bool,
        terms: Callable[[Context], Terms],
        cfg: ControllerConfig,
        model: CompiledModel,
        dt: float,
        foot: tuple[float, float],
    ) -> None:
        """``dt``: the control interval (s); ``foot``: the nominal (heel, toe), m."""
        self.name = name
        self.own = tuple(own)
        self.dsp = dsp
        self.cfg = cfg
        n = cfg.paper.horizon
        self.layout = Layout(n, contact=cfg.contact.enabled)
        self.n_u = len(self.own) * n
        U = ca.MX.sym("U", self.n_u)
        P = ca.MX.sym("P", self.layout.size)
        d = self.layout.unpack(P)
        torques = self._torques(U, d["plan"], n)
        thetas, dthetas, ys, forces, forces_end = self._predict(model, d, torques, dt)
        outputs = prediction_function(model, cfg, "nmpc_outputs")
        y0 = outputs(d["x0"][:5], d["x0"][5:], d["p"])
        ctx = Context(cfg, dsp, thetas, dthetas, ys, torques, d, forces, toe=foot[1],
                      heel=foot[0], forces_end=forces_end, y0=y0, dt=dt)
        t = terms(ctx) + torque_rate(ctx, self.own)
        if cfg.contact.enabled:
            from biped_codegen.control import contact

            t = t + contact.terms(ctx)
        r_main = ca.vertcat(*t.r) if t.r else ca.MX(0, 1)
        v = ca.vertcat(*t.v) if t.v else ca.MX(0, 1)
        c = ca.MX(t.c) if not isinstance(t.c, ca.MX) else t.c
        r_all = ca.vertcat(r_main, math.sqrt(cfg.soft.rho) * ca.fmax(v, 0))
        self.objective = ca.Function(f"{name}_f", [U, P], [ca.sumsqr(r_all) + c])
        self.resjac = ca.Function(
            f"{name}_resjac", [U, P], [r_all, self._jacobian(r_all, U), c, ca.gradient(c, U)]
        )
        self.predict = ca.Function(
            f"{name}_predict", [U, P], [ca.horzcat(*ys), ca.horzcat(*thetas)]
        )
        #: (U, P, least-squares residuals, scalar cost, soft constraints v <= 0)
        self.symbols = (U, P, r_main, c, v)
        lo, hi = cfg.paper.limits.torque
        self.lb = np.full(self.n_u, lo)
        self.ub = np.full(self.n_u, hi)

    def _torques(self, U: ca.MX, plan: ca.MX, n: int) -> ca.MX:
        """(5, N) torques over the horizon: own rows from U (joint-fastest per interval), the
        others from the plan."""
        plan = ca.reshape(plan, 5, n)
        rows = []
        for j in range(5):
            if j in self.own:
                i = self.own.index(j)
                rows.append(ca.reshape(U[i :: len(self.own)], 1, n))
            else:
                rows.append(plan[j, :])
        return ca.vertcat(*rows)

    def _predict(self, model: CompiledModel, d: dict, torques: ca.MX, dt: float):
        """RK4 over the horizon on the nominal model of the phase plus the estimate: predicted
        theta, dtheta, nmpc_outputs at the end of each interval and the ground forces at its
        start and at its end (under u_k; unused nodes leave the graph)."""
        opts = prediction_options(self.cfg)
        n_sub = int(opts["prediction_substeps"])  # type: ignore[call-overload]
        accel = prediction_function(model, self.cfg,
                                    "dsp_dynamics" if self.dsp else "forward_dynamics")
        outputs = prediction_function(model, self.cfg, "nmpc_outputs")
        reaction = prediction_function(model, self.cfg, "base_reaction")
        p = d["p"]
        hh = dt / n_sub

        def split(a):
            """(accelerations, rear-foot force) of one dynamics call (SSP: no rear force)."""
            return (a[0], a[1]) if isinstance(a, (list, tuple)) else (a, ca.MX.zeros(2))

        def f(z, a):
            """The state derivative at z from that state's dynamics call a."""
            return ca.vertcat(z[5:], split(a)[0])

        def contact(z, a):
            """(ground force on the base foot, on the rear foot) at state z, N, from that
            state's dynamics call a."""
            ddth, lam = split(a)
            return reaction(z[:5], z[5:], ddth, lam, p), lam

        x = d["x0"]
        thetas, dthetas, ys, forces, forces_end = [], [], [], [], []
        for k in range(torques.shape[1]):
            uk = torques[:, k] + d["tau_hat"]
            a0 = accel(x[:5], x[5:], uk, p)  # RK4's first stage and the start's forces share it
            forces.append(contact(x, a0))  # at the start of interval k, under u_k
            for s in range(n_sub):
                k1 = f(x, a0 if s == 0 else accel(x[:5], x[5:], uk, p))
                z2 = x + hh / 2 * k1
                k2 = f(z2, accel(z2[:5], z2[5:], uk, p))
                z3 = x + hh / 2 * k2
                k3 = f(z3, accel(z3[:5], z3[5:], uk, p))
                z4 = x + hh * k3
                k4 = f(z4, accel(z4[:5], z4[5:], uk, p))
                x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            thetas.append(x[:5])
            dthetas.append(x[5:])
            ys.append(outputs(x[:5], x[5:], p))
            forces_end.append(contact(x, accel(x[:5], x[5:], uk, p)))
        return thetas, dthetas, ys, forces, forces_end

    def _jacobian(self, r: ca.MX, U: ca.MX) -> ca.MX:
        """dr/dU in the mode the prediction options name ("auto": CasADi's choice)."""
        mode = prediction_options(self.cfg)["prediction_jacobian"]
        if mode == "auto":
            return ca.jacobian(r, U)
        return ca.jacobian(r, U, {"allow_reverse": mode == "reverse",
                                  "allow_forward": mode == "forward"})

    def jit_functions(self) -> list[ca.Function]:
        """The objective and the residual/Jacobian function with dense outputs, for C."""
        U, P = self.symbols[0], self.symbols[1]
        r, J, c, gc = self.resjac(U, P)
        fns = [
            ca.Function(self.objective.name(), [U, P], [self.objective(U, P)], ["U", "P"],
                        ["f"]),
            ca.Function(self.resjac.name(), [U, P],
                        [ca.densify(r), ca.densify(J), ca.densify(c), ca.densify(gc)],
                        ["U", "P"], ["r", "J", "c", "grad_c"]),
        ]
        return fns

    @property
    def jit_expand(self) -> bool:
        """Whether :meth:`jit_functions` are expanded to one SX graph with CSE before C is
        generated (the inlined prediction; done by ``jit`` only when not cached)."""
        return prediction_options(self.cfg)["prediction_dynamics"] == "inline"
