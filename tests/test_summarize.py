"""``results.summarize`` on small synthetic logs: the steady window, the observer's error
window, the push step and the torque content above 10 Hz.

Every expected value is computed here from the definition of the figure (not recorded from a
run), on logs built row by row with :class:`biped_codegen.log.Log`; the plant, the scenario
and the controller are stand-ins with only what ``summarize`` reads.
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from biped_codegen.control import ControllerConfig
from biped_codegen.log import Log
from biped_codegen.plant import PlantConfig, Validity
from biped_codegen.results import summarize

DT = 0.02  # s, the log's row spacing (one row per control interval)


def make_log(n: int, com_x=None, phase=None, u=None, disturbance=None) -> Log:
    """A log of n rows at DT: the given columns, zeros (or SSP) elsewhere."""
    log = Log()
    t = DT * np.arange(n)
    com_x = np.zeros(n) if com_x is None else np.asarray(com_x, dtype=float)
    phase = np.zeros(n, dtype=int) if phase is None else np.asarray(phase)
    u = np.zeros((n, 5)) if u is None else np.asarray(u, dtype=float)
    dist = np.zeros((n, 5)) if disturbance is None else np.asarray(disturbance, dtype=float)
    dcom = np.gradient(com_x, DT) if n > 1 else np.zeros(n)
    for k in range(n):
        log.append(t=t[k], phase=int(phase[k]), steps=0, theta=np.zeros(5), dtheta=np.zeros(5),
                   u=u[k], base_x=0.0, rear_x=math.nan, com=np.array([com_x[k], 0.8]),
                   dcom=np.array([dcom[k], 0.0]), hip=np.array([com_x[k], 0.75]),
                   swing_tip=np.zeros(2), reaction=np.zeros(4), disturbance=dist[k],
                   cop=math.nan)
    return log


def touchdown(log: Log, t: float, step_length: float) -> None:
    log.event(t, "touchdown", step=len([e for e in log.events if e["kind"] == "touchdown"]) + 1,
              step_length=step_length, impulse=[0.0, 1.0], kinetic_loss=0.0, base_x=0.0)


def run_summary(log: Log, fall=None, end_reason: str = "t_max", validity=None,
                config=None) -> dict:
    cfg = ControllerConfig()
    sc = SimpleNamespace(name="synthetic", description="a made-up log", controller=cfg)
    plant = SimpleNamespace(log=log, validity=validity or Validity(), fall=fall)
    if config is not None:
        plant.config = config
    ctrl = SimpleNamespace(
        stats={"failures": 0, "max_iter": 0, "solves": 0, "inner_clipped": 0},
        timing=lambda: {"control_step": {"median": 1.0}},
    )
    summary = summarize(sc, plant, ctrl, end_reason, None, 0.0)
    json.dumps(summary, allow_nan=False)  # always plain JSON
    return summary


# -- the steady window -------------------------------------------------------------------------
def test_steady_window_from_the_second_touchdown_until_alpha_drops():
    """The CoM walks at 0.3 m/s; alpha (eq. 12) drops below 0.95 once the CoM has travelled
    x* = distance - 2 sigma atanh(0.95). The window runs from the second touchdown to the
    first row past x*, the steady speed is the CoM's speed over it, and its steps are the
    touchdowns inside it."""
    speed, n = 0.3, 260
    t = DT * np.arange(n)
    log = make_log(n, com_x=0.1 + speed * t)
    tds = [(0.51, 0.30), (1.01, 0.31), (2.01, 0.32), (3.01, 0.33), (4.5, 0.2)]
    for t_td, length in tds:
        touchdown(log, t_td, length)
    paper = ControllerConfig().paper
    x_star = paper.distance - 2.0 * paper.sigma * math.atanh(0.95)
    t1 = float(t[np.nonzero(speed * t > x_star)[0][0]])
    s = run_summary(log)
    assert s["steady_window_s"] == [1.01, t1]
    assert 3.01 < t1 < 4.5  # the last touchdown is past the window
    assert s["steady_speed_mps"] == pytest.approx(speed, rel=1e-12)
    assert s["steady_step_lengths_m"] == [0.31, 0.32, 0.33]
    assert s["step_lengths_m"] == [length for _, length in tds] and s["steps"] == 5
    assert s["distance_m"] == pytest.approx(speed * t[-1], rel=1e-12)
    assert s["duration_s"] == t[-1]


def test_no_steady_window_before_the_second_touchdown():
    log = make_log(50, com_x=0.3 * DT * np.arange(50))
    touchdown(log, 0.5, 0.3)
    s = run_summary(log)
    assert s["steady_window_s"] is None and s["steady_speed_mps"] is None
    assert s["steady_step_lengths_m"] == []


# -- the observer's error window ---------------------------------------------------------------
def test_observer_error_over_single_support_outside_impacts():
    """Rows kept: SSP, not within 0.1 s after a touchdown, estimate finite. The kept rows have
    an error of 1 N m on every joint and a truth of 2 N m; every other row is far off, so any
    of them counted would show."""
    n = 100
    t = DT * np.arange(n)
    phase = np.where((t > 0.61) & (t < 0.79), 1, 0)  # a DSP stretch, 0.62 .. 0.78 s
    truth = np.full((n, 5), 2.0)
    est = truth + 1.0
    td = 1.01
    after_impact = (t >= td) & (t < td + 0.1)
    est[phase == 1] = 500.0
    truth[phase == 1] = -40.0
    est[after_impact] = -300.0
    est[[3, 4]] = np.nan  # no estimate yet
    log = make_log(n, phase=phase, disturbance=truth)
    log.set_extra("estimate", est)
    touchdown(log, td, 0.3)
    kept = (phase == 0) & ~after_impact
    kept[[3, 4]] = False
    assert kept.sum() == 100 - 9 - 5 - 2  # 9 DSP rows, 5 after the impact, 2 NaN
    s = run_summary(log)
    assert s["observer_rms_error_nm"] == pytest.approx(math.sqrt(5.0), rel=1e-12)
    assert s["observer_rms_truth_nm"] == pytest.approx(math.sqrt(5.0 * 4.0), rel=1e-12)


def test_observer_figures_absent_without_an_estimate_and_none_without_kept_rows():
    assert "observer_rms_error_nm" not in run_summary(make_log(20))
    log = make_log(20, phase=np.ones(20, dtype=int))  # all DSP: nothing observable
    log.set_extra("estimate", np.ones((20, 5)))
    s = run_summary(log)
    assert s["observer_rms_error_nm"] is None and s["observer_rms_truth_nm"] is None


# -- the push step -----------------------------------------------------------------------------
@pytest.mark.parametrize(("last_before", "phase"), [("touchdown", "DSP"), ("lift-off", "SSP")])
def test_push_phase_and_the_step_after_it(last_before, phase):
    """The push's phase is DSP when the last touchdown / lift-off before it is a touchdown;
    its step is the one the first touchdown after it closes; the mean steady step is over the
    steady window's steps."""
    speed, n = 0.3, 260
    log = make_log(n, com_x=speed * DT * np.arange(n))
    touchdown(log, 0.51, 0.30)
    touchdown(log, 1.01, 0.31)
    touchdown(log, 1.51, 0.35)
    if last_before == "lift-off":
        log.event(1.71, "lift-off", cause="controller")
    log.event(2.0, "push", delta_theta=[0, 0, 0.087, 0, 0], delta_dtheta=[0, 0, 1.0, 0, 0])
    touchdown(log, 2.31, 0.25)
    touchdown(log, 2.81, 0.33)
    s = run_summary(log)
    assert s["push_time_s"] == 2.0 and s["push_phase"] == phase
    assert s["push_step_length_m"] == 0.25
    assert s["steady_step_lengths_m"] == [0.31, 0.35, 0.25, 0.33]
    assert s["mean_steady_step_length_m"] == pytest.approx(np.mean([0.31, 0.35, 0.25, 0.33]))


