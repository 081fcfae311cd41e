"""contact.capture_stepping: the swing foot carried to the capture point (control/swing.py)
and the controller's stop stage (control/series.py)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from biped_codegen.control import nlp, swing
from biped_codegen.control.config import ControllerConfig
from biped_codegen.control.series import Controller
from biped_codegen.params import default_params
from biped_codegen.poses import start_pose
from biped_codegen.types import Measurement, Phase, Samples

P = default_params()
DT = 0.02


def cfg_of(**contact) -> ControllerConfig:
    return ControllerConfig.from_dict({"contact": {"enabled": True, "capture_stepping": True,
                                                   **contact}})


def outputs(xe, ye, dxe=0.0, dye=0.0, com_x=0.05, dcom_x=0.3, com_y=0.8) -> np.ndarray:
    y = np.zeros(10)
    y[[nlp.Y_TIP_X, nlp.Y_TIP_Y, nlp.Y_DTIP_X, nlp.Y_DTIP_Y]] = xe, ye, dxe, dye
    y[[nlp.Y_COM_X, nlp.Y_DCOM_X, nlp.Y_COM_Y]] = com_x, dcom_x, com_y
    return y


def residuals(cfg: ControllerConfig, y: np.ndarray, y0: np.ndarray, stage: float = 0.0,
              k: int = 0) -> np.ndarray:
    """sqrt(w) (xdot_e - v_x), sqrt(w) (ydot_e - v_y) of :func:`swing.capture_step` at
    prediction step ``k`` (the outputs of the steps before it equal ``y0``)."""
    ys = [ca.MX.sym(f"y{i}", 10) for i in range(k + 1)]
    Y0 = ca.MX.sym("y0", 10)
    data = {"stop_stage": ca.MX(stage), "s_offset": ca.MX(0.0),
            "p": ca.MX(ca.DM(P.vector())), "step_length": ca.MX(0.1)}
    th = [ca.MX.sym(f"t{i}", 5) for i in range(k + 1)]
    ctx = nlp.Context(cfg, False, th, th, ys, ca.MX.zeros(5, k + 1), data, [], toe=P.toe,
                      heel=P.heel, y0=Y0, dt=DT)
    f = ca.Function("f", [*th, *ys, Y0], [ca.vertcat(*swing.capture_step(
        ctx, k, swing.foot(ctx, k)).r)])
    args = [np.zeros(5)] * (k + 1) + [y0] * k + [y, y0]
    return np.asarray(f(*args)).ravel()


def xcap(y: np.ndarray) -> float:
    return y[nlp.Y_COM_X] + y[nlp.Y_DCOM_X] / math.sqrt(P.gravity / y[nlp.Y_COM_Y])


def expected(cfg, y, y0, stage=0.0) -> tuple[float, float]:
    """The speed targets (v_x, v_y) written out from the docstring, at k = 0."""
    c = cfg.contact
    offset = c.stop_offset if stage == 1 else c.capture_offset
    target = min(max(xcap(y) - offset, c.min_step), c.max_step)
    gap = 0.0 if stage == 2 else target - y[nlp.Y_TIP_X]
    moving = 0.0 if stage == 2 else (xcap(y) - xcap(y0)) / DT
    ahead = 0.5 * (1 + math.tanh(0.5 * y[nlp.Y_TIP_X] / cfg.soft.gate_width))
    lifted = max(min(max(y[nlp.Y_TIP_Y] / (0.5 * c.swing_clearance), 0.0), 1.0), ahead)
    vx = min(max(moving + c.swing_gain * gap, -c.swing_speed_max), c.swing_speed_max) * lifted
    if math.isfinite(c.swing_accel_max):
        reach = c.swing_accel_max * DT
        vx = min(max(vx, y0[nlp.Y_DTIP_X] - reach), y0[nlp.Y_DTIP_X] + reach)
    y_ref = min(max(gap, 0.0), c.swing_clearance)
    vy = c.swing_gain * (y_ref - y[nlp.Y_TIP_Y]) - c.landing_speed * (
        1 - y_ref / c.swing_clearance)
    return vx, vy


@pytest.mark.parametrize("max_step", [math.inf, 0.05])
@pytest.mark.parametrize("stage", [0.0, 1.0, 2.0])
@pytest.mark.parametrize("xe, ye", [(0.02, 0.03), (0.15, 0.01), (-0.1, 0.002), (0.3, 0.04)])
def test_capture_step_targets_are_the_documented_ones(stage, xe, ye, max_step):
    """The residuals are sqrt(w) times the tip's speed minus the targets written out from
    the docstring: toward capture_offset behind the capture point (stop_offset in the last
    step, the foot set down where it is once it has landed), at least min_step and at most
    max_step ahead, along a glide path and onto the ground at landing_speed; a foot at the
    ground behind the stance foot is not moved forward."""
    cfg = cfg_of(max_step=max_step)
    y0 = outputs(xe - 0.004, ye, dxe=0.2, com_x=0.045, dcom_x=0.29)
    y = outputs(xe, ye, dxe=0.25, dye=-0.05)
    vx, vy = expected(cfg, y, y0, stage)
    w = math.sqrt(cfg.contact.capture_weight)
    r = residuals(cfg, y, y0, stage)
    assert r == pytest.approx([w * (0.25 - vx), w * (-0.05 - vy)], rel=1e-9, abs=1e-9)


def test_the_target_moves_with_the_capture_point_and_a_slow_start_keeps_min_step():
    """A faster CoM moves the target ahead by the change of x_cap; a CoM at rest over the
    stance ankle still gets a step of min_step (no acceleration limit here)."""
    cfg = cfg_of(swing_accel_max=math.inf)
    y0 = outputs(0.0, 0.04)
    slow, fast = outputs(0.0, 0.04, dcom_x=0.29), outputs(0.0, 0.04, dcom_x=0.31)
    r_slow, r_fast = residuals(cfg, slow, y0), residuals(cfg, fast, y0)
    w, g = math.sqrt(cfg.contact.capture_weight), cfg.contact.swing_gain
    shift = xcap(fast) - xcap(slow)
    assert shift > 0.005
    # v_x grows by the change of the target's own speed and by g times its shift (both
    # targets below the cap)
    assert max(expected(cfg, fast, y0)[0], expected(cfg, slow, y0)[0]) < 0.95 * (
        cfg.contact.swing_speed_max)
    assert (r_slow[0] - r_fast[0]) / w == pytest.approx(shift / DT + g * shift, rel=1e-9)
    rest = outputs(-0.05, 0.04, com_x=0.0, dcom_x=0.0)
    vx, _ = expected(cfg, rest, rest)
    assert vx == pytest.approx(g * (cfg.contact.min_step + 0.05))
    assert residuals(cfg, rest, rest)[0] == pytest.approx(-w * vx)


def test_the_swing_acceleration_limit_bounds_the_speed_target():
    """With swing_accel_max the speed target is within a t_k of the measured tip speed."""
    y0 = outputs(-0.3, 0.03, dxe=0.0)
    y = outputs(-0.3, 0.03)
    free, limited = cfg_of(swing_accel_max=math.inf), cfg_of(swing_accel_max=5.0)
    w = math.sqrt(free.contact.capture_weight)
    assert -residuals(free, y, y0)[0] / w == pytest.approx(free.contact.swing_speed_max)
    for k in (0, 2):
        assert -residuals(limited, y, y0, k=k)[0] / w == pytest.approx(5.0 * (k + 1) * DT)


def test_capture_stepping_replaces_eqs_17_to_19(monkeypatch):
    """With capture_stepping the swing NMPC's SSP terms are CAPTURE_TERMS (eqs. 17-19 off);
    without it, the paper's terms; with the contact rows off, the paper's too."""
    called: list[str] = []
    paper_terms = {t.__name__ for t in swing.SSP_TERMS}

    def spy(term):
        def wrapped(ctx, k, f):
            called.append(term.__name__)
            return term(ctx, k, f)
        return wrapped

    monkeypatch.setattr(swing, "SSP_TERMS", tuple(spy(t) for t in swing.SSP_TERMS))
    monkeypatch.setattr(swing, "CAPTURE_TERMS", tuple(spy(t) for t in swing.CAPTURE_TERMS))
    y = ca.MX.sym("y", 10)
    th = ca.MX.sym("th", 5)
    data = {"stop_stage": ca.MX(0.0), "s_offset": ca.MX(0.0), "p": ca.MX(ca.DM(P.vector())),
            "step_length": ca.MX(0.1), "tau_hat": ca.MX.zeros(5)}
    for cfg, want in ((cfg_of(), {"lift_or_set_down", "height_range", "capture_step",
                                  "landing_cone"}),
                      (cfg_of(capture_stepping=False), {"foot_height", "lift_or_set_down",
                                                        "past_step", "height_range",
                                                        "forward_speed", "vertical_speed",
                                                        "landing_cone"}),
                      (ControllerConfig.from_dict({"contact": {"capture_stepping": True}}),
                       None)):
        called.clear()
        ctx = nlp.Context(cfg, False, [th], [th], [y], ca.MX.zeros(5, 1), data, [],
                          toe=P.toe, heel=P.heel, y0=y, dt=DT)
        swing.terms(ctx)
        assert set(called) == (want or paper_terms)


# -- the controller's stop stage ----------------------------------------------------------------
EMPTY = Samples(np.zeros(0), np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 5)), np.zeros(0),
                np.zeros(0))


def meas(theta, dtheta, phase=Phase.SSP, base_x=0.0, steps=0, t=0.0) -> Measurement:
    return Measurement(t, np.asarray(theta, float), np.asarray(dtheta, float), phase, base_x,
                       -0.1 if phase is Phase.DSP else None, EMPTY, steps)


def test_the_stop_stage_latches_at_the_goal_and_at_the_next_touchdown():
    """Stage 1 once the measured capture point passes paper.distance ahead of the start (not
    before), stage 2 at the next touchdown, and no lift-off is asked from then on."""
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True, "capture_stepping": True},
                                      "paper": {"distance": 0.3},
                                      "solver": {"compile_nlp": False}})
    ctrl = Controller(P, cfg)
    theta = start_pose(P)
    ctrl.on_touchdown(meas(theta, np.zeros(5), Phase.DSP), theta, Phase.DSP)
    com0 = ctrl._com0
    dth = np.array([0.5, 0.5, 0.0, 0.5, 0.5])  # the body rotating forward about the ankle
    com = ctrl.model.points(theta, ctrl._p)["com"]
    v = float(ctrl.model.com_velocity(theta, dth, ctrl._p)[0])
    cap_rel = float(com[0]) + v / math.sqrt(P.gravity / float(com[1]))
    assert v > 0.1
    for base_x, stage in ((com0 + 0.3 - cap_rel - 0.01, 0), (com0 + 0.3 - cap_rel + 0.01, 1)):
        ctrl.update_stop_stage(meas(theta, dth, base_x=base_x), theta, dth)
        assert ctrl._stop_stage == stage
    ctrl.on_touchdown(meas(theta, dth, base_x=0.5, steps=1), theta, Phase.SSP)
    assert ctrl._stop_stage == 2
    ahead = theta + np.array([0.35, 0.35, 0.0, 0.35, 0.35])  # CoM past the front ankle
    assert not ctrl.decide_lift_off(meas(ahead, np.zeros(5), Phase.DSP, base_x=0.5, steps=1),
                                    ahead, True)
    ctrl.reset()
    assert ctrl._stop_stage == 0


def test_without_capture_stepping_there_is_no_stop_stage():
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True},
                                      "paper": {"distance": 0.01},
                                      "solver": {"compile_nlp": False}})
    ctrl = Controller(P, cfg)
    theta = start_pose(P)
    ctrl.on_touchdown(meas(theta, np.zeros(5), Phase.DSP), theta, Phase.DSP)
    ctrl.update_stop_stage(meas(theta, np.ones(5), base_x=1.0), theta, np.ones(5))
    assert ctrl._stop_stage == 0


# -- the closed loop on the strict ground --------------------------------------------------------
def _run(name: str, *overrides: str) -> dict:
    import copy

    from biped_codegen.overrides import apply_overrides, parse_overrides
    from biped_codegen.scenarios import SCENARIOS, run_scenario

    sc = apply_overrides(copy.deepcopy(SCENARIOS[name]), parse_overrides(list(overrides)))
    return run_scenario({**sc, "name": name}).summary


def test_nominal_capture_walks_on_the_strict_ground():
    """`nominal-capture` on the hybrid plant with strict contact (the first violation ends the
    run): every nominal line holds, limits as printed included, with no contact violation,
    the friction ratio within mu_plan, and every lift-off from a rear foot below 1 N."""
    from biped_codegen import robustness

    s = _run("nominal-capture")
    assert s["contact_check"] == "strict" and not s["fell"], s["fall_reason"]
    assert robustness.nominal_lines(s) == dict.fromkeys(
        ("walk", "rest", "speed_and_settling", "constraints", "constraints_as_printed"), True)
    assert all(v == 0 for v in s["contact_violations"].values())
    assert s["max_friction_ratio"] <= 0.6 + 1e-6  # mu_plan, below the ground's 0.8
    assert s["max_liftoff_rear_load_n"] <= 1.0 and s["liftoff_refusals"] == 0


def test_without_capture_stepping_the_same_settings_fall():
    """The same scenario with eqs. 17-19 placing the foot instead falls on the strict
    ground: the capture point is what makes it walk."""
    s = _run("nominal-capture", "controller.contact.capture_stepping=false",
             "controller.solver.compile_nlp=false")  # the Python loop: no C build
    assert s["fell"] and s["distance_m"] < 1.0


# -- the stop stage's set-down of a foot behind -------------------------------------------------
def _rows(term, cfg: ControllerConfig, y: np.ndarray, stage: float) -> np.ndarray:
    """The soft rows v (<= 0 satisfied) of a swing term at k = 0 for the outputs y."""
    Y = ca.MX.sym("y", 10)
    data = {"stop_stage": ca.MX(stage), "s_offset": ca.MX(0.0),
            "p": ca.MX(ca.DM(P.vector())), "step_length": ca.MX(0.1)}
    th = ca.MX.sym("t", 5)
    ctx = nlp.Context(cfg, False, [th], [th], [Y], ca.MX.zeros(5, 1), data, [], toe=P.toe,
                      heel=P.heel, y0=Y, dt=DT)
    v = term(ctx, 0, swing.foot(ctx, 0)).v
    return np.asarray(ca.Function("f", [th, Y], [ca.vertcat(*v)])(np.zeros(5), y)).ravel()


def test_a_foot_behind_is_set_down_in_the_cone_once_the_last_step_has_landed():
    """Stop stage 2 (``capture_stepping`` with ``landing_cone``): the landing cone holds for a
    foot behind the stance foot too, and its floor is -landing_depth there (the prediction
    knows no ground: at 0 the plan hovers and the foot lands at ~0 vertical speed, its
    impulse then mostly tangential). While walking on, neither applies behind: a lifting
    foot must move forward low over the ground."""
    cfg = cfg_of(landing_cone=True)
    y = outputs(xe=-0.08, ye=0.001, dxe=0.05, dye=0.0, com_x=0.04, dcom_x=0.0)
    cone_walking = _rows(swing.landing_cone, cfg, y, stage=0.0)
    cone_landed = _rows(swing.landing_cone, cfg, y, stage=2.0)
    assert np.max(cone_walking) < 1e-6
    c = cfg.contact
    near = float(swing.sigmoid((c.landing_height - 0.001) / cfg.soft.gate_width))
    assert near > 0.5
    assert math.isclose(np.max(cone_landed), near * 0.05 / cfg.soft.scale_speed, rel_tol=1e-9)
    below = outputs(xe=-0.08, ye=-0.5 * cfg.departures.landing_depth, com_x=0.04, dcom_x=0.0)
    assert np.max(_rows(swing.height_range, cfg, below, stage=0.0)) > 0.0
    assert np.max(_rows(swing.height_range, cfg, below, stage=2.0)) <= 0.0


def test_the_first_lift_off_waits_for_the_start_speed():
    """``contact.start_speed``: before the first touchdown no lift-off is asked until the
    measured CoM speed has reached it; once reached it stays reached (a slower sample does
    not take the request back), and after a touchdown the rule no longer applies."""
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True, "capture_stepping": True,
                                                  "start_speed": 0.2},
                                      "solver": {"compile_nlp": False}})
    ctrl = Controller(P, cfg)
    theta = start_pose(P)
    ahead = theta + np.array([0.35, 0.35, 0.0, 0.35, 0.35])  # the CoM past the front ankle
    rate = np.array([1.0, 1.0, 0.0, 1.0, 1.0])  # the body rotating forward about the ankle
    speed = float(ctrl.model.com_velocity(ahead, rate, ctrl._p)[0])
    slow, fast = 0.1 / speed * rate, 0.3 / speed * rate  # CoM at 0.1 and 0.3 m/s
    ctrl.on_touchdown(meas(theta, np.zeros(5), Phase.DSP), theta, Phase.DSP)
    assert not ctrl.decide_lift_off(meas(ahead, slow, Phase.DSP), ahead, True, slow)
    assert ctrl.decide_lift_off(meas(ahead, fast, Phase.DSP), ahead, True, fast)
    assert ctrl.decide_lift_off(meas(ahead, slow, Phase.DSP), ahead, True, slow)  # latched
    ctrl.reset()  # a new walk waits again; the speed is the filtered one passed in
    ctrl.on_touchdown(meas(theta, np.zeros(5), Phase.DSP), theta, Phase.DSP)
    assert not ctrl.decide_lift_off(meas(ahead, fast, Phase.DSP), ahead, True, slow)
    ctrl.on_touchdown(meas(theta, np.zeros(5), Phase.SSP, base_x=0.1, steps=1), theta,
                      Phase.SSP)  # after the first step: not asked of later lift-offs
    assert ctrl.decide_lift_off(meas(ahead, slow, Phase.DSP, base_x=0.1, steps=1), ahead,
                                True, slow)
    off = Controller(P, ControllerConfig.from_dict({"contact": {
        "enabled": True, "capture_stepping": True}, "solver": {"compile_nlp": False}}))
    off.on_touchdown(meas(theta, np.zeros(5), Phase.DSP), theta, Phase.DSP)
    assert off.decide_lift_off(meas(ahead, slow, Phase.DSP), ahead, True, slow)  # 0: off
