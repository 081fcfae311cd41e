"""The Gauss-Newton solve in C (``jit.GN_TEMPLATE``) against the Python loop, the reference:
on problems recorded from a short closed-loop walk (nominal and slow-disturbance, DSP and SSP)
the same iterates (bit for bit with numpy's BLAS, to 1e-9 with the plain C loops), the same
status and iteration count, and closed-loop walks with the same logs."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
from conftest import record_solves

from biped_codegen.control import jit
from biped_codegen.control.config import ControllerConfig, Solver
from biped_codegen.control.series import Controller
from biped_codegen.control.solvers import CGaussNewton, GaussNewton, gn_loop
from biped_codegen.scenarios import SCENARIOS, run_scenario

PYTHON = replace(ControllerConfig(), solver=Solver(options={"loop": "python"}))


def _recorded(name: str, t_max: float) -> list[tuple]:
    """(key, U0, P) of every solve of a closed-loop run of ``name`` for ``t_max`` s."""
    return record_solves(name, t_max)


@pytest.fixture(scope="module")
def problems():
    out = _recorded("nominal", 1.2) + _recorded("slow-disturbance", 0.6)
    assert {key[1] for key, _, _ in out} == {False, True}  # SSP and DSP problems
    return out


@pytest.fixture(scope="module")
def controllers():
    c, py = Controller(), Controller(config=PYTHON)
    assert isinstance(c.solvers[("stance", False)], CGaussNewton)
    assert isinstance(py.solvers[("stance", False)], GaussNewton)
    return c, py


def test_the_default_is_the_c_loop_and_the_python_loop_is_an_option():
    assert gn_loop(Solver()) == "c"
    assert gn_loop(Solver(options={"loop": "python"})) == "python"
    with pytest.raises(ValueError, match="loop"):
        gn_loop(Solver(options={"loop": "fortran"}))
    with pytest.raises(ValueError, match="controller.solver.options"):
        gn_loop(Solver(options={"max_iter": 3}))


def test_same_iterates_as_the_python_loop(problems, controllers):
    c, py = controllers
    assert c.solvers[("stance", False)].nlp.blas != "loops"  # numpy's BLAS was found
    worst = 0.0
    for key, U0, P in problems:
        Uc, ic = c.solvers[key].solve(U0, P)
        Up, ip = py.solvers[key].solve(U0, P)
        assert (ic.status, ic.iterations) == (ip.status, ip.iterations), key
        worst = max(worst, float(np.max(np.abs(Uc - Up))))
        assert ic.objective == ip.objective
    assert worst <= 1e-12  # measured: 0.0 (bit-identical) on 1635 recorded problems
    print(f"\nC vs Python Gauss-Newton on {len(problems)} problems: max |dU| {worst:.1e} N m")


def test_plain_c_loops_agree_to_rounding(problems, controllers):
    """Without numpy's BLAS (another summation order) the solutions agree to rounding: within
    1e-11 of the solution's size (N m). Measured: at most 4.9e-12 relative (1.05e-9 N m on a
    12-iteration DSP stance problem with |U| = 214 N m) on a machine whose OpenBLAS kernels
    sum in yet another order; below 1e-12 on most problems."""
    c, py = controllers
    libs = {s.nlp.name: s.nlp for s in c.solvers.values()}
    for nlp in libs.values():
        getattr(nlp.lib, f"{nlp.name}_gn_set_blas")(None, None, None, None)
    try:
        same_it = 0
        for key, U0, P in problems[::3]:
            Uc, ic = c.solvers[key].solve(U0, P)
            Up, ip = py.solvers[key].solve(U0, P)
            same_it += ic.iterations == ip.iterations
            if ic.iterations == ip.iterations:
                scale = max(1.0, float(np.max(np.abs(Up))))
                np.testing.assert_allclose(Uc, Up, rtol=0, atol=1e-11 * scale)
            else:  # a termination test flipped: both are converged to the tolerance
                assert abs(ic.objective - ip.objective) <= 1e-6 * (1 + abs(ip.objective))
        assert same_it >= 0.99 * len(problems[::3])
    finally:
        _, addrs = jit.numpy_blas()
        for nlp in libs.values():
            getattr(nlp.lib, f"{nlp.name}_gn_set_blas")(*addrs)


def test_closed_loop_logs_are_identical():
    logs = {}
    for loop in ("c", "python"):
        sc = copy.deepcopy(SCENARIOS["nominal"])
        sc.update(name="nominal", t_max=3.0)  # lift-off and touchdowns
        if loop == "python":
            sc["controller"] = {"solver": {"options": {"loop": "python"}}}
        res = run_scenario(sc)
        logs[loop] = (res.log.arrays(), res.summary)
    (a, sa), (b, sb) = logs["c"], logs["python"]
    for k in a:
        if k != "events":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert sa["events"] == sb["events"] and sa["distance_m"] == sb["distance_m"]
    assert sa["solves"] == sb["solves"]
