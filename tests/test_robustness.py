"""End to end: the paper's three disturbance cases and the run without the NDO (issue:
robustness). Each acceptance line of the issue is one test; the runs are shared.

Every line of the issue is reached by the default controller (README, "The disturbance
cases", for the measured values and how sensitive they are).
"""

from __future__ import annotations

import numpy as np
import pytest

from biped_codegen.scenarios import SCENARIOS, run_scenario

CASES = ("slow-disturbance", "push", "noise", "noise-scaled-0.25", "noise-scaled-0.5", "no-ndo")


@pytest.fixture(scope="module")
def runs():
    return {name: run_scenario(name).summary for name in CASES}


def _distance_error(s: dict) -> float:
    return abs(s["distance_m"] - 1.20)


# -- the scenarios are what the issue says --------------------------------------------------------
def test_case1_disturbances_are_the_papers():
    ds = {d["type"]: d for d in SCENARIOS["slow-disturbance"]["disturbances"]}
    pm = ds["ParameterMismatch"]
    assert (pm["mass_scale"], pm["inertia_scale"], pm["com_scale"]) == (1.5, 1.5, 1.5)
    assert (ds["JointFriction"]["k1"], ds["JointFriction"]["k2"]) == (50.0, 6.0)
    assert ds["ConstantTorque"]["torque"] == 30.0
    assert SCENARIOS["slow-disturbance"]["observer"]["c"] == 1000.0
    assert "observer" not in SCENARIOS["no-ndo"]
    # every case-1 scenario runs the same controller (the default one, as the nominal walk),
    # with and without the observer; the noisy ones add only the filter of their noisy sensor
    for name in CASES:
        ctrl = dict(SCENARIOS[name].get("controller", {}))
        if name.startswith("noise"):
            assert ctrl.pop("estimate") == {"measurement_filter": [0.05, 0.01]}, name
        assert ctrl == {}, name
        assert SCENARIOS[name]["disturbances"][:3] == SCENARIOS["slow-disturbance"]["disturbances"]


def test_push_and_noise_are_the_papers():
    push = SCENARIOS["push"]["disturbances"][-1]
    assert (push["type"], push["t"], push["dtheta3_deg"], push["ddtheta3"]) == ("Push", 2.0, 5.0,
                                                                                 1.0)
    noise = SCENARIOS["noise"]["disturbances"][-1]
    assert (noise["theta3_var"], noise["dtheta3_var"]) == (0.01, 0.1)
    for k in (0.25, 0.5):
        scaled = SCENARIOS[f"noise-scaled-{k}"]["disturbances"][-1]
        assert np.isclose(np.sqrt(scaled["theta3_var"]), k * 0.1)
        assert np.isclose(np.sqrt(scaled["dtheta3_var"]), k * np.sqrt(0.1))


def test_summaries_carry_the_observer_and_push_keys(runs):
    for name in CASES:
        s = runs[name]
        for key in ("torque_rms_nm", "torque_rms_above_10hz_nm"):
            assert len(s[key]) == 5, (name, key)
        if name != "no-ndo":
            assert s["observer_rms_truth_nm"] > 10.0, name
            assert s["observer_rms_error_nm"] >= 0.0, name
    for key in ("push_phase", "push_step_length_m", "mean_steady_step_length_m"):
        assert key in runs["push"], key


# -- the NDO against no NDO (the paper's Fig. 12) -------------------------------------------------
def test_slow_disturbance_beats_no_ndo(runs):
    sd, no = runs["slow-disturbance"], runs["no-ndo"]
    if no["fell"] and not sd["fell"]:
        return
    if no["fell"] and sd["fell"]:
        assert sd["fall_time_s"] > no["fall_time_s"] and _distance_error(sd) < _distance_error(no)
        return
    assert _distance_error(sd) < _distance_error(no), (sd["distance_m"], no["distance_m"])


