"""NLP solvers of the NMPCs, apart from the problems they solve.

Every solver has one verb, ``solve(U0, P) -> (U, SolveInfo)``: ``U0`` the warm start (the
previous plan, N m), ``P`` the packed problem data (``nlp.Layout``).

* :class:`GaussNewton`: box-constrained Gauss-Newton on the least-squares residuals (soft
  constraints as rho * max(v, 0)^2) plus the scalar terms' gradient, a dense active-set QP on
  the torque bounds, and an Armijo line search on the true objective, in Python. Its functions
  are the compiled C of :mod:`biped_codegen.control.jit` when given. The reference.
* :class:`CGaussNewton` (the default): the same algorithm, the whole solve in C (emitted by
  :mod:`biped_codegen.control.jit` from its template), one call per solve. It reproduces the
  Python loop's iterates (same BLAS calls in the same order; tests/test_c_solver.py).
* :class:`NlpSol`: CasADi ``nlpsol`` (IPOPT or sqpmethod) on the same least-squares
  objective, bounds as bounds, with the Gauss-Newton Hessian and warm starts. sqpmethod's QP
  solver is ``controller.solver.options.qpsol`` (:data:`SQP_QPSOL` by default, options in
  ``qpsol_options``). Not CasADi's own ``qrqp``, still selectable: in CasADi 3.8.2 it can
  overwrite the heap (valgrind: an invalid 8-byte write just past a 240-byte block in
  ``casadi_qrqp_dual_blocking``, called from ``Sqpmethod::solve_QP``), which killed the
  process with ``munmap_chunk(): invalid pointer`` in ``nominal-sqp`` on the MuJoCo plant and
  with ``controller.soft.gate_width`` 0.015, 0.02 or 0.025 m (where it did not, its result
  could still be off: at 0.015 m to 1.5 s a 0.57 m step and a fall; qpOASES: 0.19 m, walks).
"""

from __future__ import annotations

import contextlib
import io
import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from biped_codegen.control.config import Solver
from biped_codegen.control.nlp import PREDICTION_OPTIONS, Problem

#: Levenberg regularisation of the Gauss-Newton Hessian, relative to its mean diagonal.
HESSIAN_REGULARISATION = 1e-9
#: Armijo's sufficient-decrease constant.
ARMIJO_C = 1e-4
#: Each rejected line-search step halves the step ...
LINE_SEARCH_SHRINK = 0.5
#: ... down to this fraction of the Gauss-Newton step; below it the point is stationary.
MIN_STEP = 1e-3
#: Active-set sweeps of the box QP: 3 n + this.
QP_EXTRA_SWEEPS = 3
#: The box QP has converged when two sweeps agree to this (N m).
QP_TOL = 1e-12
#: IPOPT's tolerance, acceptable tolerance, iteration limit and initial barrier parameter.
IPOPT_TOL = 1e-6
IPOPT_ACCEPTABLE_TOL = 1e-4
IPOPT_MAX_ITER = 100
IPOPT_MU_INIT = 1e-3
#: sqpmethod's dual tolerance (IPOPT's tolerance, so that both stop at the same
#: stationarity), line-search tries (its default 3 accepts rising steps here) and iteration
#: limit.
SQP_TOL_DU = IPOPT_TOL
SQP_MAX_ITER_LS = 30
SQP_MAX_ITER = 100
#: sqpmethod's QP solver (``controller.solver.options.qpsol``); not qrqp (module docstring).
#: qpOASES and daqp walk ``nominal-sqp`` alike (the same steps, 0 failed solves, also at gate
#: widths 0.015-0.025 m, where qrqp crashed); on the MuJoCo plant, until the fall, 0 of 108
#: solves failed with qpOASES and 36 of 102 with daqp (sqpmethod: search direction too small).
#: daqp was about 20 % faster per solve, qpOASES about 8 % slower than qrqp; osqp (ADMM, less
#: accurate steps) took twice the SQP iterations.
SQP_QPSOL = "qpoases"
#: Per QP plugin, the ``qpsol_options`` that silence it and return a failed QP to sqpmethod
#: instead of raising (``qpsol_options`` of the settings merge into these). Other plugins
#: CasADi can load get only ``error_on_fail``.
QPSOL_OPTIONS: dict[str, dict] = {
    "qpoases": {"printLevel": "none", "error_on_fail": False},
    "daqp": {"error_on_fail": False},
    "osqp": {"osqp": {"verbose": False}, "error_on_fail": False},
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False,
             "error_on_fail": False},
}
#: ``controller.solver.options.hessian`` of nlpsol: the Gauss-Newton J^T J (default) or the
#: exact Hessian of the Lagrangian (CasADi's second derivatives through the dynamics: only with
#: ``prediction_dynamics = "inline"``, since the compiled external dynamics have first
#: derivatives only).
NLPSOL_HESSIANS = ("gauss-newton", "exact")


