"""The optional settled start (scenario key ``start``, issue 14): validation, the default
unchanged, the settle's stand and the constant torque's ramp."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biped_codegen.scenarios import (
    SCENARIOS,
    ScenarioError,
    StartSettings,
    get_scenario,
    merge,
    run_scenario,
)


@pytest.mark.parametrize(
    ("start", "match"),
    [
        ([0.5], r"start: expected a table"),
        ({"settle": 0.5}, r"start\.settle: unknown key \(allowed: ramp_s, settle_s\)"),
        ({"settle_s": -0.1}, r"start\.settle_s: must be a finite number of seconds >= 0"),
        ({"ramp_s": math.inf}, r"start\.ramp_s: must be a finite number of seconds >= 0"),
        ({"ramp_s": math.nan}, r"start\.ramp_s: must be a finite"),
        ({"settle_s": True}, r"start\.settle_s: expected a number"),
        ({"ramp_s": "0.5"}, r"start\.ramp_s: expected a number"),
        ({"settle_s": 20.0}, r"start\.settle_s: must be shorter than t_max = 20.0 s"),
    ],
)
def test_start_table_is_validated(start, match):
    with pytest.raises(ScenarioError, match=match):
        get_scenario({"start": start})


def test_start_absent_or_empty():
    assert get_scenario("nominal").start is None
    sc = get_scenario({"start": {}})
    assert sc.start == StartSettings(0.0, 0.0)
    sc = get_scenario({"start": {"settle_s": 0.5, "ramp_s": 1}})
    assert sc.start == StartSettings(0.5, 1.0)


def test_ramp_fraction():
    st = StartSettings(ramp_s=0.5)
    assert [st.ramp(t) for t in (-1.0, 0.0, 0.25, 0.5, 2.0)] == [0.0, 0.0, 0.5, 1.0, 1.0]
    assert StartSettings().ramp(0.0) == 1.0  # no ramp: on from t = 0


@pytest.mark.parametrize("name", ["nominal", "slow-disturbance"])
def test_empty_start_changes_nothing(name):
    short = {"name": name, "t_max": 0.3}
    a = run_scenario(merge(SCENARIOS[name], short))
    b = run_scenario(merge(SCENARIOS[name], {**short, "start": {}}))
    for key in ("theta", "dtheta", "u", "reaction"):
        np.testing.assert_array_equal(a.log.arrays()[key], b.log.arrays()[key])
    assert "start" not in a.summary and b.summary["start"] == {"settle_s": 0.0, "ramp_s": 0.0}


def test_settle_stands_then_walks():
    r = run_scenario(merge(SCENARIOS["nominal"], {"start": {"settle_s": 0.5}, "t_max": 0.8}))
    ev = r.summary["events"]
    settled = [e["t"] for e in ev if e["kind"] == "settled"]
    lifts = [e["t"] for e in ev if e["kind"] == "lift-off"]
    assert settled == [pytest.approx(0.5)]
    assert lifts and min(lifts) > 0.5  # no lift-off during the settle, the walk after it
    a = r.log.arrays()
    during = a["t"] <= 0.5
    assert np.all(a["phase"][during] == a["phase"][0])  # DSP throughout the settle
    com = a["com"][during, 0]
    assert np.abs(com - com[0]).max() < 2e-3  # held at the start CoM (m)
    assert not r.summary["fell"]


def test_a_long_settle_is_not_the_rest():
    r = run_scenario(merge(SCENARIOS["nominal"], {"start": {"settle_s": 1.3}, "t_max": 1.4}))
    assert r.summary["end_reason"] == "t_max"  # standing > 1 s on purpose did not end the run


@pytest.mark.parametrize("observer", [None, {"c": 1000.0}])
def test_constant_torque_ramps_in(observer):
    """Torque only, no mismatch or friction: the plant's true disturbance on theta5 is the
    ramped 30 N m (per sample with the observer's inner loop, per interval without)."""
    sc = {"disturbances": [{"type": "ConstantTorque", "torque": 30.0}], "t_max": 0.2,
          "start": {"ramp_s": 0.1}}
    if observer:
        sc["observer"] = observer
    a = run_scenario(sc).log.arrays()
    t, q5 = a["t"], a["disturbance"][:, 4]
    lag = 0.0 if observer else 0.02  # the interval's value is the one at its start
    expected = 30.0 * np.clip((t - lag) / 0.1, 0.0, 1.0)
    expected[0] = 0.0
    np.testing.assert_allclose(q5, expected, atol=1e-9)
