"""Compile the NMPCs' CasADi functions (objective, residuals and Jacobian) and their
Gauss-Newton solver to C.

Per problem, one C file: the CasADi-generated objective and residual/Jacobian functions,
followed (for the problems of the controller) by the whole Gauss-Newton solve emitted from
:data:`GN_TEMPLATE` (iterations, the dense box QP, the Armijo line search), which calls the
generated functions directly: one crossing into C per NMPC solve. The C is cached under
``generated/nlp/`` by the hash of everything it depends on (the functions as CasADi serializes
them, the template and the solver's constants, CasADi's version, ``runtime.c``, the generated
library's sha256, the compiler and its flags: :func:`cache_key`), so a configuration compiles
once, and a cached one is found without generating any C; :data:`LAST_BUILD` holds the last
build's timings.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from biped_codegen.compiled import CFunction, CompiledModel, LibraryError

#: Compiler flags of the NMPC functions (part of the cache key, with the compiler). -O2 takes
#: the control step 9-11 % below -O1's for a cold build of 13 s instead of 10 s (six problems,
#: 2 cores; the runs are bit-identical); the dynamics inlined and expanded (1.8 MB of C per
#: problem) keep -O1, whose build alone takes minutes.
CFLAGS = ("-O2", "-fPIC", "-shared")
CFLAGS_EXPANDED = ("-O1", "-fPIC", "-shared")


def cflags(expand: bool) -> tuple[str, ...]:
    """The compiler flags of a group: :data:`CFLAGS_EXPANDED` when its functions are
    expanded to SX, else :data:`CFLAGS`."""
    return CFLAGS_EXPANDED if expand else CFLAGS

#: Timings of the last :func:`compile_groups`: wall seconds, and the groups compiled / reused.
LAST_BUILD: dict = {"seconds": 0.0, "built": [], "cached": []}

#: The constants the emitted solver shares with control/solvers.py (filled in by name).
SOLVER_CONSTANTS = ("HESSIAN_REGULARISATION", "ARMIJO_C", "LINE_SEARCH_SHRINK", "MIN_STEP",
                    "QP_EXTRA_SWEEPS", "QP_TOL")

#: The Gauss-Newton solver in C, a template: @NAME@ (the problem), @OBJECTIVE@ and @RESJAC@
#: (the generated functions), @N_U@, @N_R@, the work sizes and the SOLVER_CONSTANTS.
GN_TEMPLATE = r"""
/* ---- Gauss-Newton solver of @NAME@, emitted by biped_codegen.control.jit (GN_TEMPLATE);
 * regenerated with the NMPC cache, do not edit. It mirrors GaussNewton._iterate and box_qp
 * of control/solvers.py operation by operation; the dense linear algebra goes through the
 * BLAS/LAPACK numpy uses (set by gn_set_blas), so the iterates are the Python loop's. ---- */
#include <math.h>
#include <string.h>

typedef long long int gn_int;
typedef void (*gn_gemv_t)(int, int, gn_int, gn_int, double, const double*, gn_int,
                          const double*, gn_int, double, double*, gn_int);
typedef void (*gn_gemm_t)(int, int, int, gn_int, gn_int, gn_int, double, const double*,
                          gn_int, const double*, gn_int, double, double*, gn_int);
typedef double (*gn_dot_t)(gn_int, const double*, gn_int, const double*, gn_int);
typedef void (*gn_gesv_t)(const gn_int*, const gn_int*, double*, const gn_int*, gn_int*,
                          double*, const gn_int*, gn_int*);

#define GN_ROW_MAJOR 101
#define GN_NO_TRANS 111
#define GN_TRANS 112

#define GN_NU @N_U@
#define GN_NR @N_R@
#define GN_SZ_ARG @SZ_ARG@
#define GN_SZ_RES @SZ_RES@
#define GN_SZ_IW @SZ_IW@
#define GN_SZ_W @SZ_W@

#define GN_HESSIAN_REGULARISATION @HESSIAN_REGULARISATION@
#define GN_ARMIJO_C @ARMIJO_C@
#define GN_LINE_SEARCH_SHRINK @LINE_SEARCH_SHRINK@
#define GN_MIN_STEP @MIN_STEP@
#define GN_QP_EXTRA_SWEEPS @QP_EXTRA_SWEEPS@
#define GN_QP_TOL @QP_TOL@

