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


def _residuals(contact: dict, dsp: bool) -> int:
    """Residual count of the monolithic problem under ``controller.contact`` = contact."""
    from biped_codegen.compiled import load_model
    from biped_codegen.control.config import ControllerConfig
    from biped_codegen.control.nlp import Problem
    from biped_codegen.params import CONTROL_DT, default_params

    cfg = ControllerConfig.from_dict({"architecture": "monolithic", "contact": contact})
    p = default_params()
    prob = Problem("mono", monolithic.JOINTS, dsp, monolithic.terms, cfg, load_model(),
                   CONTROL_DT, (p.heel, p.toe))
    return int(prob.symbols[2].numel())


def test_monolithic_follows_the_swing_settings_of_the_series():
    # contact.capture_stepping and contact.dsp_push_off change the series' swing NMPC; the
    # monolithic problem, built from the same terms, used to ignore both
    from biped_codegen.control import swing

    base = {"enabled": True}
    ssp_paper = _residuals(base, dsp=False)
    ssp_capture = _residuals({**base, "capture_stepping": True}, dsp=False)
    assert ssp_paper != ssp_capture
    horizon = 3
    # the rear leg held near eq. 20's zero in DSP, unless it pushes off (the series' swing
    # NMPC then tracks the speed with it, a term the monolithic has once already)
    held = _residuals(base, dsp=True)
    pushing = _residuals({**base, "dsp_push_off": True}, dsp=True)
    assert held - pushing == len(swing.JOINTS) * horizon
