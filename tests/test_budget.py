"""The static torque budget (biped_codegen.budget): its poses meet every constraint, no pose of
a brute-force grid does better, the static torques are the compiled model's, and the command."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from biped_codegen import budget
from biped_codegen.cli import main
from biped_codegen.joints import joint_torque
from biped_codegen.params import default_limits, default_params
from biped_codegen.poses import joint_angles, start_pose

LIMITS = default_limits()
CASE1 = default_params().perturbed(1.5, 1.5, 1.5)


def _static(params, theta, model):
    return joint_torque(model.G(theta, params.vector()))


def _feasible(params, theta, model, margin=0.01, clearance=0.02, slack=1e-7) -> bool:
    """Every constraint of the budget's NLP, checked on the compiled model."""
    q = joint_angles(theta)
    for k in range(5):
        lo, hi = getattr(LIMITS, f"q{k + 1}")
        if not lo - slack <= q[k] <= hi + slack:
            return False
    pts = model.points(theta, params.vector())
    weight = sum(params.mass) * params.gravity
    u1 = _static(params, theta, model)[0]
    return (LIMITS.hip_height[0] - slack <= pts["hip"][1] <= LIMITS.hip_height[1] + slack
            and LIMITS.torso[0] - slack <= theta[2] <= LIMITS.torso[1] + slack
            and pts["swing_tip"][1] >= clearance - slack
            and -(params.toe - margin) * weight - 1e-5 <= u1 <= (params.heel - margin) * weight
            + 1e-5)


def _grid_best(params, hip_x, tip_x, model) -> float:
    """The least peak over a grid of the poses with the hip and the tip at these x: the hip
    height, the torso angle and the tip height span their ranges (the knees forward, which
    Table 2's knee ranges require, fix the rest)."""
    best = math.inf
    for hy, th3, ty in itertools.product(np.linspace(*LIMITS.hip_height, 9),
                                         np.linspace(*LIMITS.torso, 5),
                                         np.linspace(0.02, 0.3, 8)):
        try:
            theta = start_pose(params, hip=(hip_x, hy), rear_foot=(tip_x, ty), theta3=th3)
        except ValueError:  # out of the legs' reach
            continue
        if _feasible(params, theta, model):
            u = _static(params, theta, model)
            best = min(best, float(np.abs(u[list(budget.PEAK_JOINTS)]).max()))
    return best


@pytest.mark.parametrize("params", [default_params(), CASE1], ids=["nominal", "case1"])
def test_budget_poses_meet_the_constraints_and_beat_a_grid(model, params):
    hips, tips = (-0.10, -0.05, 0.05), (-0.30, 0.0, 0.30)
    points = budget.static_budget(params, hips, tips, model=model)
    assert len(points) == 9
    for p in points:
        best = _grid_best(params, p.hip_x, p.tip_x, model)
        if not p.feasible:
            assert best == math.inf, (p.hip_x, p.tip_x, best)
            continue
        theta = np.array(p.theta)
        assert _feasible(params, theta, model), (p.hip_x, p.tip_x)
        pts = model.points(theta, params.vector())
        assert pts["hip"][0] == pytest.approx(p.hip_x, abs=1e-8)
        assert pts["swing_tip"][0] == pytest.approx(p.tip_x, abs=1e-8)
        assert budget.check_static(params, p, model) < 1e-8
        assert p.peak <= best + 1e-6, (p.hip_x, p.tip_x, p.peak, best)
    # the ankle-behind, foot-behind corner has no pose with the CoP on the sole
    assert not points[0].feasible


def test_budget_scales_with_the_mass_alone(model):
    """Static torques and the sole's bound are both linear in the masses: twice the mass, the
    same poses, twice the peak."""
    hips, tips = (-0.05, 0.05), (0.0,)
    one = budget.static_budget(default_params(), hips, tips, model=model)
    two = budget.static_budget(default_params().perturbed(2.0, 1.0, 1.0), hips, tips,
                               model=model)
    for a, b in zip(one, two, strict=True):
        assert a.feasible and b.feasible
        assert b.peak == pytest.approx(2.0 * a.peak, rel=1e-6)


def test_budget_case1_takes_more_of_the_range(model):
    """Case 1's robot (1.5x mass, inertia, CoM distance) against the nominal: over the hip
    positions of a step, the stance knee sets the peak and needs more than the nominal's."""
    grid = dict(hip_xs=(-0.05, 0.0, 0.05), tip_xs=(0.0,), model=model)
    nominal = budget.static_budget(default_params(), **grid)
    heavy = budget.static_budget(CASE1, **grid)
    for a, b in zip(nominal, heavy, strict=True):
        assert max(budget.PEAK_JOINTS, key=lambda k: abs(b.torques[k])) == 1
        assert b.peak > 1.4 * a.peak


def test_budget_errors():
    with pytest.raises(ValueError, match=r"cop_margin \(--cop-margin\)"):
        budget.static_budget(default_params(), [0.0], [0.0], cop_margin=0.06)
    with pytest.raises(ValueError, match="tip_clearance"):
        budget.static_budget(default_params(), [0.0], [0.0], tip_clearance=-1.0)
    with pytest.raises(ValueError, match=r"scales \(--scale\)"):
        budget.report((1.0, -1.0))
    with pytest.raises(ValueError, match=r"hip_band \(--hip-band\)"):
        budget.report((1.0,), hip_band=(0.72, 0.70))


def test_budget_command(tmp_path, capsys):
    assert main(["budget", "--scale", "1.5", "--hip-band", "0.69", "0.70",
                 "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "x1.5" in out and "0.690-0.700 m" in out and "K1" in out
    data = json.loads((tmp_path / "b" / "budget.json").read_text())
    assert data["hip_band_m"] == [0.69, 0.70]
    (robot,) = data["robots"]
    assert robot["scale"] == 1.5 and len(robot["points"]) == 25
    assert robot["points"][0]["peak_nm"] is None  # the infeasible corner
    assert main(["budget", "--cop-margin", "-0.01"]) == 2
    assert "cop_margin (--cop-margin)" in capsys.readouterr().err