/* Status codes (solvers.C_STATUS). */
#define GN_CONVERGED 0
#define GN_MAX_ITER 1
#define GN_BAD_START 2
#define GN_BAD_STEP 3
#define GN_SINGULAR 4
#define GN_EVAL_ERROR 5

int @OBJECTIVE@(const double** arg, double** res, gn_int* iw, double* w, int mem);
int @RESJAC@(const double** arg, double** res, gn_int* iw, double* w, int mem);

static gn_gemv_t gn_gemv = 0;
static gn_gemm_t gn_gemm = 0;
static gn_dot_t gn_dot = 0;
static gn_gesv_t gn_gesv = 0;

/* The BLAS/LAPACK numpy calls (scipy-openblas ILP64: cblas_dgemv, cblas_dgemm, cblas_ddot,
 * dgesv_); any NULL selects the plain loops below (same algorithm, another summation order). */
void @NAME@_gn_set_blas(void* gemv, void* gemm, void* dot, void* gesv) {
    gn_gemv = (gn_gemv_t)gemv;
    gn_gemm = (gn_gemm_t)gemm;
    gn_dot = (gn_dot_t)dot;
    gn_gesv = (gn_gesv_t)gesv;
}

static const double* gn_arg[GN_SZ_ARG];
static double* gn_res[GN_SZ_RES];
static gn_int gn_iw[GN_SZ_IW];
static double gn_w[GN_SZ_W];

static double gn_r[GN_NR + 1], gn_J[GN_NR * GN_NU + 1], gn_A[GN_NR * GN_NU + 1];
static double gn_c, gn_gc[GN_NU], gn_g[GN_NU], gn_H[GN_NU * GN_NU];
static double gn_d[GN_NU], gn_lo[GN_NU], gn_hi[GN_NU], gn_Utry[GN_NU];
/* box QP work */
static double qp_d[GN_NU], qp_dnew[GN_NU], qp_grad[GN_NU], qp_sub[GN_NU * GN_NU];
static double qp_da[GN_NU], qp_tmp[GN_NU], qp_rhs[GN_NU], qp_F[GN_NU * GN_NU];
static int qp_active[GN_NU], qp_new[GN_NU], qp_fi[GN_NU], qp_ai[GN_NU];
static gn_int qp_ipiv[GN_NU];

static double gn_clip(double x, double lo, double hi) {
    /* numpy's clip: min(max(x, lo), hi) with max(a, b) = a > b ? a : b, NaN kept */
    double y = isnan(x) ? x : (x > lo ? x : lo);
    return isnan(y) ? y : (y < hi ? y : hi);
}

/* y = A x, A (m, n) row-major, as numpy's matmul of A and x: gemv; one row: ddot;
 * no columns: zeros. */
static void gn_matvec(gn_int m, gn_int n, const double* A, const double* x, double* y) {
    gn_int i, j;
    if (n == 0) {
        for (i = 0; i < m; ++i) y[i] = 0.0;
    } else if (m == 1 && gn_dot) {
        y[0] = gn_dot(n, A, 1, x, 1);
    } else if (gn_gemv) {
        gn_gemv(GN_ROW_MAJOR, GN_NO_TRANS, m, n, 1.0, A, n, x, 1, 0.0, y, 1);
    } else {
        for (i = 0; i < m; ++i) {
            double s = 0.0;
            for (j = 0; j < n; ++j) s += A[i * n + j] * x[j];
            y[i] = s;
        }
    }
}

static double gn_ddot(gn_int n, const double* x, const double* y) {
    gn_int i;
    double s = 0.0;
    if (gn_dot) return gn_dot(n, x, 1, y, 1);
    for (i = 0; i < n; ++i) s += x[i] * y[i];
    return s;
}

