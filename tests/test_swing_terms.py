"""The swing NMPC's terms (control/swing.py) evaluated at chosen outputs, one horizon step."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from biped_codegen.control import nlp, swing
from biped_codegen.control.config import ControllerConfig
from biped_codegen.params import default_params

_GROUP = {"eq18_past_step": "experimental", "step_length_memory": "experimental",
          "swing_speed_cap": "departures"}


def cfg_of(**values) -> ControllerConfig:
    """The defaults with some swing settings changed (by field name)."""
    return ControllerConfig.from_dict({_GROUP[k]: {k: v} for k, v in values.items()})


def evaluate(cfg: ControllerConfig, y: dict[int, float], step_length: float,
             s_offset: float = 0.3) -> tuple[float, np.ndarray]:
    """(c, v) of the swing terms in SSP at outputs ``y`` (index -> value, the rest 0)."""
    th, dth, yy = ca.MX.sym("th", 5), ca.MX.sym("dth", 5), ca.MX.sym("y", 10)
    data = {"step_length": ca.MX(step_length), "s_offset": ca.MX(s_offset),
            "p": ca.MX(ca.DM(default_params().vector())), "tau_hat": ca.MX.zeros(5)}
    ctx = nlp.Context(cfg, False, [th], [dth], [yy], ca.MX.zeros(5, 1), data, [],
                      toe=0.2, heel=0.0)
    t = swing.terms(ctx)
    f = ca.Function("f", [th, yy], [t.c, ca.vertcat(*t.v)])
    yv = np.zeros(10)
    for k, val in y.items():
        yv[k] = val
    theta = np.array([0.3, -0.3, 0.0, 2.8, 3.5])
    c, v = f(theta, yv)
    return float(c), np.asarray(v).ravel()


def outputs(xe: float, ye: float, dye: float = 0.0, com_x: float = 0.1, dcom_x: float = 0.3,
            com_y: float = 0.9) -> dict[int, float]:
    return {nlp.Y_TIP_X: xe, nlp.Y_TIP_Y: ye, nlp.Y_DTIP_Y: dye, nlp.Y_COM_X: com_x,
            nlp.Y_DCOM_X: dcom_x, nlp.Y_COM_Y: com_y}


def eq18(v: np.ndarray) -> float:
    """The normalised residual of eq. 18, the last soft constraint of the step."""
    return float(v[-1])


def test_eq18_as_printed_lets_a_foot_past_L_rise():
    """Eq. 18 is v <= 0: within L a hovering foot violates it (it must descend); past L a
    rising one satisfies it."""
    cfg = cfg_of(eq18_past_step="paper")
    L = 0.2
    assert eq18(evaluate(cfg, outputs(0.5 * L, 0.02), L)[1]) > 1e-3
    assert eq18(evaluate(cfg, outputs(1.3 * L, 0.02, dye=+0.01), L)[1]) < -1e-3


def test_eq18_hold_forbids_rising_past_L_and_keeps_the_paper_within_it():
    cfg = cfg_of(eq18_past_step="hold")
    L = 0.2
    assert eq18(evaluate(cfg, outputs(1.3 * L, 0.02), L)[1]) == pytest.approx(0.0, abs=1e-12)
    assert eq18(evaluate(cfg, outputs(1.3 * L, 0.02, dye=+0.01), L)[1]) > 1e-3
    paper = cfg_of(eq18_past_step="paper")
    for mode in (cfg, cfg_of(eq18_past_step="descend")):
        for xe in (-0.5 * L, 0.3 * L, 0.9 * L):
            a = eq18(evaluate(mode, outputs(xe, 0.02, -0.05), L)[1])
            b = eq18(evaluate(paper, outputs(xe, 0.02, -0.05), L)[1])
            assert a == pytest.approx(b, rel=1e-12, abs=1e-12)


def test_eq18_descend_asks_a_foot_past_L_to_come_down():
    cfg = cfg_of(eq18_past_step="descend")
    L = 0.2
    # hovering at 1.5 L violates the bound as hovering at 0.5 L does, by the same amount
    past = eq18(evaluate(cfg, outputs(1.5 * L, 0.02), L)[1])
    within = eq18(evaluate(cfg, outputs(0.5 * L, 0.02), L)[1])
    assert past > 1e-3
    assert past == pytest.approx(within, rel=1e-9)


def test_swing_speed_cap_bounds_the_com_speed_of_eqs_17_and_18():
    """Above the cap, eqs. 17-18 (the last three soft constraints) are those at the cap;
    below it, the paper's."""
    cap = cfg_of(swing_speed_cap=0.4)
    paper = cfg_of(swing_speed_cap=math.inf)
    L = 0.2
    fast = evaluate(cap, outputs(0.3 * L, 0.03, dcom_x=0.9), L)[1][-3:]
    at_cap = evaluate(paper, outputs(0.3 * L, 0.03, dcom_x=0.4), L)[1][-3:]
    uncapped = evaluate(paper, outputs(0.3 * L, 0.03, dcom_x=0.9), L)[1][-3:]
    np.testing.assert_allclose(fast, at_cap, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(fast - uncapped)) > 0.1
    slow = evaluate(cap, outputs(0.3 * L, 0.03, dcom_x=0.25), L)[1]
    np.testing.assert_array_equal(slow, evaluate(paper, outputs(0.3 * L, 0.03, dcom_x=0.25),
                                                 L)[1])


