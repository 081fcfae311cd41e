"""contact.rest_pull: once the last step has landed, the stance NMPC's CoM speed target pulls
the CoM to contact.rest_x ahead of the base ankle, and eq. 8 (moving forward) is off."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from biped_codegen.control import nlp, stance
from biped_codegen.control.config import ConfigError, ControllerConfig
from biped_codegen.params import default_params

P = default_params()
DT = 0.02


def cfg_of(**contact) -> ControllerConfig:
    # the target itself, not the reachable one (speed_reachable clips it by the sole)
    return ControllerConfig.from_dict({"contact": {
        "enabled": True, "capture_stepping": True, "speed_reachable": False,
        "speed_accel_max": float("inf"), **contact}})


def evaluate(cfg: ControllerConfig, term, stage: float, com_x: float, dcom_x: float) -> float:
    """``term(ctx, 0)`` of the stance NMPC in DSP at stop stage ``stage``, with the predicted
    CoM at com_x (m, from the base ankle) moving at dcom_x (m/s)."""
    y = ca.MX.sym("y", 10)
    th = [ca.MX.sym("t", 5)]
    data = {"stop_stage": ca.MX(stage), "s_offset": ca.MX(0.0),
            "p": ca.MX(ca.DM(P.vector())), "rear_rel": ca.MX(-0.1)}
    ctx = nlp.Context(cfg, True, th, th, [y], ca.MX.zeros(5, 1), data, [], toe=P.toe,
                      heel=P.heel, y0=ca.MX.sym("y0", 10), dt=DT)
    out = term(ctx, 0)
    expr = out if isinstance(out, ca.MX) else ca.vertcat(*(out.v or out.r))
    f = ca.Function("f", [th[0], y, ctx.y0], [expr])
    yv = np.zeros(10)
    yv[[nlp.Y_COM_X, nlp.Y_DCOM_X, nlp.Y_COM_Y]] = com_x, dcom_x, 0.8
    return float(np.asarray(f(np.zeros(5), yv, yv)).ravel()[0])


@pytest.mark.parametrize("com_x", [0.10, 0.02])
def test_the_target_pulls_the_com_to_its_rest_point_once_landed(com_x):
    cfg = cfg_of(rest_pull=1.5, rest_x=0.04)
    target = evaluate(cfg, stance.speed_target, 2.0, com_x, 0.0)
    assert target == pytest.approx(-1.5 * (com_x - 0.04), abs=1e-12)
    # without the pull the landed target is rest where the CoM is
    assert evaluate(cfg_of(), stance.speed_target, 2.0, com_x, 0.0) == pytest.approx(0.0)
    # before the last step has landed the walk's target is the same with and without it
    for stage in (0.0, 1.0):
        walk = evaluate(cfg_of(), stance.speed_target, stage, com_x, 0.0)
        assert walk > 0.1
        assert evaluate(cfg, stance.speed_target, stage, com_x, 0.0) == pytest.approx(walk)


def test_moving_forward_is_off_once_landed_with_the_pull():
    back = -0.05  # m/s, the CoM going back to its rest point
    with_pull, without = cfg_of(rest_pull=1.0), cfg_of()
    assert evaluate(without, stance.moving_forward, 2.0, 0.1, back) > 0  # eq. 8 violated
    assert evaluate(with_pull, stance.moving_forward, 2.0, 0.1, back) == 0.0
    for stage in (0.0, 1.0):  # walking, eq. 8 holds as the paper's
        assert evaluate(with_pull, stance.moving_forward, stage, 0.1, back) == pytest.approx(
            evaluate(without, stance.moving_forward, stage, 0.1, back))


def test_the_pull_needs_capture_stepping():
    with pytest.raises(ConfigError, match=r"contact\.rest_pull.*capture_stepping"):
        ControllerConfig.from_dict({"contact": {"enabled": True, "rest_pull": 1.0}})
    with pytest.raises(ConfigError, match=r"rest_pull"):
        ControllerConfig.from_dict({"contact": {"capture_stepping": True, "rest_pull": -1.0}})
    with pytest.raises(ConfigError, match=r"rest_x"):
        cfg_of(rest_pull=1.0, rest_x=0.5)
    with pytest.raises(ConfigError, match=r"contact\.rest_accel_max.*speed_accel_max = inf"):
        cfg_of(rest_accel_max=1.2)  # nothing to replace: the speed target has no rate limit
    with pytest.raises(ConfigError, match=r"contact\.rest_accel_max.*capture_stepping"):
        ControllerConfig.from_dict({"contact": {"enabled": True, "speed_accel_max": 0.6,
                                                "rest_accel_max": 1.2}})


def test_rest_accel_max_is_the_speed_targets_rate_once_landed():
    """contact.rest_accel_max: with a finite speed_accel_max A, the landed target is reached
    from the measured speed at most rest_accel_max fast instead of A; before it, at A."""
    v0 = 0.3
    for stage, a_expected in ((2.0, 1.2), (1.0, 0.6), (0.0, 0.6)):
        cfg = cfg_of(speed_accel_max=0.6, rest_accel_max=1.2)
        target = evaluate(cfg, stance.speed_target, stage, 0.1, v0)
        if stage == 2.0:  # braking toward 0 from v0
            assert target == pytest.approx(v0 - a_expected * DT)
        else:  # the walk's target alpha v_d = 0.3 m/s is v0 here: no rate limit binds
            assert target == pytest.approx(
                evaluate(cfg_of(speed_accel_max=0.6), stance.speed_target, stage, 0.1, v0))
    assert evaluate(cfg_of(speed_accel_max=0.6), stance.speed_target, 2.0, 0.1, v0) == \
        pytest.approx(v0 - 0.6 * DT)