/* Solve A x = b in place (A column-major n x n, overwritten); 0 on success. */
static int gn_solve_lin(gn_int n, double* A, double* b) {
    gn_int i, j, k, one = 1, info = 0;
    if (gn_gesv) {
        gn_gesv(&n, &one, A, &n, qp_ipiv, b, &n, &info);
        return (int)info;
    }
    for (k = 0; k < n; ++k) { /* LU with partial pivoting */
        gn_int p = k;
        double amax = fabs(A[k + k * n]);
        for (i = k + 1; i < n; ++i)
            if (fabs(A[i + k * n]) > amax) { amax = fabs(A[i + k * n]); p = i; }
        if (amax == 0.0) return (int)(k + 1);
        if (p != k) {
            for (j = 0; j < n; ++j) {
                double t = A[k + j * n]; A[k + j * n] = A[p + j * n]; A[p + j * n] = t;
            }
            { double t = b[k]; b[k] = b[p]; b[p] = t; }
        }
        for (i = k + 1; i < n; ++i) {
            double l = A[i + k * n] / A[k + k * n];
            for (j = k + 1; j < n; ++j) A[i + j * n] -= l * A[k + j * n];
            b[i] -= l * b[k];
        }
    }
    for (i = n - 1; i >= 0; --i) {
        double s = b[i];
        for (j = i + 1; j < n; ++j) s -= A[i + j * n] * b[j];
        b[i] = s / A[i + i * n];
    }
    return 0;
}

/* numpy's pairwise sum of n values at stride s (np.trace of a small matrix). */
static double gn_pairwise(const double* a, gn_int n, gn_int s) {
    gn_int i, j;
    double r[8], res;
    if (n < 8) {
        res = -0.0;
        for (i = 0; i < n; ++i) res += a[i * s];
        return res;
    }
    for (j = 0; j < 8; ++j) r[j] = a[j * s];
    for (i = 8; i < n - (n % 8); i += 8)
        for (j = 0; j < 8; ++j) r[j] += a[(i + j) * s];
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; ++i) res += a[i * s];
    return res;
}

/* box_qp: min 1/2 d'Hd + g'd, lo <= d <= hi; H row-major (n, n). 0, or GN_SINGULAR. */
static int gn_box_qp(int n, const double* H, const double* g, const double* lo,
                     const double* hi, double* out) {
    int i, j, sweep, nf, na, same;
    for (i = 0; i < n; ++i) {
        qp_d[i] = gn_clip(-g[i] / H[i * n + i], lo[i], hi[i]);
        qp_active[i] = 0;
    }
    for (sweep = 0; sweep < 3 * n + GN_QP_EXTRA_SWEEPS; ++sweep) {
        gn_matvec(n, n, H, qp_d, qp_tmp);
        for (i = 0; i < n; ++i) qp_grad[i] = qp_tmp[i] + g[i];
        nf = na = 0;
        for (i = 0; i < n; ++i) {
            int at_lo = (qp_d[i] <= lo[i]) && (qp_grad[i] > 0);
            int at_hi = (qp_d[i] >= hi[i]) && (qp_grad[i] < 0);
            qp_new[i] = at_lo || at_hi;
            if (qp_new[i]) qp_ai[na++] = i; else qp_fi[nf++] = i;
            qp_dnew[i] = qp_d[i];
        }
        if (nf > 0) {
            for (i = 0; i < nf; ++i)
                for (j = 0; j < na; ++j) qp_sub[i * na + j] = H[qp_fi[i] * n + qp_ai[j]];
            for (j = 0; j < na; ++j) qp_da[j] = qp_d[qp_ai[j]];
            gn_matvec(nf, na, qp_sub, qp_da, qp_tmp);
            for (i = 0; i < nf; ++i) qp_rhs[i] = -(g[qp_fi[i]] + qp_tmp[i]);
            for (i = 0; i < nf; ++i)
                for (j = 0; j < nf; ++j) qp_F[i + j * nf] = H[qp_fi[i] * n + qp_fi[j]];
            if (gn_solve_lin(nf, qp_F, qp_rhs)) return GN_SINGULAR;
            for (i = 0; i < nf; ++i) qp_dnew[qp_fi[i]] = qp_rhs[i];
        }
        same = 1;
        for (i = 0; i < n; ++i) {
            qp_dnew[i] = gn_clip(qp_dnew[i], lo[i], hi[i]);
            if (qp_new[i] != qp_active[i]) same = 0;
        }
        if (same) {
            for (i = 0; i < n; ++i)
                if (!(fabs(qp_dnew[i] - qp_d[i]) <= GN_QP_TOL + 0.0 * fabs(qp_d[i]))) {
                    same = 0;
                    break;
                }
        }
        if (same) {
            memcpy(out, qp_dnew, sizeof(double) * n);
            return 0;
        }
        for (i = 0; i < n; ++i) { qp_active[i] = qp_new[i]; qp_d[i] = qp_dnew[i]; }
    }
    memcpy(out, qp_d, sizeof(double) * n);
    return 0;
}

