"""IPOPT and sqpmethod on the Gauss-Newton solver's problem (control/solvers.NlpSol: the same
least-squares objective, bounds as bounds, the Gauss-Newton Hessian): on problems recorded
from a short nominal walk they converge, inside the bounds, to an objective no worse than the
Gauss-Newton solution's (within a tolerance; IPOPT often finds a lower one)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import record_solves

from biped_codegen.control.config import ControllerConfig, Solver
from biped_codegen.control.series import Controller
from biped_codegen.control.solvers import NlpSol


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