@dataclass
class SolveInfo:
    """One solve's outcome: ``status`` "converged", "max_iter" or "failed: ...", iterations,
    the objective at the result, and wall time (s)."""

    status: str
    iterations: int
    objective: float
    seconds: float

    @property
    def failed(self) -> bool:
        return self.status.startswith("failed")


def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """min 1/2 d^T H d + g^T d subject to lo <= d <= hi (H positive definite), by an
    active-set iteration on the bounds (exact for these few variables)."""
    n = len(g)
    d = np.clip(-g / np.diag(H), lo, hi)
    active = np.zeros(n, dtype=bool)
    for _ in range(3 * n + QP_EXTRA_SWEEPS):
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
        if np.array_equal(new_active, active) and np.allclose(d_new, d, atol=QP_TOL, rtol=0):
            return d_new
        active, d = new_active, d_new
    return d


class GaussNewton:
    """Box-constrained Gauss-Newton with an Armijo line search on the true objective."""

    def __init__(self, problem: Problem, settings: Solver, compiled: dict | None = None
                 ) -> None:
        """``compiled``: {function name: CFunction} from :func:`jit.compile_all`, or None to
        evaluate the CasADi functions."""
        self.problem = problem
        self.settings = settings
        compiled = compiled or {}
        self._c_objective = compiled.get(problem.objective.name())
        self._c_resjac = compiled.get(problem.resjac.name())

    def objective(self, U: np.ndarray, P: np.ndarray) -> float:
        """The objective at U."""
        if self._c_objective is not None:
            return float(self._c_objective(U, P, check=False)[0][0])
        return float(self.problem.objective(U, P))

    def residuals(self, U: np.ndarray, P: np.ndarray):
        """(r, dr/dU, c, dc/dU) at U."""
        if self._c_resjac is not None:
            r, J, c, gc = self._c_resjac(U, P, check=False)
            return r, J, float(c[0]), gc
        r, J, c, gc = self.problem.resjac(U, P)
        return (np.asarray(r).ravel(), np.asarray(J), float(c), np.asarray(gc).ravel())

    def solve(self, U0: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        t0 = time.perf_counter()
        U, status, it, fval = self._iterate(U0, P)
        return U, SolveInfo(status, it, fval, time.perf_counter() - t0)

    def _iterate(self, U0, P):
        lb, ub = self.problem.lb, self.problem.ub
        tol = self.settings.tol
        U = np.clip(U0, lb, ub)
        F = self.objective(U, P)
        if not math.isfinite(F):
            return U, "failed: non-finite objective at the warm start", 0, F
        status = "max_iter"
        it = 0
        for it in range(1, self.settings.max_iter + 1):
            r, J, c, gc = self.residuals(U, P)
            g = 2.0 * J.T @ r + gc
            H = 2.0 * J.T @ J
            H[np.diag_indices_from(H)] += HESSIAN_REGULARISATION * (1.0 + np.trace(H) / len(H))
            d = box_qp(H, g, lb - U, ub - U)
            slope = float(g @ d)
            if not np.all(np.isfinite(d)):
                return U, "failed: non-finite step", it, F
            if slope >= 0 or np.max(np.abs(d)) < tol:
                status = "converged"
                break
            step = 1.0
            while step > MIN_STEP:
                U_try = U + step * d
                F_try = self.objective(U_try, P)
                if math.isfinite(F_try) and F_try <= F + ARMIJO_C * step * slope:
                    break
                step *= LINE_SEARCH_SHRINK
            else:
                status = "converged"  # no descent along the GN direction: stationary
                break
            U, F = U_try, F_try
            if np.max(np.abs(step * d)) < tol:
                status = "converged"
                break
        return U, status, it, F


#: The C solver's status codes (jit.GN_TEMPLATE) as the Python loop's status strings.
C_STATUS = {
    0: "converged",
    1: "max_iter",
    2: "failed: non-finite objective at the warm start",
    3: "failed: non-finite step",
    4: "failed: singular QP",
    5: "failed: evaluation error",
}

#: ``controller.solver.options`` of Gauss-Newton: which loop runs it.
GN_LOOPS = ("c", "python")


class CGaussNewton:
    """:class:`GaussNewton` as one C call per solve (``jit.GN_TEMPLATE``)."""

    def __init__(self, problem: Problem, settings: Solver, nlp) -> None:
        """``nlp``: the problem's :class:`jit.CompiledNlp`, built with its solver."""
        if nlp.solve is None:
            raise ValueError(f"{problem.name}: compiled without its C solver")
        self.problem = problem
        self.settings = settings
        self.nlp = nlp
        n = problem.n_u
        self._u0 = np.zeros(n)
        self._p = np.zeros(problem.layout.size)
        self._u = np.zeros(n)
        self._out = np.zeros(2)
        self._lb = np.ascontiguousarray(problem.lb, dtype=float)
        self._ub = np.ascontiguousarray(problem.ub, dtype=float)
        ptr = lambda a: a.ctypes.data  # noqa: E731
        self._args = (ptr(self._u0), ptr(self._p), ptr(self._lb), ptr(self._ub),
                      int(settings.max_iter), float(settings.tol), ptr(self._u),
                      ptr(self._out))
        self._fn = nlp.solve

    def solve(self, U0: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        """One solve from the warm start ``U0`` (N m) with the packed data ``P``."""
        t0 = time.perf_counter()
        self._u0[:] = U0
        self._p[:] = P
        rc = self._fn(*self._args)
        U = self._u.copy()
        return U, SolveInfo(C_STATUS[rc], int(self._out[0]), float(self._out[1]),
                            time.perf_counter() - t0)


class NlpSol:
    """CasADi nlpsol (``settings.method`` "ipopt" or "sqpmethod") on the Gauss-Newton solver's
    problem: the same objective r^T r + c (soft constraints as rho max(v, 0)^2 residuals), the
    torque bounds as bounds, and the Gauss-Newton Hessian 2 lam_f J^T J (``hess_lag``: no
    second derivatives of the dynamics, and the curvature a least-squares cost has). Warm
    started from the previous plan, IPOPT with the previous bound multipliers shifted by one
    interval (``warm_start_init_point``).

    Status as the Gauss-Newton loop's: "converged" on success, "max_iter" when the iteration
    limit stopped a finite point no worse than the warm start (the controller uses it, as it
    uses Gauss-Newton's last iterate), otherwise "failed: <return status>"."""

    def __init__(self, problem: Problem, settings: Solver, rho: float) -> None:
        self.problem = problem
        self.settings = settings
        U, Pm, r_main, c, v = problem.symbols
        r_all = ca.vertcat(r_main, math.sqrt(rho) * ca.fmax(v, 0))
        f = ca.sumsqr(r_all) + c
        J = ca.jacobian(r_all, U)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        H = lam_f * 2.0 * ca.mtimes(J.T, J)
        ipopt = settings.method == "ipopt"
        hess = ca.Function("hess_lag", [U, Pm, lam_f, lam_g], [ca.triu(H) if ipopt else H],
                           ["x", "p", "lam_f", "lam_g"], ["hess"])
        extra = {k: v for k, v in settings.options.items() if k not in PREDICTION_OPTIONS}
        hessian = extra.pop("hessian", "gauss-newton")
        if hessian not in NLPSOL_HESSIANS:
            raise ValueError(f"controller.solver.options.hessian: expected one of "
                             f"{', '.join(map(repr, NLPSOL_HESSIANS))}, got {hessian!r}")
        dynamics = settings.options.get("prediction_dynamics",
                                        PREDICTION_OPTIONS["prediction_dynamics"])
        if hessian == "exact" and dynamics != "inline":
            raise ValueError("controller.solver.options.hessian: 'exact' needs "
                             "controller.solver.options.prediction_dynamics = 'inline' (the "
                             "compiled external dynamics have no second derivatives)")
        qpsol = extra.pop("qpsol", SQP_QPSOL)
        if ipopt and ("qpsol" in settings.options or "qpsol_options" in settings.options):
            raise ValueError("controller.solver.options.qpsol/qpsol_options: sqpmethod's QP "
                             "solver; method 'ipopt' has none")
        opts: dict = {"print_time": False}
        if hessian == "gauss-newton":
            opts["hess_lag"] = hess
        if ipopt:
            opts["ipopt"] = {"print_level": 0, "sb": "yes", "max_iter": IPOPT_MAX_ITER,
                             "tol": IPOPT_TOL, "acceptable_tol": IPOPT_ACCEPTABLE_TOL,
                             "acceptable_iter": 3, "mu_init": IPOPT_MU_INIT,
                             "warm_start_init_point": "yes",
                             "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6}
        else:
            if not isinstance(qpsol, str) or not ca.has_conic(qpsol):
                raise ValueError(f"controller.solver.options.qpsol: {qpsol!r} is not a QP "
                                 f"solver CasADi can load (e.g. "
                                 f"{', '.join(map(repr, QPSOL_OPTIONS))})")
            opts.update({"qpsol": qpsol, "print_header": False, "print_iteration": False,
                         "print_status": False, "tol_du": SQP_TOL_DU,
                         "max_iter_ls": SQP_MAX_ITER_LS,
                         "qpsol_options": QPSOL_OPTIONS.get(qpsol, {"error_on_fail": False}),
                         "max_iter": max(settings.max_iter, SQP_MAX_ITER),
                         "error_on_fail": False})
        for key, value in extra.items():  # nested dicts (e.g. "ipopt") merge into ours
            opts[key] = _merged(opts.get(key), value)
        # qpOASES prints its licence banner (through CasADi to sys.stdout) whenever a QP
        # solver is built, whatever printLevel says; it is built here, not in solve
        quiet = (contextlib.redirect_stdout(io.StringIO()) if opts.get("qpsol") == "qpoases"
                 else contextlib.nullcontext())
        with quiet:
            self._nlp = ca.nlpsol(f"{problem.name}_nlp", settings.method,
                                  {"x": U, "p": Pm, "f": f}, opts)
        self._objective = problem.objective
        self._lam = np.zeros(problem.n_u)
        self._shift = len(problem.own)

    def solve(self, U0: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        """One solve from the warm start ``U0`` (N m) with the packed data ``P``."""
        t0 = time.perf_counter()
        lb, ub = self.problem.lb, self.problem.ub
        U0 = np.clip(U0, lb, ub)
        k = self._shift  # the previous multipliers, shifted by one interval like the plan
        lam0 = np.concatenate((self._lam[k:], self._lam[-k:]))
        sol = self._nlp(x0=U0, p=P, lbx=lb, ubx=ub, lam_x0=lam0)
        stats = self._nlp.stats()
        U = np.clip(np.asarray(sol["x"]).ravel(), lb, ub)  # IPOPT relaxes bounds by ~1e-8
        fval = float(sol["f"])
        finite = bool(np.all(np.isfinite(U))) and math.isfinite(fval)
        if stats.get("success", False) and finite:
            status = "converged"
        elif (stats.get("return_status") == "Maximum_Iterations_Exceeded" and finite
              and fval <= float(self._objective(U0, P))):
            status = "max_iter"
        else:
            status = f"failed: {stats.get('return_status', 'unknown')}"
        if finite:
            self._lam = np.asarray(sol["lam_x"]).ravel()
        return U, SolveInfo(status, int(stats.get("iter_count", 0)), fval,
                            time.perf_counter() - t0)


def _merged(ours, theirs):
    """``theirs`` over ``ours``, dicts merged key by key at every depth."""
    if isinstance(ours, dict) and isinstance(theirs, dict):
        return {**ours, **{k: _merged(ours.get(k), v) for k, v in theirs.items()}}
    return theirs


def gn_loop(settings: Solver) -> str:
    """Which Gauss-Newton loop the settings ask for: "c" (default) or "python" (the
    reference), from ``options = {"loop": ...}`` (or ``method = "gauss-newton-python"``)."""
    if settings.method == "gauss-newton-python":
        return "python"
    extra = set(settings.options) - {"loop", *PREDICTION_OPTIONS}
    if extra:
        raise ValueError(f"controller.solver.options: Gauss-Newton takes only 'loop' and the "
                         f"prediction's {', '.join(PREDICTION_OPTIONS)}, got "
                         f"{', '.join(sorted(extra))}")
    loop = settings.options.get("loop", "c")
    if loop not in GN_LOOPS:
        raise ValueError(f"controller.solver.options.loop: expected one of "
                         f"{', '.join(map(repr, GN_LOOPS))}, got {loop!r}")
    return loop


def make_solver(problem: Problem, settings: Solver, rho: float,
                compiled: dict | None = None) -> GaussNewton | CGaussNewton | NlpSol:
    """The solver ``settings.method`` names, for ``problem``. ``compiled``: {problem name:
    jit.CompiledNlp} (or {function name: CFunction} for the Python loop), None for CasADi."""
    if settings.method.startswith("gauss-newton"):
        nlp = (compiled or {}).get(problem.name)
        if nlp is not None and not isinstance(nlp, dict) and hasattr(nlp, "functions"):
            if gn_loop(settings) == "c" and nlp.solve is not None:
                return CGaussNewton(problem, settings, nlp)
            return GaussNewton(problem, settings, nlp.functions)
        return GaussNewton(problem, settings, compiled)
    return NlpSol(problem, settings, rho)