static int gn_objective(const double* U, const double* P, double* F) {
    gn_arg[0] = U;
    gn_arg[1] = P;
    gn_res[0] = F;
    return @OBJECTIVE@(gn_arg, gn_res, gn_iw, gn_w, 0);
}

static int gn_resjac(const double* U, const double* P) {
    gn_arg[0] = U;
    gn_arg[1] = P;
    gn_res[0] = gn_r;
    gn_res[1] = gn_J;
    gn_res[2] = &gn_c;
    gn_res[3] = gn_gc;
    return @RESJAC@(gn_arg, gn_res, gn_iw, gn_w, 0);
}

/* One solve from the warm start U0 with data P: U (n_u) and out = (iterations, objective).
 * Returns a status code (GN_CONVERGED ...). */
int @NAME@_gn_solve(const double* U0, const double* P, const double* lb, const double* ub,
                    gn_int max_iter, double tol, double* U, double* out) {
    const int n = GN_NU, m = GN_NR;
    int i, it = 0, status = GN_MAX_ITER, rc;
    double F, F_try, slope, step, dmax, reg;
    for (i = 0; i < n; ++i) U[i] = gn_clip(U0[i], lb[i], ub[i]);
    if (gn_objective(U, P, &F)) { out[0] = 0; out[1] = NAN; return GN_EVAL_ERROR; }
    if (!isfinite(F)) { out[0] = 0; out[1] = F; return GN_BAD_START; }
    for (it = 1; it <= max_iter; ++it) {
        if (gn_resjac(U, P)) { status = GN_EVAL_ERROR; break; }
        /* g = (2 J^T) r + gc; H = (2 J^T) J (numpy: gemv, gemm);
         * J column-major (m, n) = J^T row-major */
        for (i = 0; i < n * m; ++i) gn_A[i] = 2.0 * gn_J[i];
        gn_matvec(n, m, gn_A, gn_r, gn_g);
        for (i = 0; i < n; ++i) gn_g[i] = gn_g[i] + gn_gc[i];
        if (gn_gemm) {
            gn_gemm(GN_ROW_MAJOR, GN_NO_TRANS, GN_TRANS, n, n, m, 1.0, gn_A, m, gn_J, m, 0.0,
                    gn_H, n);
        } else {
            int j, k;
            for (i = 0; i < n; ++i)
                for (j = 0; j < n; ++j) {
                    double s = 0.0;
                    for (k = 0; k < m; ++k) s += gn_A[i * m + k] * gn_J[j * m + k];
                    gn_H[i * n + j] = s;
                }
        }
        reg = GN_HESSIAN_REGULARISATION * (1.0 + gn_pairwise(gn_H, n, n + 1) / (double)n);
        for (i = 0; i < n; ++i) gn_H[i * n + i] = gn_H[i * n + i] + reg;
        for (i = 0; i < n; ++i) { gn_lo[i] = lb[i] - U[i]; gn_hi[i] = ub[i] - U[i]; }
        if (gn_box_qp(n, gn_H, gn_g, gn_lo, gn_hi, gn_d)) { status = GN_SINGULAR; break; }
        slope = gn_ddot(n, gn_g, gn_d);
        dmax = 0.0;
        for (i = 0; i < n; ++i) {
            if (!isfinite(gn_d[i])) { out[0] = it; out[1] = F; return GN_BAD_STEP; }
            if (fabs(gn_d[i]) > dmax) dmax = fabs(gn_d[i]);
        }
        if (slope >= 0 || dmax < tol) { status = GN_CONVERGED; break; }
        step = 1.0;
        rc = 0;
        while (step > GN_MIN_STEP) {
            for (i = 0; i < n; ++i) gn_Utry[i] = U[i] + step * gn_d[i];
            if (gn_objective(gn_Utry, P, &F_try)) { rc = GN_EVAL_ERROR; break; }
            if (isfinite(F_try) && F_try <= F + GN_ARMIJO_C * step * slope) break;
            step *= GN_LINE_SEARCH_SHRINK;
        }
        if (rc) { status = rc; break; }
        if (!(step > GN_MIN_STEP)) { status = GN_CONVERGED; break; }
        memcpy(U, gn_Utry, sizeof(double) * n);
        F = F_try;
        dmax = 0.0;
        for (i = 0; i < n; ++i)
            if (fabs(step * gn_d[i]) > dmax) dmax = fabs(step * gn_d[i]);
        if (dmax < tol) { status = GN_CONVERGED; break; }
    }
    if (it > max_iter) it = (int)max_iter;
    out[0] = it;
    out[1] = F;
    return status;
}
"""


def _spec(f: ca.Function) -> dict:
    return {
        "in": [[f.name_in(i), f.size1_in(i), f.size2_in(i)] for i in range(f.n_in())],
        "out": [[f.name_out(i), f.size1_out(i), f.size2_out(i)] for i in range(f.n_out())],
    }


def solver_source(name: str, fns: list[ca.Function]) -> str:
    """The Gauss-Newton solver's C for problem ``name`` whose ``fns`` are
    ``[objective, resjac]`` (``Problem.jit_functions()``)."""
    from biped_codegen.control import solvers

    objective, resjac = fns
    values = {
        "NAME": name,
        "OBJECTIVE": objective.name(),
        "RESJAC": resjac.name(),
        "N_U": str(resjac.size1_in(0)),
        "N_R": str(resjac.size1_out(0)),
        "SZ_ARG": str(max(f.sz_arg() for f in fns)),
        "SZ_RES": str(max(f.sz_res() for f in fns)),
        "SZ_IW": str(max(max(f.sz_iw() for f in fns), 1)),
        "SZ_W": str(max(max(f.sz_w() for f in fns), 1)),
        **{k: repr(getattr(solvers, k)) for k in SOLVER_CONSTANTS},
    }
    text = GN_TEMPLATE
    for key, value in values.items():
        text = text.replace(f"@{key}@", value)
    if "@" in text:
        raise LibraryError(f"{name}: unfilled placeholder in the solver template")
    return text


def cache_key(model: CompiledModel, fns: list[ca.Function], solver: bool = False,
              expand: bool = False) -> str:
    """The cache key of a group: the functions as CasADi serializes them (before any
    expansion), whether they are expanded to SX with CSE, the solver template and its
    constants (with ``solver``), CasADi's version (its code generator), ``runtime.c``, the
    generated library's sha256, the compiler and its flags. No C is generated to compute it."""
    from biped_codegen.control import solvers

    h = hashlib.sha256()
    for f in fns:
        h.update(f.serialize().encode())
    consts = " ".join(f"{k}={getattr(solvers, k)!r}" for k in SOLVER_CONSTANTS)
    parts = [f"expand={expand}", f"solver={solver}", GN_TEMPLATE if solver else "",
             consts if solver else "", ca.__version__,
             (model.folder / "runtime.c").read_text(), model.manifest["library_sha256"],
             os.environ.get("CC", "cc"), " ".join(cflags(expand))]
    for part in parts:
        h.update(b"\0" + part.encode())
    return h.hexdigest()[:16]


