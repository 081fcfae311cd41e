"""The monolithic baseline (``nominal-monolithic``, control/monolithic.py): what its cost
achieves on the nominal walk. It does not yet pass every line of the walking issue (steady
speed, settling and the torso band are missed); these tests hold what it does."""

from __future__ import annotations

import pytest

from biped_codegen.control import monolithic, stance, torso
from biped_codegen.scenarios import run_scenario


@pytest.fixture(scope="module")
def mono():
    return run_scenario("nominal-monolithic").summary


def test_monolithic_cost_counts_the_support_band_once():
    assert stance.support_band in monolithic.STANCE_PER_STEP
    assert stance.support_band in torso.PER_STEP  # the series torso NMPC keeps it
    assert stance.support_band not in monolithic.TORSO_PER_STEP


def test_monolithic_lifts_off_without_driving_the_foot_back_into_the_ground(mono):
    # the summed cost's DSP torques, held after the lift-off, pushed the lifted foot into the
    # ground: six rear touchdowns in 0.2 s, then a fall at 0.214 s
    early = [e for e in mono["events"] if e["t"] < 0.5]
    assert not [e for e in early if e["kind"] == "rear-touchdown"], early
    assert [e["kind"] for e in early].count("lift-off") == 1, early


def test_monolithic_walks_the_nominal_distance_and_stops(mono):
    assert not mono["fell"], mono["fall_reason"]
    assert mono["ended_at_rest"], mono["end_reason"]
    assert abs(mono["distance_m"] - 1.20) <= 0.05
    assert mono["steps"] >= 3


def test_monolithic_solver_figures(mono):
    assert mono["solves"] > 100
    assert mono["solver_failures"] == 0