# -- case 1 ---------------------------------------------------------------------------------------
def test_slow_disturbance_walks_and_stops(runs):
    s = runs["slow-disturbance"]
    assert not s["fell"], s["fall_reason"]
    assert _distance_error(s) <= 0.05, s["distance_m"]
    assert s["ended_at_rest"], s["end_reason"]


def test_slow_disturbance_constraints(runs):
    s = runs["slow-disturbance"]
    lo, hi = s["hip_height_m"]
    assert lo >= 0.68 - 0.005 and hi <= 0.72 + 0.005, (lo, hi)
    t_lo, t_hi = s["torso_deg"]
    assert t_lo >= -3.5 and t_hi <= 3.5, (t_lo, t_hi)
    assert s["max_abs_torque_nm"] <= 300.0 + 1e-9
    assert s["min_vertical_reaction_n"] >= -1.0, s["min_vertical_reaction_n"]
    assert s["solver_failures"] <= 0.01 * s["solves"]


def test_slow_disturbance_observer_error(runs):
    s = runs["slow-disturbance"]
    assert s["observer_rms_truth_nm"] > 10.0  # there is a disturbance to estimate
    assert s["observer_rms_error_nm"] <= 0.25 * s["observer_rms_truth_nm"], (
        s["observer_rms_error_nm"], s["observer_rms_truth_nm"])


# -- cases 2 and 3: survived within 0.10 m ---------------------------------------------------------
@pytest.mark.parametrize("name", ["push", "noise", "noise-scaled-0.25", "noise-scaled-0.5"])
def test_push_and_noise_are_survived(runs, name):
    """No fall and 1.20 +- 0.10 m: the push, the paper's noise and the smaller noise levels
    (the filter of the torso sensor is the noise scenarios' only controller difference)."""
    s = runs[name]
    assert not s["fell"], s["fall_reason"]
    assert _distance_error(s) <= 0.10, s["distance_m"]


def _first_touchdown_after(s, t: float) -> dict:
    return next(e for e in s["events"] if e["kind"] == "touchdown" and e["t"] > t)


def test_push_lands_the_next_foot_early(runs):
    """Fig. 8: the foot of the step after the push lands earlier than the same step of
    unpushed case 1 (same run until the push)."""
    s, ref = runs["push"], runs["slow-disturbance"]
    t_push = next(e["t"] for e in s["events"] if e["kind"] == "push")
    before = [[e["t"] for e in r["events"] if e["kind"] == "touchdown" and e["t"] < t_push]
              for r in (s, ref)]
    assert before[0] == pytest.approx(before[1], abs=1e-9)  # the same walk until the push
    early = _first_touchdown_after(ref, t_push)["t"] - _first_touchdown_after(s, t_push)["t"]
    assert early > 0.1, early


def test_push_shortens_the_step(runs):
    """The issue's line: the step closed by the first touchdown after the push is at least
    10 % shorter than the mean steady step (README: against the same step of unpushed case 1
    it is not shorter; it lands early)."""
    s = runs["push"]
    assert not s["fell"], s["fall_reason"]
    assert s["push_step_length_m"] is not None and s["mean_steady_step_length_m"] is not None
    assert s["push_step_length_m"] <= 0.9 * s["mean_steady_step_length_m"], (
        s["push_step_length_m"], s["mean_steady_step_length_m"])


# -- case 3 ---------------------------------------------------------------------------------------
def test_noise_costs_high_frequency_torque(runs):
    """Fig. 11: with the paper's sensor noise the torques carry more content above 10 Hz than
    in case 1 alone (compared over the runs' own lengths: RMS, not energy)."""
    hf_noise = np.linalg.norm(runs["noise"]["torque_rms_above_10hz_nm"])
    hf_case1 = np.linalg.norm(runs["slow-disturbance"]["torque_rms_above_10hz_nm"])
    assert hf_noise > hf_case1, (hf_noise, hf_case1)