def test_bad_swing_options_are_rejected():
    with pytest.raises(ValueError, match="eq18_past_step"):
        cfg_of(eq18_past_step="clip")
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="step_length_memory"):
            cfg_of(step_length_memory=bad)
    for bad in (0.0, -0.3, math.nan, "inf", True):
        with pytest.raises(ValueError, match="swing_speed_cap"):
            cfg_of(swing_speed_cap=bad)


def test_step_length_memory_averages_the_last_steps():
    from biped_codegen.control import Controller
    from biped_codegen.plant import Plant
    from biped_codegen.poses import start_pose

    params = default_params()
    ctrl = Controller(params, cfg_of(step_length_memory=2))
    plant = Plant(params)
    meas = plant.reset(start_pose(), np.zeros(5), "DSP")
    bases, steps = [meas.base_x], meas.steps
    while meas.t < 4.0 and len(bases) < 4:
        u = ctrl.step(meas)
        if meas.steps != steps:  # the controller has just seen this touchdown
            steps = meas.steps
            bases.append(meas.base_x)
            lengths = np.abs(np.diff(bases))
            assert ctrl.step_length == pytest.approx(np.mean(lengths[-2:]), abs=1e-12)
        meas = plant.step(u, lift_off=ctrl.lift_off)
        assert plant.fall is None
    assert len(bases) == 4


def test_capture_gate_holds_eq19_until_the_sole_can_hold_the_capture_point():
    """contact.capture_gate: eq. 19's set-down weight acts only once x_e >= x_cap - (toe - m);
    before that the foot is not pulled down, past it the weight is the paper's."""
    from biped_codegen.control.support import w2_swing

    base = ControllerConfig.from_dict({"contact": {"enabled": True}})
    gated = ControllerConfig.from_dict({"contact": {"enabled": True, "capture_gate": True}})
    com_x, dcom_x, com_y, ye = 0.1, 0.6, 0.9, 0.02
    x_cap = com_x + dcom_x / math.sqrt(default_params().gravity / com_y)
    reach = x_cap - (0.2 - base.contact.cop_margin)  # toe 0.2 m in evaluate()
    assert reach > 0.05
    w2 = float(w2_swing(com_x, base.paper, 0.2))
    def sig(x):
        return 0.5 * (1.0 + math.tanh(0.5 * x / base.soft.gate_width))

    for xe, gate in ((reach - 0.03, 0.0), (reach + 0.03, 1.0)):
        y = outputs(xe, ye, com_x=com_x, dcom_x=dcom_x, com_y=com_y)
        assert sig(xe - reach) == pytest.approx(gate, abs=3e-3)
        diff = evaluate(gated, y, 0.2)[0] - evaluate(base, y, 0.2)[0]
        assert diff == pytest.approx((sig(xe - reach) - 1.0) * sig(xe) * w2 * ye, rel=1e-9,
                                     abs=1e-12)
