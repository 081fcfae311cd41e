"""IPOPT and sqpmethod on the Gauss-Newton solver's problem (control/solvers.NlpSol: the same
least-squares objective, bounds as bounds, the Gauss-Newton Hessian): on problems recorded
from a short nominal walk they converge, inside the bounds, to an objective no worse than the
Gauss-Newton solution's (within a tolerance; IPOPT often finds a lower one)."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from biped_codegen.control.config import ControllerConfig, Solver
from biped_codegen.control.series import Controller
from biped_codegen.control.solvers import NlpSol
from biped_codegen.scenarios import SCENARIOS, run_scenario


@pytest.fixture(scope="module")
def recorded():
    """(key, U0, P) of every 4th solve of the first 0.8 s of the nominal walk."""
    sc = copy.deepcopy(SCENARIOS["nominal"])
    sc.update(name="nominal", t_max=0.8)
    calls: list[tuple] = []
    real = Controller.solve_series

    def recording(self, meas, theta, dtheta, dsp):
        for key, s in self.solvers.items():
            if not hasattr(s, "_rec"):
                solve = s.solve

                def rec(U0, P, key=key, solve=solve):
                    calls.append((key, U0.copy(), P.copy()))
                    return solve(U0, P)

                s.solve, s._rec = rec, True
        return real(self, meas, theta, dtheta, dsp)

    Controller.solve_series = recording
    try:
        run_scenario(sc)
    finally:
        Controller.solve_series = real
    return calls[::4]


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