def _build(model: CompiledModel, name: str, fns: list[ca.Function], solver: bool = False,
           cache: Path | None = None, expand: bool = False) -> Path:
    """The group's shared library in the cache, keyed by :func:`cache_key`; on a miss the
    functions (expanded to SX with CSE when ``expand``) are generated to C, followed by their
    Gauss-Newton solver (with ``solver``), and compiled. Returns its path."""
    cache = Path(cache) if cache is not None else model.folder / "nlp"
    cache.mkdir(exist_ok=True)
    lib = cache / f"{name}-{cache_key(model, fns, solver, expand)}.so"
    if lib.exists():
        return lib
    if expand:
        fns = [f.expand(f.name(), {"cse": True}) for f in fns]
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in fns:
        gen.add(f)
    text = gen.dump() + (solver_source(name, fns) if solver else "")
    cc = os.environ.get("CC", "cc")
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(text)
        out = Path(tmp) / lib.name
        cmd = [cc, *cflags(expand), str(src),
               str(model.folder / "runtime.c"), "-o", str(out), f"-L{model.folder}",
               f"-l:{model.library_path.name}", f"-Wl,-rpath,{model.folder}", "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise LibraryError(f"compiling the NMPC functions failed:\n{' '.join(cmd)}\n"
                               f"{res.stderr[-2000:]}")
        os.replace(out, lib)
    return lib


