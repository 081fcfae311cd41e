"""The periodic-gait study (biped_codegen.gait): a gait it finds is periodic, within the
limits, and walks open loop on the strict hybrid plant; bad input is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biped_codegen import cli, gait
from biped_codegen.relabel import relabel


@pytest.fixture(scope="module")
def nominal() -> gait.Gait:
    return gait.periodic_gait(gait.GaitSpec())


def test_the_nominal_gait_is_periodic_and_within_the_limits(nominal):
    assert nominal.solved, nominal.status
    spec = nominal.spec
    assert spec.period[0] - 1e-6 <= nominal.period_s <= spec.period[1] + 1e-6
    assert nominal.step_m == pytest.approx(spec.speed * nominal.period_s)
    assert np.abs(nominal.u).max() <= 300.0 + 1e-6
    # the step's first pose is its last with the legs swapped
    swapped = relabel(nominal.theta[:, -1], nominal.dtheta[:, -1], np.zeros(5))
    assert np.allclose(swapped.theta, nominal.theta[:, 0], atol=1e-6)
    f = nominal.figures
    assert f["min_fy_n"] >= spec.normal_margin - 1e-6 and f["max_friction_ratio"] <= spec.mu
    assert -0.05 + spec.cop_margin - 1e-6 <= f["cop_m"][0] <= f["cop_m"][1] <= 0.2
    assert 0.68 - 1e-6 <= f["hip_height_m"][0] and f["hip_height_m"][1] <= 0.72 + 1e-6
    assert -3 - 1e-4 <= f["torso_deg"][0] and f["torso_deg"][1] <= 3 + 1e-4
    assert f["landing_impulse_ns"][1] > 0 and f["landing_friction_ratio"] <= spec.mu


def test_the_nominal_gait_walks_open_loop_on_the_strict_plant(nominal):
    """The independent check: the plant (1/3 ms sub-steps, its own contact checks) follows
    the gait's nodes and reaches the ground at the step's end without a violation."""
    r = gait.replay(nominal)
    assert r["fall"] is None and sum(r["contact_violations"].values()) == 0
    assert r["max_state_deviation"] < 1e-6
    assert r["min_vertical_reaction_n"] >= nominal.spec.normal_margin - 1e-3
    end = r["touchdown_s"] if r["touchdown_s"] is not None else nominal.period_s
    assert end == pytest.approx(nominal.period_s, abs=1e-3)
    if r["touchdown_s"] is None:
        assert 0.0 <= r["tip_height_at_end_m"] < 1e-5


def test_the_friction_rows_bind(nominal):
    """The nominal optimum asks for a friction ratio above 0.05; with mu = 0.05 the gait
    found keeps every node's ratio and the landing impulse's within it."""
    assert nominal.figures["max_friction_ratio"] > 0.05
    g = gait.periodic_gait(gait.GaitSpec(mu=0.05))
    assert g.solved, g.status
    assert g.figures["max_friction_ratio"] <= 0.05 + 1e-6
    assert g.figures["landing_friction_ratio"] <= 0.05 + 1e-6


def test_an_impossible_gait_is_not_reported_found():
    # 1.5 m steps in 0.3 s: the legs (0.8 m) cannot reach
    g = gait.periodic_gait(gait.GaitSpec(speed=5.0, period=(0.3, 0.3), n_intervals=8,
                                         substeps=2), max_iter=60)
    assert not g.solved


@pytest.mark.parametrize("kw, key", [({"scale": 0.0}, "scale"), ({"mu": -1.0}, "mu"),
                                     ({"period": (0.5, 0.3)}, "period"),
                                     ({"n_intervals": 1}, "n_intervals")])
def test_bad_specs_are_refused_naming_the_key(kw, key):
    with pytest.raises(ValueError, match=f"GaitSpec.{key}"):
        gait.GaitSpec(**kw)


def test_case1_spec_is_case1():
    spec = gait.GaitSpec.case1()
    assert (spec.scale, spec.friction[:2], spec.constant_torque) == (1.5, (50.0, 6.0), 30.0)
    assert not math.isclose(spec.scale, gait.GaitSpec().scale)


def test_cli_refuses_an_unknown_gait(capsys):
    assert cli.main(["gait", "--only", "nope"]) == cli.EXIT_INPUT
    assert "unknown ['nope']" in capsys.readouterr().err


def test_a_start_from_rest_lifts_off_and_lands_on_the_strict_plant():
    """From the standing start pose at rest, the solve's DSP unloads the rear foot and its
    step lands; open loop the plant accepts the lift-off, follows the nodes and lands at the
    solve's time without a violation."""
    st = gait.start_from_rest(gait.GaitSpec(mu=0.6))
    assert st["solved"], st["status"]
    assert st["min_rear_load_before_liftoff_n"] >= 20.0 - 1e-6 and st["step_m"] >= 0.03 - 1e-6
    assert max(st["max_abs_u_nm"].values()) <= 300.0 + 1e-6
    r = gait.replay_start(st)
    assert r["lifted_off"] and r["fall"] is None
    assert sum(r["contact_violations"].values()) == 0 and r["max_friction_ratio"] <= 0.8
    assert r["max_state_deviation"] < 1e-6
    assert r["touchdown_s"] == pytest.approx(r["solve_touchdown_s"], abs=1e-3)
