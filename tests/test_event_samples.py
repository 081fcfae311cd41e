"""plant.event_samples: with an inner loop, one more sensor sample at each contact event, so
the controller reads the post-event state at the event (an event-triggered control step), and
the controller's touchdown re-solve in the phase the plant is in after the impact."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.scenarios import SCENARIOS, run_scenario
from biped_codegen.types import Phase

ZERO = np.zeros(5)
#: The swing foot 3 cm above the ground, 12 cm ahead of the base (it drops and lands).
DROP_POSE = {"hip": (0.0, 0.7), "rear_foot": (0.12, 0.03)}
U_EVENT = np.array([1.0, 2.0, 3.0, 4.0, 5.0])  # what the inner loop answers at the event


def _drop(event_samples: bool):
    """The dropped swing leg with an inner loop that answers U_EVENT from the first sample
    after the touchdown on; the samples it saw."""
    plant = Plant(config=PlantConfig(event_samples=event_samples))
    plant.reset(start_pose(**DROP_POSE), ZERO, "SSP")
    seen = []

    def inner(sample):
        seen.append((float(sample.t[-1]), int(sample.steps[-1]), int(sample.phase[-1])))
        return U_EVENT if sample.steps[-1] >= 1 else ZERO

    for _ in range(6):
        plant.step(ZERO, inner=inner)
        assert plant.fall is None
    t_td = next(e["t"] for e in plant.log.events if e["kind"] == "touchdown")
    return plant, seen, t_td


def test_a_sample_at_the_touchdown_instant_and_its_torques_apply_from_there():
    plant, seen, t_td = _drop(True)
    at = [s for s in seen if s[0] == t_td]
    assert at == [(t_td, 1, int(Phase.DSP))]  # post-impact labels, read at the event
    assert abs(t_td * 1e3 - round(t_td * 1e3)) > 1e-6  # off the 1 kHz grid: a real test
    before = [s for s in seen if s[0] < t_td]
    assert before and all(s[1] == 0 for s in before)
    # the torques the inner loop chose at the event are held from the event on
    log = plant.log.arrays()
    i = int(np.searchsorted(log["t"], t_td, side="right"))
    assert i < len(log["t"]) and np.all(log["u"][i:] == U_EVENT)  # applied torques
    off_plant, off_seen, off_td = _drop(False)
    assert off_td == pytest.approx(t_td, abs=1e-12)  # same dynamics up to the event
    assert not [s for s in off_seen if s[0] == off_td]  # without: the next grid sample only
    first_after = min(s[0] for s in off_seen if s[1] == 1)
    assert 0 < first_after - off_td <= 1e-3 + 1e-12
    # the state after the event differs: the event torques act up to 1 ms earlier
    assert not np.array_equal(plant.state.dtheta, off_plant.state.dtheta)


def test_off_by_default_and_validated():
    assert PlantConfig().event_samples is False
    with pytest.raises(ValueError, match="plant.event_samples: expected true or false"):
        PlantConfig(event_samples="yes")


def test_the_controller_resolves_in_ssp_when_the_impact_released_the_old_foot(monkeypatch):
    """Unilateral impacts, the touchdown re-solve, event samples: at the first touchdown the
    controller solves at the touchdown instant, in the phase the plant is in (SSP after a
    released impact, DSP otherwise), with the relabelled state."""
    from biped_codegen.control import Controller

    calls = []
    orig = Controller.solve_series

    def spy(self, meas, theta, dtheta, dsp):
        calls.append((meas.t, meas.phase, dsp, meas.steps))
        return orig(self, meas, theta, dtheta, dsp)

    monkeypatch.setattr(Controller, "solve_series", spy)
    sc = copy.deepcopy(SCENARIOS["nominal"])
    sc.update(name="nominal", t_max=1.0)
    sc["plant"] = {**sc.get("plant", {}), "impact": "unilateral", "event_samples": True}
    sc["controller"] = {"contact": {"enabled": True, "touchdown_resolve": True}}
    res = run_scenario(sc)
    tds = [e for e in res.log.events if e["kind"] == "touchdown"]
    assert tds, "no touchdown in 1 s"
    t_td = tds[0]["t"]
    at = [c for c in calls if c[0] == t_td]
    assert len(at) == 1 and at[0][3] == 1  # once, at the event, in the new labels
    released = tds[0].get("impact_case") == "released"
    assert at[0][1] is (Phase.SSP if released else Phase.DSP) and at[0][2] == (not released)


@pytest.mark.parametrize("key, value", [("impact", "unilateral"), ("event_samples", True)])
def test_hybrid_only_settings_are_refused_with_mujoco(key, value):
    with pytest.raises(ValueError, match=f"plant.{key}: a setting of the hybrid plant"):
        PlantConfig(engine="mujoco", **{key: value})
    PlantConfig(engine="hybrid", **{key: value})  # fine on the hybrid plant
