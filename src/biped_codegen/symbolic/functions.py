"""Named CasADi functions built from the sympy model: what the code generator emits.

``nmpc_outputs`` rows: CoM (x, y), CoM velocity (x, y), hip (x, y), swing tip (x, y), swing-tip
velocity (x, y), all relative to the base foot (m, m/s).

Each function's inputs and outputs are named (the names appear in CasADi's errors and in the
loader). Physical parameters are always the input ``p``; nothing physical is baked in.
Grouped by output file so the C compiles in parallel and a change recompiles only its group.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import sympy as sp

from biped_codegen.params import FIXED_P_SUFFIX, N_LINKS, N_PARAMS
from biped_codegen.symbolic.derive import POINT_NAMES, SymbolicModel, derive

#: Sub-steps integrated by one call of the ``*_steps`` functions (zero step sizes pad).
N_SUBSTEPS = 60

_CASADI_MODULE = {"sin": ca.sin, "cos": ca.cos, "sqrt": ca.sqrt, "Abs": ca.fabs}


def _to_casadi(
    exprs: Sequence[sp.Expr], pairs: Sequence[tuple[sp.Matrix, ca.SX]]
) -> list[ca.SX]:
    """Evaluate sympy expressions on CasADi SX symbols, sharing subexpressions (sympy CSE)."""
    syms = [s for m, _ in pairs for s in m]
    vals = [x[i] for _, x in pairs for i in range(x.numel())]
    f = sp.lambdify(syms, list(exprs), modules=[_CASADI_MODULE], cse=True)
    return [ca.SX(v) for v in f(*vals)]


def spd_solve(A: ca.SX, B: ca.SX) -> ca.SX:
    """A^-1 B for a symmetric positive definite A by an LDL^T factorisation (no square roots,
    no pivoting needed), written out symbolically; B may have several columns."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        d[j] = A[j, j] - sum((L[j][k] ** 2 * d[k] for k in range(j)), ca.SX(0))
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] * d[k] for k in range(j)), ca.SX(0))) / d[j]
    cols = []
    for c in range(B.shape[1]):
        z = [None] * n
        for i in range(n):  # L z = b
            z[i] = B[i, c] - sum((L[i][k] * z[k] for k in range(i)), ca.SX(0))
        x = [None] * n
        for i in reversed(range(n)):  # D L^T x = z
            x[i] = z[i] / d[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), ca.SX(0))
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def _solve2(A: ca.SX, b: ca.SX) -> ca.SX:
    """A^-1 b for a 2x2 A (Cramer's rule)."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return ca.vertcat(A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]) / det


def _mat(exprs: list[ca.SX], rows: int, cols: int) -> ca.SX:
    """Row-major list -> (rows, cols) SX."""
    return ca.vertcat(*[ca.horzcat(*exprs[r * cols : (r + 1) * cols]) for r in range(rows)])


class _Builder:
    """Holds the symbols and the model in CasADi form."""

    def __init__(self, model: SymbolicModel) -> None:
        self.m = model
        self.theta = ca.SX.sym("theta", N_LINKS)
        self.dtheta = ca.SX.sym("dtheta", N_LINKS)
        self.ddtheta = ca.SX.sym("ddtheta", N_LINKS)
        self.u = ca.SX.sym("u", N_LINKS)
        self.p = ca.SX.sym("p", N_PARAMS)
        self.lam = ca.SX.sym("lam", 2)
        pairs = [(model.theta, self.theta), (model.dtheta, self.dtheta), (model.p, self.p)]
        blocks: dict[str, tuple[sp.Matrix, int, int]] = {
            "D": (model.D, 5, 5),
            "H": (model.H, 5, 5),
            "G": (model.G, 5, 1),
            "J_tip": (model.J_tip, 2, 5),
            "Jd_tip": (model.Jdot_tip_dtheta, 2, 1),
            "J_com": (model.J_com, 2, 5),
            "Jd_com": (model.Jdot_com_dtheta, 2, 1),
            "K": (sp.Matrix([model.kinetic]), 1, 1),
            "V": (sp.Matrix([model.potential]), 1, 1),
        }
        for name in POINT_NAMES:
            blocks["pt_" + name] = (model.points[name], 2, 1)
        flat: list[sp.Expr] = []
        spans = {}
        for name, (mat, r, c) in blocks.items():
            spans[name] = (len(flat), r, c)
            flat.extend(mat[i, j] for i in range(r) for j in range(c))
        # cos(th_i - th_j) -> products of sin/cos of single angles: 10 trig evaluations shared
        # by every entry instead of one per angle pair.
        flat = [sp.expand_trig(e) for e in flat]
        values = _to_casadi(flat, pairs)
        self.x: dict[str, ca.SX] = {
            name: _mat(values[s : s + r * c], r, c) for name, (s, r, c) in spans.items()
        }
        self.R = ca.DM(sp.matrix2numpy(model.R, dtype=float))

    # -- derived quantities (CasADi expressions in the current symbols) ---------------------
    def bias(self) -> ca.SX:
        return ca.mtimes(self.x["H"], self.dtheta) + self.x["G"]

    def generalized_force(self, u: ca.SX) -> ca.SX:
        return ca.mtimes(self.R.T, u)

    def ssp_accel(self, q: ca.SX) -> ca.SX:
        """theta'' for the generalized force q (SSP, eq. 1)."""
        return spd_solve(self.x["D"], q - self.bias())

    def dsp_accel(self, q: ca.SX, rhs2: ca.SX) -> tuple[ca.SX, ca.SX]:
        """(theta'', lambda) for eq. 3 with J theta'' = rhs2 (rhs2 = -Jdot theta' when exact).

        By the Schur complement on D (SPD): CasADi's symbolic solve is QR without pivoting,
        which on the 7x7 saddle-point matrix lost accuracy near singular poses (1e-10 relative
        at condition 1e6); the 5x5 and 2x2 solves here stay at 1e-13.
        """
        D, J = self.x["D"], self.x["J_tip"]
        sol = spd_solve(D, ca.horzcat(q - self.bias(), J.T))
        a0, DJ = sol[:, 0], sol[:, 1:]
        lam = _solve2(ca.mtimes(J, DJ), rhs2 - ca.mtimes(J, a0))
        return a0 + ca.mtimes(DJ, lam), lam


def _friction(b: _Builder, fric: ca.SX) -> ca.SX:
    """Generalized friction force on theta: -(K1 tanh(w/v) + K2 w), w the joint rates.

    fric = (K1 [N m], K2 [N m s/rad], v [rad/s] tanh smoothing, literal in {0, 1}); with
    literal = 0 the rates are the relative joint rates phi' = R theta' and the torque enters as
    R^T tau; with literal = 1 the paper's printed reading, on the absolute rates theta'.
    """
    k1, k2, v, literal = fric[0], fric[1], fric[2], fric[3]
    w_joint = ca.mtimes(b.R, b.dtheta)
    tau_joint = -(k1 * ca.tanh(w_joint / v) + k2 * w_joint)
    tau_abs = -(k1 * ca.tanh(b.dtheta / v) + k2 * b.dtheta)
    return (1 - literal) * ca.mtimes(b.R.T, tau_joint) + literal * tau_abs


def _rk4(f, x: ca.SX, h: ca.SX) -> ca.SX:
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def fixed_parameters(f: ca.Function) -> tuple[ca.Function, ca.Function]:
    """``f`` (an SX function whose input ``p`` is the parameter vector) as ``<name>_fixed_p``,
    and that function's Jacobian ``jac_<name>_fixed_p`` (what ``casadi.external`` looks up)
    with the blocks with respect to ``p`` structurally zero: exact for an NLP in which ``p``
    is data, not for derivatives with respect to the parameters (use ``f`` for those)."""
    ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = f.call(ins)
    g = ca.Function(f.name() + FIXED_P_SUFFIX, ins, outs, f.name_in(), f.name_out())
    full = g.jacobian()  # the names and shapes casadi.external expects
    extra = [ca.SX.sym(full.name_in(i), full.sparsity_in(i))
             for i in range(len(ins), full.n_in())]
    blocks = []
    for o in range(g.n_out()):
        for i in range(g.n_in()):
            shape = full.sparsity_out(len(blocks)).shape
            blocks.append(ca.SX(*shape) if g.name_in(i) == "p"
                          else ca.reshape(ca.jacobian(ca.vec(outs[o]), ca.vec(ins[i])), *shape))
    jac = ca.Function(full.name(), [*ins, *extra], blocks, full.name_in(), full.name_out())
    return g, jac


def build_functions(model: SymbolicModel | None = None) -> dict[str, list[ca.Function]]:
    """All generated functions, grouped by the C file they go to."""
    b = _Builder(model or derive())
    th, dth, ddth, u, p, lam = b.theta, b.dtheta, b.ddtheta, b.u, b.p, b.lam
    x = b.x
    q = b.generalized_force(u)

    ddth_ssp = b.ssp_accel(q)
    ddth_dsp, lam_dsp = b.dsp_accel(q, -x["Jd_tip"])
    # eq. 5: impulse Lambda with D (dtheta+ - dtheta-) = J^T Lambda and J dtheta+ = 0.
    D, J = x["D"], x["J_tip"]
    DinvJT = spd_solve(D, J.T)
    impulse = -_solve2(ca.mtimes(J, DinvJT), ca.mtimes(J, dth))
    dth_plus = dth + ca.mtimes(DinvJT, impulse)
    total_mass = ca.sum1(p[5:10])
    a_com = ca.mtimes(x["J_com"], ddth) + x["Jd_com"]
    # Ground force on the base foot: M (a_com - g) minus the force lam at the other foot.
    base_force = total_mass * (a_com + ca.vertcat(0, p[20])) - lam
    points = ca.horzcat(*[x["pt_" + n] for n in POINT_NAMES])

    def F(name, ins, outs, names_in, names_out):  # noqa: N802 - mirrors ca.Function
        return ca.Function(name, ins, [ca.densify(o) for o in outs], names_in, names_out)

    dynamics = [
        F("D", [th, p], [x["D"]], ["theta", "p"], ["D"]),
        F("H", [th, dth, p], [x["H"]], ["theta", "dtheta", "p"], ["H"]),
        F("G", [th, p], [x["G"]], ["theta", "p"], ["G"]),
        F("bias", [th, dth, p], [b.bias()], ["theta", "dtheta", "p"], ["bias"]),
        F(
            "forward_dynamics",
            [th, dth, u, p],
            [ddth_ssp],
            ["theta", "dtheta", "u", "p"],
            ["ddtheta"],
        ),
        F(
            "dsp_dynamics",
            [th, dth, u, p],
            [ddth_dsp, lam_dsp],
            ["theta", "dtheta", "u", "p"],
            ["ddtheta", "lam"],
        ),
        F(
            "impact",
            [th, dth, p],
            [dth_plus, impulse],
            ["theta", "dtheta", "p"],
            ["dtheta_plus", "impulse"],
        ),
        F(
            "base_reaction",
            [th, dth, ddth, lam, p],
            [base_force],
            ["theta", "dtheta", "ddtheta", "lam", "p"],
            ["force"],
        ),
        F("energy", [th, dth, p], [x["K"], x["V"]], ["theta", "dtheta", "p"], ["K", "V"]),
    ]
    kinematics = [
        F("points", [th, p], [points], ["theta", "p"], ["points"]),
        F(
            "com_velocity",
            [th, dth, p],
            [ca.mtimes(x["J_com"], dth)],
            ["theta", "dtheta", "p"],
            ["v"],
        ),
        F("tip_jacobian", [th, p], [x["J_tip"]], ["theta", "p"], ["J"]),
        F("tip_bias", [th, dth, p], [x["Jd_tip"]], ["theta", "dtheta", "p"], ["Jdot_dtheta"]),
    ]

    # Plant integrators: one RK4 step, and N_SUBSTEPS of them (step sizes as an input row,
    # zeros pad a shorter interval). State xs = (theta, dtheta).
    xs = ca.SX.sym("x", 2 * N_LINKS)
    fric = ca.SX.sym("fric", 4)
    contact = ca.SX.sym("contact", 2)
    stab = ca.SX.sym("stab", 1)
    h = ca.SX.sym("h")
    q_total = q + _friction(b, fric)

    def rhs_fn(expr_ddth: ca.SX, extra: list[ca.SX]) -> ca.Function:
        ode = ca.vertcat(dth, expr_ddth)
        return ca.Function("rhs", [th, dth, u, p, fric, *extra], [ode])

    rhs_ssp = rhs_fn(b.ssp_accel(q_total), [])
    # Baumgarte: J theta'' = -Jdot theta' - 2 a J theta' - a^2 (tip - contact), a = stab [1/s].
    tip_err = x["pt_swing_tip"] - contact
    rhs2 = -x["Jd_tip"] - 2 * stab * ca.mtimes(J, dth) - stab**2 * tip_err
    ddth_dsp_stab, lam_stab = b.dsp_accel(q_total, rhs2)
    rhs_dsp = rhs_fn(ddth_dsp_stab, [contact, stab])

    def f_ssp(z):
        return rhs_ssp(z[:N_LINKS], z[N_LINKS:], u, p, fric)

    def f_dsp(z):
        return rhs_dsp(z[:N_LINKS], z[N_LINKS:], u, p, fric, contact, stab)

    ssp_step = F(
        "ssp_step",
        [xs, u, p, fric, h],
        [_rk4(f_ssp, xs, h)],
        ["x", "u", "p", "fric", "h"],
        ["x_next"],
    )
    dsp_step = F(
        "dsp_step",
        [xs, u, p, fric, contact, stab, h],
        [_rk4(f_dsp, xs, h)],
        ["x", "u", "p", "fric", "contact", "stab", "h"],
        ["x_next"],
    )
    # Accelerations and tip force with friction, for logging the plant's truth.
    plant_accel = [
        F(
            "ssp_accel_total",
            [th, dth, u, p, fric],
            [b.ssp_accel(q_total)],
            ["theta", "dtheta", "u", "p", "fric"],
            ["ddtheta"],
        ),
        F(
            "dsp_accel_total",
            [th, dth, u, p, fric, contact, stab],
            [ddth_dsp_stab, lam_stab],
            ["theta", "dtheta", "u", "p", "fric", "contact", "stab"],
            ["ddtheta", "lam"],
        ),
        F(
            "friction",
            [th, dth, fric],
            [_friction(b, fric)],
            ["theta", "dtheta", "fric"],
            ["q"],
        ),
    ]

    def accumulated(step: ca.Function, name: str, n_fixed: int) -> ca.Function:
        """N_SUBSTEPS steps; inputs after x are held except the per-step size row."""
        acc = step.mapaccum("acc", N_SUBSTEPS, [0], [0])
        # MX keeps the step a called function: a loop in C, not N inlined copies.
        ins = [ca.MX.sym(step.name_in(i), step.size_in(i)) for i in range(n_fixed)]
        hs = ca.MX.sym("hs", 1, N_SUBSTEPS)
        held = [ca.repmat(v, 1, N_SUBSTEPS) for v in ins[1:]]
        out = acc(ins[0], *held, hs)
        return F(
            name,
            [*ins, hs],
            [out],
            [*[step.name_in(i) for i in range(n_fixed)], "hs"],
            ["X"],
        )

    integrators = [
        ssp_step,
        dsp_step,
        accumulated(ssp_step, "ssp_steps", 4),
        accumulated(dsp_step, "dsp_steps", 6),
        *plant_accel,
    ]
    # NMPC: the outputs the costs and constraints use. The controllers integrate the
    # prediction themselves (RK4 in CasADi MX over casadi.external calls); the Jacobians below
    # are what casadi.external looks up for derivatives (jac_<name>). A Jacobian of a whole
    # RK4 interval was tried: 80k instructions, 5 MB of C and 227 s of gcc, for no gain.
    y = ca.vertcat(
        x["pt_com"],
        ca.mtimes(x["J_com"], dth),
        x["pt_hip"],
        x["pt_swing_tip"],
        ca.mtimes(J, dth),
    )
    outputs = F("nmpc_outputs", [th, dth, p], [y], ["theta", "dtheta", "p"], ["y"])
    kinematics.append(outputs)
    by_name = {f.name(): f for f in dynamics}
    predicted = [by_name[n] for n in ("forward_dynamics", "dsp_dynamics", "base_reaction")]
    derivatives = [f.jacobian() for f in predicted] + [outputs.jacobian()]
    # The NMPCs' prediction calls the same functions under FIXED_P_SUFFIX names: their Jacobians
    # leave out the parameters' block (structurally zero), which no NLP needs (the model's
    # parameters are data there, not decision variables) and which is most of the work
    # (jac_forward_dynamics: 4216 instructions, 1837 without it).
    for f in (*predicted, outputs):
        derivatives.extend(fixed_parameters(f))
    return {
        "dynamics": dynamics,
        "kinematics": kinematics,
        "integrators": integrators,
        "derivatives": derivatives,
    }
