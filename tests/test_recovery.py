"""The push-recovery study (biped_codegen.recovery): the pushed state, a recovery that the
hybrid plant replays cleanly, and the study's input checks."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from biped_codegen import recovery
from biped_codegen.cli import main
from biped_codegen.scenarios import SCENARIOS, merge

PUSH = {"type": "Push", "t": 1.2, "dtheta3_deg": 5.0, "ddtheta3": 0.8}


def _pushed_scenario() -> dict:
    """The strict nominal walk (`nominal-sensed`) pushed in single support at 1.2 s."""
    return merge(SCENARIOS["nominal-sensed"], {"name": "pushed", "disturbances": [PUSH]})


@pytest.fixture(scope="module")
def state(model) -> dict:
    return recovery.pushed_state(_pushed_scenario())


def test_pushed_state_is_the_walk_plus_the_jump(state, model):
    from biped_codegen.scenarios import run_scenario

    assert state["phase"] == 0 and not state["fell"]
    assert state["t_s"] == pytest.approx(1.2)
    walk = run_scenario(merge(SCENARIOS["nominal-sensed"], {"name": "walk", "t_max": 1.2 + 1e-6}))
    a = walk.log.arrays()
    i = int(np.argmin(np.abs(a["t"] - 1.2)))
    jump = np.zeros(5)
    jump[2] = math.radians(5.0)
    np.testing.assert_allclose(state["theta"], a["theta"][i] + jump, atol=1e-12)
    np.testing.assert_allclose(state["dtheta"] - a["dtheta"][i], [0, 0, 0.8, 0, 0], atol=1e-12)
    assert state["robot"] == {}  # the nominal robot, no disturbance but the push


def test_one_step_recovery_replays_on_the_hybrid_plant(state, model):
    """A recovery solved on the NLP's RK4 nodes, replayed open loop on the plant's own
    integrator, impact and strict contact check: the touchdown comes when planned and the
    capture point ends over the new sole, with no contact violation."""
    spec = recovery.RecoverySpec(steps=1)
    rec = recovery.recover(spec, state["theta"], state["dtheta"], model=model)
    assert rec.caught, rec.status
    assert rec.step_x_m[0] >= spec.min_step - 1e-6
    assert rec.figures["hip_height_m"][0] >= spec.hip_min - 1e-6
    assert abs(rec.figures["torso_deg"][1]) <= spec.torso_max_deg + 1e-6
    out = recovery.replay(rec, state["theta"], state["dtheta"], model=model)
    assert out["fall"] is None, out
    assert not any(out["contact_violations"].values())
    assert len(out["touchdowns"]) == 1
    assert out["touchdowns"][0]["t_s"] == pytest.approx(rec.durations_s[0], abs=0.003)
    params = spec.params()
    assert -params.heel <= out["end_capture_point_m"] <= params.toe
    assert abs(out["end_torso_rate"]) <= 1.0


def test_tracking_follows_the_plan_where_open_loop_drifts(state, model):
    """A two-step recovery replayed from a start it was not planned for (the torso's rate
    0.2 rad/s off): the tracking's feedback ends the torso nearer the plan's end than the
    open-loop torques do, either way off, and still lands both steps."""
    rec = recovery.recover(recovery.RecoverySpec(), state["theta"], state["dtheta"],
                           model=model)
    assert rec.caught, rec.status
    gains = recovery.tracking_gains(rec, model=model)
    assert [len(g) for g in gains] == [rec.spec.n_intervals] * 2
    assert all(k.shape == (5, 10) and np.all(np.isfinite(k)) for g in gains for k in g)
    planned = rec.theta[-1][2, -1]  # the torso is not relabelled at the touchdown
    for off in (0.2, -0.2):
        dtheta = state["dtheta"] + np.array([0.0, 0.0, off, 0.0, 0.0])
        drift = recovery.replay(rec, state["theta"], dtheta, model=model)
        tracked = recovery.replay(rec, state["theta"], dtheta, model=model, gains=gains)
        assert tracked["fall"] is None and len(tracked["touchdowns"]) == 2, tracked
        assert "end_torso_rad" in drift, drift
        assert abs(tracked["end_torso_rad"] - planned) \
            < 0.6 * abs(drift["end_torso_rad"] - planned)


def test_tracking_inputs_are_checked(state, model):
    rec = recovery.recover(recovery.RecoverySpec(steps=1), state["theta"], state["dtheta"],
                           model=model)
    with pytest.raises(ValueError, match=r"weights\['Q'\] is not a weight"):
        recovery.tracking_gains(rec, model=model, weights={"Q": (1.0, 1.0)})
    with pytest.raises(ValueError, match=r"weights\['r'\] = \(0.0,\); give 1 number"):
        recovery.tracking_gains(rec, model=model, weights={"r": (0.0,)})
    gains = recovery.tracking_gains(rec, model=model)
    with pytest.raises(ValueError, match="compute them with tracking_gains"):
        recovery.replay(rec, state["theta"], state["dtheta"], model=model, gains=gains * 2)
    out = recovery.replay(rec, state["theta"], state["dtheta"], model=model, gains=gains)
    assert out["intervals_clipped"] >= 0 and out["fall"] is None


def test_the_landing_cone_is_what_the_ground_accepts(state, model):
    """The landing impulse's cone is the plan's: planned with mu 2 the touchdown's impulse
    leaves the ground's cone (0.8) and the strict plant ends the replay there; planned with
    the default 0.6 it lands."""
    loose = recovery.recover(recovery.RecoverySpec(steps=1, mu=2.0), state["theta"],
                             state["dtheta"], model=model)
    assert loose.caught
    out = recovery.replay(loose, state["theta"], state["dtheta"], model=model)
    assert out["fall"] is not None and "impact at the landing foot" in out["fall"]
    tight = recovery.recover(recovery.RecoverySpec(steps=1), state["theta"], state["dtheta"],
                             model=model)
    assert recovery.replay(tight, state["theta"], state["dtheta"], model=model)["fall"] is None


def test_spec_and_study_inputs_are_checked(tmp_path):
    with pytest.raises(ValueError, match="RecoverySpec.steps"):
        recovery.RecoverySpec(steps=0)
    with pytest.raises(ValueError, match="guesses is empty"):
        recovery.recover(recovery.RecoverySpec(), np.zeros(5), np.zeros(5), guesses=())
    with pytest.raises(ValueError, match="--set hip_height: not a recovery field"):
        recovery.run_study([], {"hip_height": 0.6})
    with pytest.raises(ValueError, match="montecarlo.json not found"):
        recovery.read_draws(tmp_path)
    (tmp_path / "montecarlo.json").write_text(json.dumps(
        {"runs": [{"scenario": {"name": "no-push", "disturbances": []}}]}))
    with pytest.raises(ValueError, match="run 'no-push' has no Push"):
        recovery.read_draws(tmp_path)
    with pytest.raises(ValueError, match="expected one Push"):
        recovery.pushed_state({"name": "x", "disturbances": []})
    with pytest.raises(ValueError, match="MeasurementNoise"):
        recovery.pushed_state({"name": "x", "disturbances": [
            PUSH, {"type": "MeasurementNoise", "theta3_var": 0.01}]})


def test_cli_names_a_missing_folder(tmp_path, capsys):
    assert main(["push-recovery", "--from", str(tmp_path / "none"), "--out",
                 str(tmp_path / "out")]) == 2
    assert "montecarlo.json not found" in capsys.readouterr().err


def test_cli_steps_only_by_its_option(tmp_path, capsys):
    assert main(["push-recovery", "--from", str(tmp_path), "--set", "steps=3", "--out",
                 str(tmp_path / "out")]) == 2
    assert "--set steps: give the number of steps as --steps N" in capsys.readouterr().err


def test_cli_studies_a_folder_and_writes_its_json(tmp_path, capsys, model):
    """End to end on one draw: the table printed, recovery.json written, the journal gone."""
    (tmp_path / "mc").mkdir()
    (tmp_path / "mc" / "montecarlo.json").write_text(json.dumps(
        {"runs": [{"scenario": _pushed_scenario()}]}))
    out = tmp_path / "out"
    assert main(["push-recovery", "--from", str(tmp_path / "mc"), "--steps", "1",
                 "--workers", "1", "--quiet", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| all | 1 | 1 (100 %" in printed
    data = json.loads((out / "recovery.json").read_text())
    assert data["summary"]["caught"]["count"] == 1 and data["fields"]["steps"] == 1
    assert data["rows"][0]["caught"] and data["rows"][0]["replay_clean"]
    assert data["rows"][0]["tracked_clean"] and data["summary"]["tracked_clean"]["count"] == 1
    assert "| replay clean, tracked |" in printed
    assert data["source"] == str(tmp_path / "mc")
    assert not (tmp_path / "out.journal.jsonl").exists()


def test_pushed_state_takes_the_push_defaults(state, model):
    """A Push given only its time jumps by the class's defaults (+5 deg, +1 rad/s), as the
    plant's push does."""
    bare = merge(SCENARIOS["nominal-sensed"], {"name": "bare", "disturbances": [
        {"type": "Push", "t": 1.2}]})
    got = recovery.pushed_state(bare)
    assert got["push_rate"] == 1.0
    np.testing.assert_allclose(got["theta"], state["theta"], atol=1e-12)  # +5 deg both
    np.testing.assert_allclose(got["dtheta"] - state["dtheta"], [0, 0, 0.2, 0, 0], atol=1e-12)