def test_push_without_a_later_touchdown_and_no_push():
    log = make_log(50)
    log.event(0.5, "push", delta_theta=[0.0] * 5, delta_dtheta=[0.0] * 5)
    s = run_summary(log)
    assert s["push_phase"] == "SSP" and s["push_step_length_m"] is None
    assert s["mean_steady_step_length_m"] is None
    assert "push_time_s" not in run_summary(make_log(50))


# -- torque content above 10 Hz ----------------------------------------------------------------
def test_torque_rms_and_its_content_above_10_hz():
    """u_j = c_j + a_j sin(2 pi 3 t) + b_j sin(2 pi 20 t) over 100 rows at 50 Hz (2 s: both
    tones on FFT bins). RMS = sqrt(c^2 + a^2/2 + b^2/2); above 10 Hz only b: b / sqrt(2)."""
    n = 100
    t = DT * np.arange(n)
    c = np.array([10.0, -5.0, 0.0, 2.0, 30.0])
    a = np.array([40.0, 0.0, 7.0, 1.0, 0.0])
    b = np.array([0.0, 3.0, 7.0, 20.0, 0.5])
    u = c + a * np.sin(2 * np.pi * 3.0 * t)[:, None] + b * np.sin(2 * np.pi * 20.0 * t)[:, None]
    s = run_summary(make_log(n, u=u))
    np.testing.assert_allclose(s["torque_rms_nm"], np.sqrt(c**2 + a**2 / 2 + b**2 / 2),
                               rtol=1e-12)
    np.testing.assert_allclose(s["torque_rms_above_10hz_nm"], b / math.sqrt(2), rtol=0,
                               atol=1e-10)
    assert s["max_abs_torque_nm"] == pytest.approx(np.abs(u).max())
    assert s["torque_saturated_fraction"] == 0.0


