"""The computation delay (``PlantConfig.delay_s``): the torques passed at t apply from
t + delay, the previous ones are held until then, on the sub-step grid; a sensor-rate inner loop
is not delayed; delays longer than an interval queue; a touchdown relabels what is queued.

The oracle is the model's own one-step RK4 (``ssp_step``) driven with the expected torque
schedule sub-step by sub-step.
"""

from __future__ import annotations

import numpy as np
import pytest

from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.relabel import relabel_held

FREE = dict(contacts=False, falls=False)
DTH0 = np.array([0.5, -0.3, 0.2, 0.8, -0.4])
U = [np.array([5.0, -3.0, 2.0, 4.0, 1.0]), np.array([-8.0, 6.0, -1.0, 2.0, 7.0]),
     np.array([1.0, 1.0, -4.0, -2.0, 3.0])]


def applied(delay_n: int, substeps: int, n_intervals: int) -> list[np.ndarray]:
    """The torque in force in each sub-step of n intervals (zeros before the first command)."""
    out = []
    for k in range(n_intervals * substeps):
        c = (k - delay_n) // substeps  # the command issued at the start of interval c
        out.append(U[c] if c >= 0 else np.zeros(5))
    return out


def oracle(plant: Plant, schedule: list[np.ndarray]) -> np.ndarray:
    """States (n, 10) after each sub-step under the torque schedule, by single RK4 steps."""
    x = np.concatenate((start_pose(), DTH0))
    step, h, out = plant.model.fn("ssp_step"), plant.config.h, []
    for u in schedule:
        x = step(x, u, plant.p_true, plant.fric, np.array([h]))[0]
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("delay_ms", [5.0, 25.0, 40.0], ids=["5ms", "25ms", "40ms"])
def test_delay_holds_the_old_torques_then_applies_the_new(delay_ms):
    """5 ms: the first 15 sub-steps of an interval keep the previous command. 25 ms (more
    than the 20 ms interval) and 40 ms (exactly two): the commands queue. The sensor samples'
    u and the trajectory follow that schedule."""
    cfg = PlantConfig(delay_s=delay_ms / 1e3, **FREE)
    plant = Plant(config=cfg)
    n_sub, every = cfg.substeps, cfg.sample_every
    assert cfg.delay_substeps == round(delay_ms / 1e3 / cfg.h)
    plant.reset(start_pose(), DTH0, "SSP")
    ms = [plant.step(u) for u in U]
    schedule = applied(cfg.delay_substeps, n_sub, len(U))
    u_samples = np.concatenate([m.samples.u for m in ms])
    # the sample at sub-step j (j = every, 2 every, ...) shows the torque of sub-step j - 1
    expected = np.array([schedule[j - 1] for j in range(every, len(schedule) + 1, every)])
    np.testing.assert_array_equal(u_samples, expected)
    if delay_ms == 5.0:  # the first 5 ms of the second interval still hold U[0]
        s1 = ms[1].samples
        old = s1.t <= 0.02 + 0.005 + 1e-12
        assert old.sum() == 5
        assert np.all(s1.u[old] == U[0]) and np.all(s1.u[~old] == U[1])
    x = oracle(plant, schedule)
    th = np.concatenate([m.samples.theta for m in ms])
    np.testing.assert_allclose(th, x[every - 1 :: every, :5], rtol=0, atol=1e-12)
    a = plant.log.arrays()
    np.testing.assert_array_equal(a["u"][1:], [schedule[(k + 1) * n_sub - 1]
                                               for k in range(len(U))])


def test_no_delay_is_the_plant_as_before():
    plant = Plant(config=PlantConfig(**FREE))
    plant.reset(start_pose(), DTH0, "SSP")
    ms = [plant.step(u) for u in U]
    for m, u in zip(ms, U, strict=True):
        assert np.all(m.samples.u == u)


def test_the_inner_loop_is_not_delayed():
    """An inner loop that returns the newest command plus a correction c(t) at every sample:
    during the delay the plant applies the held command plus c(t) (the correction at once),
    after it the newest command plus c(t)."""
    cfg = PlantConfig(delay_s=0.005, **FREE)
    plant = Plant(config=cfg)
    plant.reset(start_pose(), DTH0, "SSP")
    newest = {}

    def inner(sample):
        c = np.full(5, 100.0 * float(sample.t[-1]))  # a correction that changes every sample
        return newest["u"] + c

    out = []
    for u in U:
        newest["u"] = u
        out.append(plant.step(u, inner=inner))
    t = np.concatenate([m.samples.t for m in out])
    u_s = np.concatenate([m.samples.u for m in out])
    # the torque a sample shows is the one held before it: the correction of the sample
    # before on the command in force then; the first sample of an interval, the command
    # alone (each interval starts from its command, as without a delay)
    schedule = applied(cfg.delay_substeps, cfg.substeps, len(U))
    every, per = cfg.sample_every, cfg.substeps // cfg.sample_every
    for i in range(len(t)):
        in_force = schedule[(i + 1) * every - 1]
        c_prev = 0.0 if i % per == 0 else 100.0 * t[i - 1]
        np.testing.assert_allclose(u_s[i], in_force + c_prev, rtol=0, atol=1e-12,
                                   err_msg=f"sample at t = {t[i]:.4f} s")
    assert np.any(u_s[per:per + 5] - 100.0 * t[per - 1:per + 4, None] == U[0])  # held


def test_a_touchdown_relabels_the_queued_commands():
    """A swing foot dropped ahead lands about 17.5 ms into an interval, inside a 19 ms delay:
    the command still held and the one queued are both relabelled (relabel_held), so after
    the touchdown the plant applies relabel_held(previous) and after the delay
    relabel_held(newest)."""
    pose = start_pose(hip=(0.0, 0.7), rear_foot=(0.12, 0.03))
    cfg = PlantConfig(delay_s=0.019, falls=False)
    plant = Plant(config=cfg)
    plant.reset(pose, np.zeros(5), "SSP")
    cmds = [np.array([10.0, -5.0, 3.0, 2.0, -1.0]), np.array([-4.0, 6.0, -2.0, 1.0, 5.0])]
    for k in range(20):
        m = plant.step(cmds[k % 2])
        if m.steps:
            break
    assert m.steps == 1, "no touchdown"
    t0 = m.t - cfg.dt
    td = next(e for e in plant.log.events if e["kind"] == "touchdown")["t"]
    assert t0 < td < t0 + cfg.delay_s - 1e-3
    s = m.samples
    held = (s.steps == 1) & (s.t <= t0 + cfg.delay_s + 1e-12)
    newest = s.t > t0 + cfg.delay_s + 1e-12
    assert held.any() and newest.any() and not (s.steps[newest] == 0).any()
    assert np.all(s.u[held] == relabel_held(cmds[(k - 1) % 2]))
    assert np.all(s.u[newest] == relabel_held(cmds[k % 2]))
    assert np.all(s.u[s.steps == 0] == cmds[(k - 1) % 2])
