"""Shared NMPC machinery: the prediction, the packed problem data, and the solvers.

Each NMPC decides the torques of its own joints over the horizon; the other joints' torques
are fixed (the latest plan). The prediction integrates the nominal model (RK4, two sub-steps
per interval) through ``casadi.external`` calls into the generated library, whose generated
Jacobians give the derivatives. A problem is built once per (NMPC, phase); the state, plan
and phase data are NLP parameters.

Terms of a problem: least-squares residuals ``r`` (cost r^T r), a smooth scalar ``c`` (the
linear-in-height terms of eq. 13), and soft constraints ``v <= 0`` (normalised by their
scale), penalised by rho * max(v, 0)^2 — as penalised slacks in the nlpsol formulation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from biped_codegen.compiled import CompiledModel
from biped_codegen.control.config import ControllerConfig
from biped_codegen.params import N_PARAMS

N_PRED_SUBSTEPS = 2  # RK4 sub-steps per prediction interval

#: Outputs of the generated ``nmpc_outputs`` (base-relative, m and m/s).
Y_COM_X, Y_COM_Y, Y_DCOM_X, Y_DCOM_Y, Y_HIP_X, Y_HIP_Y = range(6)
Y_TIP_X, Y_TIP_Y, Y_DTIP_X, Y_DTIP_Y = range(6, 10)


@dataclass(frozen=True)
class Layout:
    """Offsets of the packed NLP parameter vector."""

    horizon: int

    @property
    def fields(self) -> dict[str, int]:
        return {
            "x0": 10,  # measured theta, dtheta
            "plan": 5 * self.horizon,  # torque plan, column k = interval k (N m)
            "p": N_PARAMS,  # nominal parameters
            "tau_hat": 5,  # disturbance estimate as joint torques (N m), 0 without observer
            "rear_rel": 1,  # rear foot x relative to the base foot (DSP), m
            "s_offset": 1,  # base_x - initial CoM x, m (x travelled = com_rel + s_offset)
            "step_length": 1,  # L of eq. 18, m
            "u_prev": 5,  # torques applied over the last interval (N m), for the rate term
        }

    @property
    def size(self) -> int:
        return sum(self.fields.values())

    def pack(self, **values) -> np.ndarray:
        out = np.zeros(self.size)
        i = 0
        for name, n in self.fields.items():
            v = np.asarray(values[name], dtype=float)
            out[i : i + n] = v.ravel(order="F")
            i += n
        return out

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

    def u(self, joints: Sequence[int]) -> ca.MX:
        """Applied torques of the given joints (0-based) over the horizon, as one vector."""
        return ca.vec(self.torques[list(joints), :])

    def energy_u(self, joints: Sequence[int]) -> ca.MX:
        """The torques the energy terms weigh: with ``energy_of = "nominal"`` the applied ones
        plus the disturbance estimate (what the nominal robot would need: Fig. 3's reading,
        so an exact estimate gives the nominal problem back), else the applied ones."""
        if self.cfg.energy_of == "nominal":
            tau = ca.repmat(self.data["tau_hat"], 1, self.torques.shape[1])
            return ca.vec(self.torques[list(joints), :] + tau[list(joints), :])
        return self.u(joints)


@dataclass
class Terms:
    r: list[ca.MX]
    c: ca.MX | float
    v: list[ca.MX]

    def __add__(self, other: Terms) -> Terms:
        return Terms(self.r + other.r, self.c + other.c, self.v + other.v)


def torque_rate_terms(torques: ca.MX, u_prev: ca.MX, own: Sequence[int], w: float) -> Terms:
    """sqrt(w) (u_k - u_{k-1}) for the own joints, with u_{-1} the torques applied last."""
    prev = ca.horzcat(u_prev, torques[:, :-1])
    own = list(own)
    return Terms([math.sqrt(w) * ca.vec(torques[own, :] - prev[own, :])], 0.0, [])


def soft_range(value, bounds: tuple[float, float] | tuple, scale: float) -> list:
    """Soft lo <= value <= hi as two normalised v <= 0 entries."""
    lo, hi = bounds
    return [(lo - value) / scale, (value - hi) / scale]


def joint_angles_mx(th: ca.MX) -> list[ca.MX]:
    """Table 2 joint angles q1..q5 (rad), as in biped_codegen.poses.joint_angles."""
    pi = math.pi
    return [pi / 2 - th[0], pi + th[0] - th[1], pi + th[1] - th[2], th[3] - th[2],
            pi + th[4] - th[3]]


@dataclass
class SolveInfo:
    status: str  # "converged", "max_iter", "failed: ..."
    iterations: int
    objective: float
    seconds: float

    @property
    def failed(self) -> bool:
        return self.status.startswith("failed")


class Problem:
    """One NMPC for one phase: decision variables = its joints' torques over the horizon."""

    def __init__(
        self,
        name: str,
        own: Sequence[int],
        dsp: bool,
        terms: Callable[[Context], Terms],
        cfg: ControllerConfig,
        model: CompiledModel,
    ) -> None:
        self.name = name
        self.own = tuple(own)
        self.dsp = dsp
        self.cfg = cfg
        n = cfg.horizon
        self.layout = Layout(n)
        self.n_u = len(self.own) * n
        U = ca.MX.sym("U", self.n_u)
        P = ca.MX.sym("P", self.layout.size)
        d = self.layout.unpack(P)
        accel = model.external("dsp_dynamics" if dsp else "forward_dynamics")
        outputs = model.external("nmpc_outputs")
        plan = ca.reshape(d["plan"], 5, n)
        rows = []
        for j in range(5):
            if j in self.own:
                i = self.own.index(j)
                rows.append(ca.reshape(U[i :: len(self.own)], 1, n))
            else:
                rows.append(plan[j, :])
        torques = ca.vertcat(*rows)  # (5, N); U is ordered joint-fastest per interval
        p = d["p"]
        hh = cfg.dt / N_PRED_SUBSTEPS

        def f(z, u):
            a = accel(z[:5], z[5:], u, p)
            return ca.vertcat(z[5:], a[0] if isinstance(a, (list, tuple)) else a)

        reaction = model.external("base_reaction")

        def contact(z, u):
            """(ground force on the base foot, on the rear foot) at state z under u, N."""
            a = accel(z[:5], z[5:], u, p)
            ddth, lam = (a[0], a[1]) if isinstance(a, (list, tuple)) else (a, ca.MX.zeros(2))
            return reaction(z[:5], z[5:], ddth, lam, p), lam

        x = d["x0"]
        thetas, dthetas, ys, forces = [], [], [], []
        for k in range(n):
            uk = torques[:, k] + d["tau_hat"]
            forces.append(contact(x, uk))  # at the start of interval k, under u_k
            for _ in range(N_PRED_SUBSTEPS):
                k1 = f(x, uk)
                k2 = f(x + hh / 2 * k1, uk)
                k3 = f(x + hh / 2 * k2, uk)
                k4 = f(x + hh * k3, uk)
                x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            thetas.append(x[:5])
            dthetas.append(x[5:])
            ys.append(outputs(x[:5], x[5:], p))
        ctx = Context(cfg, dsp, thetas, dthetas, ys, torques, d, forces)
        t = terms(ctx)
        if cfg.w_torque_rate > 0:
            t = t + torque_rate_terms(torques, d["u_prev"], self.own, cfg.w_torque_rate)
        r_main = ca.vertcat(*t.r) if t.r else ca.MX(0, 1)
        v = ca.vertcat(*t.v) if t.v else ca.MX(0, 1)
        c = ca.MX(t.c) if not isinstance(t.c, ca.MX) else t.c
        r_all = ca.vertcat(r_main, math.sqrt(cfg.rho) * ca.fmax(v, 0))
        self.objective = ca.Function(f"{name}_f", [U, P], [ca.sumsqr(r_all) + c])
        self.resjac = ca.Function(
            f"{name}_resjac", [U, P], [r_all, ca.jacobian(r_all, U), c, ca.gradient(c, U)]
        )
        self.predict = ca.Function(
            f"{name}_predict", [U, P], [ca.horzcat(*ys), ca.horzcat(*thetas)]
        )
        self._sym = (U, P, r_main, c, v)
        self._nlp = None
        self._c_resjac = self._c_objective = None
        lo, hi = cfg.limits.torque
        self.lb = np.full(self.n_u, lo)
        self.ub = np.full(self.n_u, hi)

    def jit_functions(self) -> list[ca.Function]:
        """The objective and the residual/Jacobian function with dense outputs, for C."""
        U, P = self._sym[0], self._sym[1]
        r, J, c, gc = self.resjac(U, P)
        return [
            ca.Function(self.objective.name(), [U, P], [self.objective(U, P)], ["U", "P"],
                        ["f"]),
            ca.Function(self.resjac.name(), [U, P],
                        [ca.densify(r), ca.densify(J), ca.densify(c), ca.densify(gc)],
                        ["U", "P"], ["r", "J", "c", "grad_c"]),
        ]

    def attach_compiled(self, functions: dict) -> None:
        """Use compiled C versions (from :mod:`biped_codegen.control.jit`) of those functions."""
        self._c_objective = functions[self.objective.name()]
        self._c_resjac = functions[self.resjac.name()]

    def _f(self, U: np.ndarray, P: np.ndarray) -> float:
        if self._c_objective is not None:
            return float(self._c_objective(U, P, check=False)[0][0])
        return float(self.objective(U, P))

    def _rj(self, U: np.ndarray, P: np.ndarray):
        if self._c_resjac is not None:
            r, J, c, gc = self._c_resjac(U, P, check=False)
            return r, J, float(c[0]), gc
        r, J, c, gc = self.resjac(U, P)
        return (np.asarray(r).ravel(), np.asarray(J), float(c), np.asarray(gc).ravel())

    # -- solvers ------------------------------------------------------------------------------
    def solve(self, U0: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        t0 = time.perf_counter()
        if self.cfg.solver == "gauss-newton":
            U, status, it, fval = self._gauss_newton(U0, P)
        else:
            U, status, it, fval = self._nlpsol(U0, P)
        return U, SolveInfo(status, it, fval, time.perf_counter() - t0)

    def _gauss_newton(self, U0, P):
        """Box-constrained Gauss-Newton with an Armijo line search on the true objective."""
        cfg = self.cfg
        U = np.clip(U0, self.lb, self.ub)
        F = self._f(U, P)
        if not math.isfinite(F):
            return U, "failed: non-finite objective at the warm start", 0, F
        status = "max_iter"
        it = 0
        for it in range(1, cfg.max_iter + 1):
            r, J, c, gc = self._rj(U, P)
            g = 2.0 * J.T @ r + gc
            H = 2.0 * J.T @ J
            H[np.diag_indices_from(H)] += 1e-9 * (1.0 + np.trace(H) / len(H))
            d = box_qp(H, g, self.lb - U, self.ub - U)
            slope = float(g @ d)
            if not np.all(np.isfinite(d)):
                return U, "failed: non-finite step", it, F
            if slope >= 0 or np.max(np.abs(d)) < cfg.tol:
                status = "converged"
                break
            step = 1.0
            while step > 1e-3:
                U_try = U + step * d
                F_try = self._f(U_try, P)
                if math.isfinite(F_try) and F_try <= F + 1e-4 * step * slope:
                    break
                step *= 0.5
            else:
                status = "converged"  # no descent along the GN direction: stationary
                break
            U, F = U_try, F_try
            if np.max(np.abs(step * d)) < cfg.tol:
                status = "converged"
                break
        return U, status, it, F

    def _nlpsol(self, U0, P):
        if self._nlp is None:
            U, Pm, r_main, c, v = self._sym
            S = ca.MX.sym("S", v.shape[0])
            z = ca.vertcat(U, S)
            f = ca.sumsqr(r_main) + c + self.cfg.rho * ca.sumsqr(S)
            opts = {"print_time": False}
            if self.cfg.solver == "ipopt":
                opts["ipopt"] = {"print_level": 0, "sb": "yes", "max_iter": 100,
                                 "tol": 1e-6, "hessian_approximation": "limited-memory"}
            else:
                opts.update({"qpsol": "qrqp", "print_header": False, "print_iteration": False,
                             "print_status": False, "hessian_approximation": "limited-memory",
                             "qpsol_options": {"print_iter": False, "print_header": False,
                                               "error_on_fail": False},
                             "max_iter": self.cfg.max_iter, "error_on_fail": False})
            opts.update(self.cfg.solver_options)
            self._nlp = ca.nlpsol(f"{self.name}_nlp", self.cfg.solver,
                                  {"x": z, "p": Pm, "f": f, "g": v - S}, opts)
            self._nv = v.shape[0]
            self._vfun = ca.Function("v", [U, Pm], [v])
        U0 = np.clip(U0, self.lb, self.ub)
        s0 = np.maximum(np.asarray(self._vfun(U0, P)).ravel(), 0.0)
        lbx = np.concatenate((self.lb, np.zeros(self._nv)))
        ubx = np.concatenate((self.ub, np.full(self._nv, np.inf)))
        sol = self._nlp(x0=np.concatenate((U0, s0)), p=P, lbx=lbx, ubx=ubx,
                        lbg=-np.inf, ubg=0.0)
        stats = self._nlp.stats()
        U = np.asarray(sol["x"]).ravel()[: self.n_u]
        fval = float(sol["f"])
        ok = stats.get("success", False) and np.all(np.isfinite(U))
        status = "converged" if ok else f"failed: {stats.get('return_status', 'unknown')}"
        return U, status, int(stats.get("iter_count", 0)), fval


def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """min 1/2 d^T H d + g^T d subject to lo <= d <= hi (H positive definite), by an
    active-set iteration on the bounds (exact for these few variables)."""
    n = len(g)
    d = np.clip(-g / np.diag(H), lo, hi)
    active = np.zeros(n, dtype=bool)
    for _ in range(3 * n + 3):
        grad = H @ d + g
        at_lo = (d <= lo) & (grad > 0)
        at_hi = (d >= hi) & (grad < 0)
        new_active = at_lo | at_hi
        free = ~new_active
        d_new = d.copy()
        if free.any():
            rhs = -(g[free] + H[np.ix_(free, new_active)] @ d[new_active])
            d_new[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        d_new = np.clip(d_new, lo, hi)
        if np.array_equal(new_active, active) and np.allclose(d_new, d, atol=1e-12, rtol=0):
            return d_new
        active, d = new_active, d_new
    return d