def test_torque_content_needs_eight_rows():
    s = run_summary(make_log(7, u=np.ones((7, 5))))
    assert "torque_rms_nm" not in s and "torque_rms_above_10hz_nm" not in s


def test_summary_of_a_fall_and_of_no_fall():
    s = run_summary(make_log(10))
    assert s["fell"] is False and s["fall_reason"] is None and s["fall_time_s"] is None
    assert "last_finite_state" not in s  # only a diverged run has it
    fall = SimpleNamespace(t=0.1, reason="hip below 0.5 m", last_finite_state=None)
    s = run_summary(make_log(10), fall=fall, end_reason="fall")
    assert s["fell"] is True and s["fall_reason"] == "hip below 0.5 m"
    assert s["fall_time_s"] == 0.1 and s["end_reason"] == "fall" and not s["ended_at_rest"]
    assert "last_finite_state" not in s


# -- the contact figures -----------------------------------------------------------------------
def test_contact_figures_for_every_plant():
    """The keys of issue 13, from the plant's validity and config: the engine, the check mode
    and the delay; episodes per kind, the first violation and every episode in time order;
    the old contact keys keep their names."""
    v = Validity(contact_violations={"lift": 1, "slip": 0, "cop": 2, "impact": 0,
                                     "penetration": 0},
                 first_contact_violation={"t": 0.1, "kind": "cop", "foot": "base"},
                 contact_episodes=[{"t": 0.3, "t_end": 0.31, "kind": "cop", "foot": "base"},
                                   {"t": 0.1, "t_end": 0.2, "kind": "cop", "foot": "base"},
                                   {"t": 0.2, "t_end": 0.2, "kind": "lift", "foot": "rear"}],
                 max_foot_slip=0.019, max_liftoff_rear_load=250.0, liftoff_refusals=3,
                 max_cop_excursion=0.4, max_friction_ratio=1.2, min_vertical_reaction=-5.0,
                 min_vertical_reaction_touchdown=-144.0, min_swing_tip_height=-0.0089)
    cfg = PlantConfig(engine="mujoco", contact_check="strict", delay_s=0.005)
    s = run_summary(make_log(10), validity=v, config=cfg)
    assert s["plant"] == "mujoco" and s["contact_check"] == "strict" and s["delay_s"] == 0.005
    assert s["contact_violations"] == v.contact_violations
    assert s["first_contact_violation"] == {"t": 0.1, "kind": "cop", "foot": "base"}
    assert [e["t"] for e in s["contact_violation_episodes"]] == [0.1, 0.2, 0.3]
    assert s["max_foot_slip_m"] == 0.019 and s["max_liftoff_rear_load_n"] == 250.0
    assert s["liftoff_refusals"] == 3
    assert s["max_penetration_m"] is None  # a hybrid Validity: no soft contact, no foot pitch
    assert s["max_loaded_foot_pitch_deg"] is None
    assert (s["max_cop_excursion_m"], s["max_friction_ratio"], s["min_vertical_reaction_n"],
            s["min_vertical_reaction_touchdown_interval_n"], s["min_swing_tip_height_m"]) == (
        0.4, 1.2, -5.0, -144.0, -0.0089)


def test_contact_figures_of_a_clean_run_and_of_a_stand_in_without_config():
    s = run_summary(make_log(10), validity=Validity(
        contact_violations={k: 0 for k in ("lift", "slip", "cop", "impact", "penetration")}))
    assert s["plant"] == "hybrid" and s["contact_check"] == "ideal" and s["delay_s"] == 0.0
    assert s["first_contact_violation"] is None and s["contact_violation_episodes"] == []
    assert set(s["contact_violations"].values()) == {0} and s["liftoff_refusals"] == 0
