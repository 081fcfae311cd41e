"""End to end: the nominal walk from standing to a stop after 1.2 m (issue: trajectory-free
walking). Each line of the issue's acceptance list is one assertion; the runs are shared."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biped_codegen.control.config import ControllerConfig
from biped_codegen.control.support import w2_swing
from biped_codegen.params import default_params
from biped_codegen.scenarios import run_scenario


@pytest.fixture(scope="module")
def nominal():
    return run_scenario("nominal").summary


def test_nominal_does_not_fall_and_stops_at_rest(nominal):
    assert not nominal["fell"], nominal["fall_reason"]
    assert nominal["ended_at_rest"], nominal["end_reason"]
    assert nominal["duration_s"] < 20.0


def test_nominal_distance(nominal):
    assert abs(nominal["distance_m"] - 1.20) <= 0.05


def test_nominal_steady_speed_and_steps(nominal):
    assert nominal["steady_speed_mps"] is not None
    assert abs(nominal["steady_speed_mps"] - 0.30) <= 0.03
    assert nominal["steps"] >= 3
    steady = nominal["steady_step_lengths_m"]
    assert len(steady) >= 2, steady
    a, b = steady[-2:]
    assert abs(a - b) <= 0.10 * max(a, b), steady


def test_nominal_constraints(nominal):
    lo, hi = nominal["hip_height_m"]
    assert lo >= 0.68 - 0.005 and hi <= 0.72 + 0.005
    t_lo, t_hi = nominal["torso_deg"]
    assert t_lo >= -3.5 and t_hi <= 3.5
    assert nominal["max_abs_torque_nm"] <= 300.0 + 1e-9
    assert nominal["min_vertical_reaction_n"] >= -1.0
    assert nominal["solver_failures"] <= 0.01 * nominal["solves"]


def test_literal_reading_stalls():
    """The paper read literally takes no real step (README: 'nominal-literal')."""
    s = run_scenario("nominal-literal").summary
    assert s["steps"] == 0
    assert s["distance_m"] < 0.5


def test_w2_is_monotone_and_saturated():
    cfg = ControllerConfig().paper
    toe = default_params().toe
    xs = np.linspace(-0.2, 0.6, 801)
    w = np.array([float(w2_swing(x, cfg, toe)) for x in xs])
    assert np.all(np.diff(w) >= 0.0)
    assert np.all(np.isfinite(w))
    top = cfg.eta * math.exp((toe + cfg.epsilon) / cfg.epsilon - 1.0)
    assert w[-1] == pytest.approx(top)
    assert w[0] < 1.0 * cfg.eta


def test_nominal_walk_regression_pin(nominal):
    """Regression pin: the nominal walk as recorded when the controller was regrouped (every
    named scenario's log bit-identical across that change). Not an independent truth: a
    deliberate change of behaviour updates these numbers, and says so."""
    assert nominal["steps"] == 6
    assert nominal["distance_m"] == pytest.approx(1.1992673452267388, abs=1e-6)
    np.testing.assert_allclose(
        nominal["step_lengths_m"],
        [0.17855232648361527, 0.20557679986974553, 0.19345716941042126, 0.20739737236401068,
         0.21888548000155483, 0.14741512474797858], rtol=0, atol=1e-6)
