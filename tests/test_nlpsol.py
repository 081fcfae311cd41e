"""IPOPT and sqpmethod on the Gauss-Newton solver's problem (control/solvers.NlpSol: the same
least-squares objective, bounds as bounds, the Gauss-Newton Hessian): on problems recorded
from a short nominal walk they converge, inside the bounds, to an objective no worse than the
Gauss-Newton solution's (within a tolerance; IPOPT often finds a lower one). sqpmethod's QP
solver is a setting (``controller.solver.options.qpsol``) whose default survives the walk that
CasADi 3.8.2's qrqp corrupted the heap in."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import record_solves

from biped_codegen.control.config import ControllerConfig, Solver
from biped_codegen.control.series import Controller
from biped_codegen.control.solvers import SQP_QPSOL, NlpSol


@pytest.fixture(scope="module")
def recorded():
    """(key, U0, P) of every 4th solve of the first 0.8 s of the nominal walk."""
    return record_solves("nominal", 0.8)[::4]


@pytest.mark.parametrize("method", ["ipopt", "sqpmethod"])
def test_nlpsol_reaches_the_gauss_newton_objective(recorded, method):
    gn = Controller()
    cfg = replace(ControllerConfig(), solver=Solver(method=method))
    nlp = Controller(config=cfg)
    assert isinstance(nlp.solvers[("stance", False)], NlpSol)
    bad = 0
    for key, U0, P in recorded:
        Ug, ig = gn.solvers[key].solve(U0, P)
        Un, info = nlp.solvers[key].solve(U0, P)
        prob = nlp.problems[key]
        assert np.all(Un >= prob.lb) and np.all(Un <= prob.ub)
        assert not info.failed, info.status
        F_n = float(prob.objective(Un, P))
        assert info.objective == pytest.approx(F_n, rel=1e-6, abs=1e-6)  # U clipped to the bounds
        bad += F_n > ig.objective + 1e-3 * (1.0 + abs(ig.objective))
    assert bad <= 0.05 * len(recorded), f"{bad} of {len(recorded)} above the GN objective"


def _sqp(**options) -> ControllerConfig:
    return replace(ControllerConfig(), solver=Solver(method="sqpmethod", options=options))


#: nominal-sqp with the gate width at which qrqp (CasADi 3.8.2) wrote past a heap block: with
#: qrqp this run killed the process (munmap_chunk(): invalid pointer) or stepped 0.57 m and fell
_GATE_REPRO = """
import copy, json
from biped_codegen.scenarios import SCENARIOS, run_scenario
from biped_codegen.overrides import parse_overrides, apply_overrides
sc = apply_overrides(copy.deepcopy(SCENARIOS["nominal-sqp"]),
                     parse_overrides(["controller.soft.gate_width=0.015", "t_max=1.5"]))
s = run_scenario(sc).summary
print(json.dumps({k: s[k] for k in ("solver_failures", "solves", "end_reason",
                                    "step_lengths_m")}))
"""


def test_sqp_default_qp_solver_survives_the_qrqp_crash_walk():
    """In a subprocess: a heap overwrite kills the interpreter, not the test session."""
    assert SQP_QPSOL != "qrqp"
    proc = subprocess.run([sys.executable, "-c", _GATE_REPRO], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    # <= 1 %, the failed-solve line of robustness._constraints_ok (at IPOPT's tolerance, 1e-6,
    # one solve of 225 stops short here)
    assert s["solves"] > 200 and s["solver_failures"] <= 0.01 * s["solves"], s
    assert s["end_reason"] == "t_max" and s["step_lengths_m"], s
    assert max(s["step_lengths_m"]) < 0.35, s  # qrqp's run stepped 0.57 m


def test_sqp_qp_solver_is_checked_and_quiet(recorded, capfd):
    with pytest.raises(ValueError, match=r"controller\.solver\.options\.qpsol"):
        Controller(config=_sqp(qpsol="no-such-qp"))
    cfg = replace(ControllerConfig(), solver=Solver(method="ipopt", options={"qpsol": "daqp"}))
    with pytest.raises(ValueError, match=r"controller\.solver\.options\.qpsol"):
        Controller(config=cfg)
    key, U0, P = recorded[0]
    capfd.readouterr()
    Controller(config=_sqp()).solvers[key].solve(U0, P)  # qpOASES: a banner at every build
    # qpsol_options merge into the plugin's own, nested dicts too (osqp's verbose stays off)
    osqp = Controller(config=_sqp(qpsol="osqp", qpsol_options={"osqp": {"eps_abs": 1e-6}}))
    assert not osqp.solvers[key].solve(U0, P)[1].failed
    assert capfd.readouterr().out == ""
    # qrqp stays selectable (built here, not solved: the module docstring of solvers.py)
    assert isinstance(Controller(config=_sqp(qpsol="qrqp")).solvers[key], NlpSol)


@pytest.mark.parametrize("name", ["nominal-ipopt", "nominal-sqp"])
def test_exact_solver_scenarios_pass_the_nominal_lines(name):
    """Issue 15 item 4: the named scenarios (eq. 19's switch at EXACT_SOLVER_GATE_WIDTH, both
    solvers at IPOPT's tolerance) keep every nominal line with <= 1 % failed solves. At the
    default 5 mm switch both missed the settling line (README: 4 of 33 neighbours)."""
    from biped_codegen.robustness import nominal_lines
    from biped_codegen.scenarios import EXACT_SOLVER_GATE_WIDTH, SCENARIOS, run_scenario

    sc = SCENARIOS[name]
    assert sc["controller"]["soft"]["gate_width"] == EXACT_SOLVER_GATE_WIDTH
    s = run_scenario(copy.deepcopy(sc)).summary
    assert s["solver_failures"] <= 0.01 * s["solves"], s["solver_failures"]
    lines = nominal_lines(s)
    assert all(lines.values()), (lines, s["steady_step_lengths_m"], s["steady_speed_mps"])