@dataclass
class CompiledNlp:
    """One problem's compiled library: its functions (CFunction by name) and, when built
    with the solver, ``solve`` (the ctypes function ``<name>_gn_solve``)."""

    name: str
    path: Path
    lib: ctypes.CDLL
    functions: dict[str, CFunction] = field(default_factory=dict)
    solve: object | None = None
    blas: str = "none"


def numpy_blas() -> tuple[str, tuple[int, int, int, int]]:
    """(library path, addresses of cblas_dgemv, cblas_dgemm, cblas_ddot, dgesv_) of the
    scipy-openblas (ILP64) numpy is linked against, or ("loops", zeros) when not found."""
    import numpy  # noqa: F401  (loads the BLAS)

    names = ("scipy_cblas_dgemv64_", "scipy_cblas_dgemm64_", "scipy_cblas_ddot64_",
             "scipy_dgesv_64_")
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        maps = []
    paths = sorted({line.split()[-1] for line in maps if "openblas" in line.split()[-1]})
    for path in paths:
        try:
            blas = ctypes.CDLL(path)
            addrs = tuple(ctypes.cast(getattr(blas, n), ctypes.c_void_p).value for n in names)
        except (OSError, AttributeError):
            continue
        return path, addrs  # type: ignore[return-value]
    return "loops", (0, 0, 0, 0)


def compile_groups(model: CompiledModel, groups: dict[str, list[ca.Function]],
                   solvers: bool = False, cache: Path | None = None,
                   expand: bool = False) -> dict[str, CompiledNlp]:
    """Compile each group of functions (one C file each, in parallel); with ``solvers`` each
    group is a problem's ``[objective, resjac]`` and gains its Gauss-Newton solver; with
    ``expand`` the functions are expanded to SX with CSE before C is generated (only when
    the library is not cached). Returns {group name: CompiledNlp}. Outputs must be dense."""
    t0 = time.perf_counter()
    before = {name: _existing(model, cache) for name in groups}
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        paths = dict(zip(groups, pool.map(
            lambda kv: _build(model, kv[0], kv[1], solvers, cache, expand), groups.items()),
            strict=True))
    LAST_BUILD.update(seconds=time.perf_counter() - t0,
                      built=[n for n in groups if paths[n] not in before[n]],
                      cached=[n for n in groups if paths[n] in before[n]])
    blas_path, blas = numpy_blas() if solvers else ("none", (0, 0, 0, 0))
    out = {}
    for name, fns in groups.items():
        lib = ctypes.CDLL(str(paths[name]))
        nlp = CompiledNlp(name, paths[name], lib,
                          {f.name(): CFunction(lib, f.name(), _spec(f)) for f in fns})
        if solvers:
            setter = getattr(lib, f"{name}_gn_set_blas")
            setter.restype = None
            setter.argtypes = [ctypes.c_void_p] * 4
            setter(*blas)
            fn = getattr(lib, f"{name}_gn_solve")
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_longlong, ctypes.c_double,
                                                   ctypes.c_void_p, ctypes.c_void_p]
            nlp.solve = fn
            nlp.blas = blas_path
        out[name] = nlp
    return out


def _existing(model: CompiledModel, cache: Path | None) -> set[Path]:
    folder = Path(cache) if cache is not None else model.folder / "nlp"
    return set(folder.glob("*.so")) if folder.is_dir() else set()


def compile_all(model: CompiledModel, groups: dict[str, list[ca.Function]]) -> dict:
    """Compile each group of functions (one C file each, in parallel); returns
    {function name: CFunction}. Outputs must be dense."""
    out = {}
    for nlp in compile_groups(model, groups).values():
        out.update(nlp.functions)
    return out
