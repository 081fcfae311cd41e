"""Contact constraints in the NMPCs (controller.contact, issue 14): each row on its own keeps
the first planned interval inside what the ground gives where the unconstrained plan is not;
the settings are off by default and leave the default problems as they were."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from biped_codegen.compiled import load_model
from biped_codegen.control import Controller, ControllerConfig, contact, stance
from biped_codegen.control.config import ConfigError
from biped_codegen.control.nlp import Context, Layout, Problem
from biped_codegen.control.solvers import make_solver
from biped_codegen.params import default_params
from biped_codegen.poses import start_pose
from biped_codegen.types import Measurement, Phase, Samples

P = default_params()
PY = {"solver": {"method": "gauss-newton-python", "compile_nlp": False}}


@pytest.fixture(scope="module")
def model():
    return load_model()


def _first_interval(model, cfg_dict: dict, rows=None, tau_hat=None, unload=0.0,
                    monkeypatch=None) -> dict:
    """Solve the stance NMPC (DSP, joints 1-2, the others' torques 0) once from the start
    pose at rest; the ground forces of the first planned interval at its start (N, N m)."""
    tau_hat = np.zeros(5) if tau_hat is None else tau_hat
    if rows is not None:
        monkeypatch.setattr(contact, "PER_STEP", rows)
    cfg = ControllerConfig.from_dict({**PY, **cfg_dict})
    prob = Problem("t", (0, 1), True, stance.terms, cfg, model, 0.02, (P.heel, P.toe))
    solver = make_solver(prob, cfg.solver, cfg.soft.rho, None)
    theta, p = start_pose(P), P.vector()
    pv = prob.layout.pack(x0=np.concatenate((theta, np.zeros(5))), plan=np.zeros((5, 3)),
                          p=p, tau_hat=tau_hat, rear_rel=-0.1, s_offset=0.0,
                          step_length=0.1, u_prev=np.zeros(5), unload=unload)
    U, info = solver.solve(np.zeros(prob.n_u), pv)
    assert not info.failed
    u = np.zeros(5)
    u[:2] = U[:2]
    acc, lam = model.dsp_dynamics(theta, np.zeros(5), u + tau_hat, p)
    f = model.base_reaction(theta, np.zeros(5), acc, p, lam)
    return {"f": np.asarray(f).ravel(), "lam": np.asarray(lam).ravel(),
            "tau1": float(u[0] + tau_hat[0])}


ON = {"contact": {"enabled": True}}
MU = ControllerConfig().contact.mu_plan


def test_off_by_default_and_the_problem_unchanged(model):
    cfg = ControllerConfig()
    assert not cfg.contact.enabled
    assert Layout(3).size == Layout(3, contact=cfg.contact.enabled).size
    off = Problem("a", (0, 1), True, stance.terms, cfg, model, 0.02, (P.heel, P.toe))
    on = Problem("b", (0, 1), True, stance.terms, ControllerConfig.from_dict(ON), model, 0.02,
                 (P.heel, P.toe))
    assert off.symbols[4].shape[0] < on.symbols[4].shape[0]  # the contact rows only when on
    assert Controller(P, ControllerConfig.from_dict(PY)).inner is None  # no inner loop added


def test_settings_are_validated():
    with pytest.raises(ConfigError, match="controller.contact.mu_plan"):
        ControllerConfig.from_dict({"contact": {"mu_plan": 0.0}})
    with pytest.raises(ConfigError, match="controller.contact.cop_margin"):
        ControllerConfig.from_dict({"contact": {"cop_margin": -0.01}})
    assert ControllerConfig().to_dict()["contact"]["mu_plan"] == MU < 0.8


def test_friction_cone_keeps_the_base_force_inside(model, monkeypatch):
    """At the start the unconstrained first interval needs |Fx|/Fy > 1 at the base foot; the
    friction rows alone bring it inside mu_plan."""
    free = _first_interval(model, {})
    assert abs(free["f"][0]) / free["f"][1] > 1.0
    cone = _first_interval(model, ON, (contact.friction_cone,), monkeypatch=monkeypatch)
    assert abs(cone["f"][0]) / cone["f"][1] <= MU + 0.01


def test_cop_on_sole_limits_the_ankle_torque(model, monkeypatch):
    """The unconstrained plan puts the CoP 0.6 m behind the ankle (tau1/Fy ~ 0.64 against a
    0.05 m heel); the CoP rows keep -(toe - m) Fy <= tau1 <= (heel - m) Fy, also with an
    estimate that adds 30 N m at the ankle."""
    c = ControllerConfig().contact
    free = _first_interval(model, {})
    assert free["tau1"] > P.heel * free["f"][1]
    for tau_hat in (np.zeros(5), np.full(5, 30.0)):
        r = _first_interval(model, ON, (contact.cop_on_sole,), tau_hat=tau_hat,
                            monkeypatch=monkeypatch)
        fy = r["f"][1]
        assert -(P.toe - c.cop_margin) * fy - 0.3 <= r["tau1"] <= (P.heel - c.cop_margin) * fy \
            + 0.3


def test_normal_force_margin(model, monkeypatch):
    """An estimate of +200 N m at the other hip (it pushes the rear leg down) makes the base
    foot pull (Fy < 0) in the unconstrained plan (the departure min_normal_force off); the
    normal rows alone hold Fy >= the margin."""
    base = {"departures": {"min_normal_force": float("-inf")}}
    tau = np.array([0.0, 0.0, 0.0, 200.0, 0.0])
    free = _first_interval(model, base, tau_hat=tau)
    assert free["f"][1] < 0.0
    r = _first_interval(model, {**base, **ON}, (contact.normal_force,), tau_hat=tau,
                        monkeypatch=monkeypatch)
    assert r["f"][1] >= ControllerConfig().contact.normal_margin - 1.0


def test_rear_foot_load_and_cone(model, monkeypatch):
    """With the CoP rows and case 1's 30 N m the plan unloads the rear foot to ~4 N; the rear
    rows keep lam_y >= the margin (the stance NMPC's two torques cannot also keep the rear
    foot's cone there: its rows' signs are pinned in test_rows_sign_conventions)."""
    tau = np.full(5, 30.0)
    cop = _first_interval(model, ON, (contact.cop_on_sole,), tau_hat=tau,
                          monkeypatch=monkeypatch)
    margin = ControllerConfig().contact.normal_margin
    assert cop["lam"][1] < margin
    both = _first_interval(model, ON, (contact.cop_on_sole, contact.rear_foot), tau_hat=tau,
                           monkeypatch=monkeypatch)
    assert both["lam"][1] >= margin - 1.0


def test_unload_flag_pulls_the_rear_load_to_the_target(model, monkeypatch):
    """From > 50 N to a few N inside the cone (the default, tight unload_friction_scale),
    and to < 2 N with the friction rows at the loose scale of the normal rows."""
    r = _first_interval(model, ON, (contact.rear_foot,), unload=1.0, monkeypatch=monkeypatch)
    free = _first_interval(model, ON, (contact.rear_foot,), unload=0.0, monkeypatch=monkeypatch)
    assert free["lam"][1] > 50.0 and 0 < r["lam"][1] < 5.0
    assert abs(r["lam"][0]) <= MU * r["lam"][1]
    loose = _first_interval(model, {"contact": {"enabled": True, "unload_friction_scale": 10.0}},
                            (contact.rear_foot,), unload=1.0, monkeypatch=monkeypatch)
    assert abs(loose["lam"][1]) < 2.0


def _ctx(fx, fy, lam=(0.0, 0.0), u1=0.0, tau1_hat=0.0, dsp=False, **contact_cfg) -> Context:
    """A one-step context with numbers for the forces and torques."""
    cfg = ControllerConfig.from_dict({"contact": {"enabled": True, "interval_ends": False,
                                                  **contact_cfg}})
    torques = ca.DM.zeros(5, 1)
    torques[0] = u1
    tau_hat = ca.DM.zeros(5, 1)
    tau_hat[0] = tau1_hat
    return Context(cfg, dsp, [ca.DM.zeros(5, 1)], [ca.DM.zeros(5, 1)], [ca.DM.zeros(10, 1)],
                   torques, {"tau_hat": tau_hat, "unload": 0.0, "p": ca.DM(P.vector())},
                   [(ca.DM([fx, fy]), ca.DM(list(lam)))], toe=P.toe, heel=P.heel)


def _worst(terms) -> float:
    return max(float(v) for v in terms.v)


def test_rows_sign_conventions():
    """Each row is <= 0 exactly when its constraint holds (Fy up, CoP = -tau1/Fy, tau1 > 0
    toward the heel)."""
    m = ControllerConfig().contact.cop_margin
    assert _worst(contact.normal_force(_ctx(0.0, 25.0), 0)) <= 0 < _worst(
        contact.normal_force(_ctx(0.0, 15.0), 0))
    assert _worst(contact.friction_cone(_ctx(-0.59 * 100, 100.0), 0)) <= 0 < _worst(
        contact.friction_cone(_ctx(-0.61 * 100, 100.0), 0))
    fy = 400.0
    heel_ok = (P.heel - m) * fy - 1.0
    assert _worst(contact.cop_on_sole(_ctx(0.0, fy, u1=heel_ok - 30.0, tau1_hat=30.0), 0)) <= 0
    assert _worst(contact.cop_on_sole(_ctx(0.0, fy, u1=heel_ok + 2.0), 0)) > 0
    assert _worst(contact.cop_on_sole(_ctx(0.0, fy, u1=-(P.toe - m) * fy + 1.0), 0)) <= 0
    assert _worst(contact.cop_on_sole(_ctx(0.0, fy, u1=-(P.toe - m) * fy - 2.0), 0)) > 0
    assert contact.rear_foot(_ctx(0.0, fy, lam=(0.0, 5.0)), 0).v == []  # SSP: no rear foot
    assert _worst(contact.rear_foot(_ctx(0.0, fy, lam=(10.0, 30.0), dsp=True), 0)) <= 0
    assert _worst(contact.rear_foot(_ctx(0.0, fy, lam=(20.0, 30.0), dsp=True), 0)) > 0
    assert _worst(contact.rear_foot(_ctx(0.0, fy, lam=(1.0, 10.0), dsp=True), 0)) > 0


def test_lift_off_waits_for_an_unloaded_rear_foot(monkeypatch):
    """With liftoff_unload the controller asks lift-off only when the rear load its torques
    give (nominal model) is below liftoff_max_load; without it, as soon as the rule says."""
    theta = start_pose(P)
    ahead = theta + np.array([0.35, 0.35, 0.0, 0.35, 0.35])  # the CoM past the front ankle
    for unload, expect in ((False, True), (True, False)):
        cfg = ControllerConfig.from_dict({**PY, "contact": {"enabled": True,
                                                            "liftoff_unload": unload}})
        ctrl = Controller(P, cfg)
        monkeypatch.setattr(ctrl, "rear_load", lambda *a: 100.0)  # a loaded rear foot
        ctrl.reset()
        empty = Samples(np.zeros(0), np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 5)),
                        np.zeros(0), np.zeros(0))
        ctrl.step(Measurement(0.0, theta, np.zeros(5), Phase.DSP, 0.0, -0.1, empty, 0))
        ctrl.step(Measurement(0.02, ahead, np.zeros(5), Phase.DSP, 0.0, -0.1, empty, 0))
        assert ctrl.lift_off is expect


def test_unloading_tightens_the_rear_cone_scale():
    """While unloading, the rear foot's friction rows are normalised by unload_friction_scale,
    not by the normal rows' scale: the cone must hold as the load vanishes."""
    lam = (0.9, 1.0)  # |lam_x| / lam_y = 0.9 > mu_plan = 0.6: 0.3 N outside the cone

    def rows(scale, unload):
        ctx = _ctx(0.0, 500.0, lam=lam, dsp=True, unload_friction_scale=scale)
        ctx.data["unload"] = unload
        return [float(v) for v in contact.rear_foot(ctx, 0).v]

    excess = lam[0] - MU * lam[1]
    loaded, unloading = rows(0.1, 0.0), rows(0.1, 1.0)
    scale_force = ControllerConfig().soft.scale_force
    assert loaded[2] == pytest.approx(excess / scale_force)
    assert unloading[2] == pytest.approx(excess / 0.1)
    assert rows(0.05, 1.0)[2] == pytest.approx(2 * unloading[2])
    assert rows(0.05, 1.0)[:2] == pytest.approx(unloading[:2])


def _speed_residuals(model, contact_cfg: dict, dcom: float = 0.0, dsp: bool = True
                     ) -> np.ndarray:
    """The stance NMPC's speed residuals (eq. 6, one per prediction step) at U = 0, from the
    start pose with the CoM's measured x speed ``dcom`` (all joints turning about the base
    ankle at the rate that gives it)."""
    cfg = ControllerConfig.from_dict({**PY, "contact": contact_cfg})
    prob = Problem("t", (0, 1), dsp, stance.terms, cfg, model, 0.02, (P.heel, P.toe))
    theta, p = start_pose(P), P.vector()
    dtheta = np.zeros(5)
    if dcom:
        v = np.asarray(model.com_velocity(theta, np.ones(5), p)).ravel()
        dtheta = np.ones(5) * dcom / v[0]  # a rigid rotation about the base ankle
    pv = prob.layout.pack(x0=np.concatenate((theta, dtheta)), plan=np.zeros((5, 3)), p=p,
                          tau_hat=np.zeros(5), rear_rel=-0.1, s_offset=0.0,
                          step_length=0.1, u_prev=np.zeros(5))
    U, P_, r_main = prob.symbols[:3]
    r = np.asarray(ca.Function("r", [U, P_], [r_main])(np.zeros(prob.n_u), pv)).ravel()
    return r[prob.n_u:prob.n_u + 3]  # after the energy entries, one per step


@pytest.mark.parametrize("dcom", [0.0, 0.1])
def test_speed_accel_max_ramps_the_target_from_the_measured_speed(model, dcom):
    """With speed_accel_max = a the target of step k is v0 + min(alpha v_d - v0, a t_k),
    t_k = (k + 1) dt: the residuals differ from the paper's by sqrt(w) (alpha v_d - that)."""
    a, dt, v_d = 0.6, 0.02, ControllerConfig().paper.speed
    w = np.sqrt(ControllerConfig().weights.w_stance_speed)
    paper = _speed_residuals(model, {"enabled": True}, dcom)
    ramped = _speed_residuals(model, {"enabled": True, "speed_accel_max": a}, dcom)
    v0 = dcom
    target = np.array([v0 + min(v_d - v0, a * (k + 1) * dt) for k in range(3)])
    # alpha = tanh(1.2 / 0.04) = 1 to 1e-25 at the start; the travelled CoM changes it by < 1e-9
    assert ramped - paper == pytest.approx(w * (v_d - target), abs=1e-6)
    # off (inf) is the paper's target exactly
    assert _speed_residuals(model, {"enabled": True, "speed_accel_max": float("inf")}, dcom) \
        == pytest.approx(paper, abs=0)


@pytest.mark.parametrize("dsp", [True, False])
@pytest.mark.parametrize("dcom", [0.0, 0.25])
def test_speed_reachable_is_the_pendulum_over_the_support(model, dsp, dcom):
    """speed_reachable: the target's rate within omega^2 (x_CoM - x_CoP) over the CoP's range
    (the sole with its margins; back to the rear ankle in DSP), at the measured state."""
    theta, p, m = start_pose(P), P.vector(), ControllerConfig().contact.cop_margin
    com = model.points(theta, p)["com"]
    w2 = 9.81 / com[1]
    back = -0.1 if dsp else -(P.heel - m)  # the helper's rear_rel
    a_lo, a_hi = w2 * (com[0] - (P.toe - m)), w2 * (com[0] - back)
    v_d, w = 0.3, np.sqrt(ControllerConfig().weights.w_stance_speed)
    paper = _speed_residuals(model, {"enabled": True}, dcom, dsp)
    reach = _speed_residuals(model, {"enabled": True, "speed_reachable": True}, dcom, dsp)
    target = np.array([dcom + min(max(v_d - dcom, a_lo * t), a_hi * t)
                       for t in 0.02 * np.arange(1, 4)])
    assert reach - paper == pytest.approx(w * (v_d - target), abs=1e-6)
    assert a_lo < 0 < a_hi and abs(a_hi * 0.06) < v_d  # the ramp binds: a real test


def test_ground_aware_swing_stops_eq17_asking_backward_speed_below_ground():
    """Eq. 17 at a planned tip below the ground: the paper's s < 0 bounds the foot's speed to
    backward values; with ground_aware_swing the bounds are those at the ground (0)."""
    from types import SimpleNamespace

    from biped_codegen.control import swing

    def rows(on: bool, ye: float) -> list[float]:
        cfg = ControllerConfig.from_dict({"contact": {"enabled": True,
                                                      "ground_aware_swing": on}})
        f = swing.Foot(xe=0.1, ye=ye, dxe=0.0, dye=-0.1, dx=0.3, ahead=1.0, stopping=0.0,
                       alpha=1.0)
        return [float(v) for v in swing.forward_speed(SimpleNamespace(cfg=cfg), 0, f).v]

    assert rows(False, -0.005)[1] > 0  # a standing foot below ground violates the paper's
    assert rows(True, -0.005) == pytest.approx(rows(True, 0.0))
    assert max(rows(True, -0.005)) <= 0  # at rest on the ground both bounds hold
    assert rows(True, 0.02) == pytest.approx(rows(False, 0.02))  # above ground: the paper's


@pytest.mark.parametrize("k", [0, 2])
def test_unload_rate_ramps_the_rear_target_down_from_the_measured_load(k):
    """With unload_rate r the unloading row pulls lam_y to max(unload_target, L0 - r t_k),
    t_k = (k + 1) dt, L0 the rear load at the measured state; inf: to unload_target at once."""
    def upper(rate, lam_y, l0=120.0):
        ctx = _ctx(0.0, 500.0, lam=(0.0, lam_y), dsp=True, unload_rate=rate)
        ctx.data.update(unload=1.0, rear_load0=l0)
        ctx.dt = 0.02
        ctx.theta = [ca.DM.zeros(5, 1)] * 3
        ctx.forces = [ctx.forces[0]] * 3
        return float(contact.rear_foot(ctx, k).v[1])

    target = 120.0 - 2000.0 * (k + 1) * 0.02  # 80 N at k = 0, 0 N (the floor) at k = 2
    target = max(target, ControllerConfig().contact.unload_target)
    assert upper(2000.0, target) == pytest.approx(0.0, abs=1e-12)
    assert upper(2000.0, target + 5.0) > 0
    if target > 0:
        assert upper(2000.0, target - 5.0) < 0
    assert upper(float("inf"), 0.0) == pytest.approx(0.0)  # at once: the floor
    assert upper(float("inf"), 40.0) > 0


@pytest.mark.parametrize("k", [0, 2])
def test_unload_band_keeps_the_rear_load_on_the_ramp(k):
    """With a finite unload_band b (and unload_rate r) the unloading rear foot's load is
    also held at least the ramp's target less b: a row >= 0 below max(unload_target,
    L0 - r t_k) - b, none without the band or while not unloading; the ceiling stays."""
    def rows(band, lam_y, unload=1.0, l0=120.0):
        ctx = _ctx(0.0, 500.0, lam=(0.0, lam_y), dsp=True, unload_rate=2000.0,
                   unload_band=band)
        ctx.data.update(unload=unload, rear_load0=l0)
        ctx.dt = 0.02
        ctx.theta = [ca.DM.zeros(5, 1)] * 3
        ctx.forces = [ctx.forces[0]] * 3
        return [float(v) for v in contact.rear_foot(ctx, k).v]

    target = max(120.0 - 2000.0 * (k + 1) * 0.02, ControllerConfig().contact.unload_target)
    floor = target - 30.0
    assert len(rows(float("inf"), 0.0)) == 4  # no floor row without the band
    assert rows(30.0, floor)[-1] == pytest.approx(0.0, abs=1e-12)
    assert rows(30.0, floor - 5.0)[-1] > 0  # fell faster than the ramp
    assert rows(30.0, floor + 5.0)[-1] < 0
    assert rows(30.0, floor - 5.0, unload=0.0)[-1] == 0.0  # only while unloading
    assert rows(30.0, target + 5.0)[1] > 0  # the ceiling as before


def test_nominal_contact_lifts_off_on_the_strict_ground():
    """The named attempt (issue 14, work in progress): on the strict ground the controller
    unloads the rear foot and lifts off (accepted at <= 1 N, none refused), and the first
    touchdown comes before any violation; the defaults fall at the first sub-step there."""
    import copy

    from biped_codegen.scenarios import SCENARIOS, run_scenario

    sc = copy.deepcopy(SCENARIOS["nominal-contact"])
    sc.update(name="nominal-contact", t_max=1.2)
    s = run_scenario(sc).summary
    assert s["contact_check"] == "strict" and s["liftoff_refusals"] == 0
    assert s["max_liftoff_rear_load_n"] <= 1.0
    assert s["steps"] >= 1
    assert not s["fell"] or s["fall_time_s"] > 1.0
    plain = copy.deepcopy(SCENARIOS["nominal"])
    plain.update(name="nominal", t_max=0.1, plant={"contact_check": "strict"})
    assert run_scenario(plain).summary["fall_time_s"] < 0.001  # what the rows change


def test_a_refused_lift_off_offset_lowers_the_unloading_target_and_shifts_the_cone():
    """While unloading with unload_offset d (the load the ground carried beyond the model at
    refused lift-offs): lam_y is asked to be at most unload_target - d, and the cone rows
    hold |lam_x| <= mu (lam_y + d), the load the ground is taken to carry."""
    mu = ControllerConfig().contact.mu_plan

    def rows(lam, offset):
        ctx = _ctx(0.0, 500.0, lam=lam, dsp=True)
        ctx.data.update(unload=1.0, unload_offset=offset)
        return [float(v) for v in contact.rear_foot(ctx, 0).v]

    # lam_y = -3 N by the model: above the target -5 N with d = 5, at it with d = 3
    assert rows((0.0, -3.0), 5.0)[1] > 0 and rows((0.0, -3.0), 3.0)[1] == pytest.approx(0.0)
    # lam_x = 1 N at lam_y = -3 N: inside the cone once d = 5 (held 2 N), outside with d = 0
    assert max(rows((mu * 2.0 - 0.1, -3.0), 5.0)[2:]) <= 0
    assert max(rows((mu * 2.0 - 0.1, -3.0), 0.0)[2:]) > 0
    # not unloading: the offset is not used
    ctx = _ctx(0.0, 500.0, lam=(0.0, 30.0), dsp=True)
    ctx.data.update(unload=0.0, unload_offset=50.0)
    assert max(float(v) for v in contact.rear_foot(ctx, 0).v) <= 0


def test_refused_lift_offs_raise_the_offset_up_to_its_cap(monkeypatch):
    """Each control step in DSP after a lift-off request (refused: still in DSP) raises the
    offset by refusal_step, at most refusal_max; out of DSP or not unloading it is 0, and the
    projection gets the same value."""
    cfg = ControllerConfig.from_dict({**PY, "contact": {
        "enabled": True, "liftoff_unload": True, "inner_projection": True,
        "refusal_step": 2.0, "refusal_max": 5.0}})
    ctrl = Controller(P, cfg)
    ctrl.lift_off = True
    seen = []
    for dsp, unload in ((True, True), (True, True), (True, True), (True, True), (False, True),
                        (True, True), (True, False)):
        ctrl.update_refusal_offset(dsp, unload)
        seen.append(ctrl._refusal_offset)
        assert ctrl._projection.rear_offset == ctrl._refusal_offset
    assert seen == [2.0, 4.0, 5.0, 5.0, 0.0, 2.0, 0.0]
    ctrl.lift_off = False  # no request at the last step: nothing refused
    ctrl.update_refusal_offset(True, True)
    assert ctrl._refusal_offset == 0.0


def _fed(lam, reading, unload=0.0, kappa=0.2, fy=500.0, fx=0.0, u1=0.0):
    """A DSP context with the sensors' rows: zero bias, the last reading ``reading`` (base Fx,
    Fy, rear lam_x, lam_y, tau1) and contact.change_margin ``kappa``."""
    ctx = _ctx(fx, fy, lam=lam, u1=u1, dsp=True, force_feedback=True, change_margin=kappa)
    ctx.data.update(unload=unload, force_bias=ca.DM.zeros(5, 1),
                    force_reading=ca.DM(list(reading)))
    return ctx


def test_change_margin_keeps_a_share_of_the_planned_change_as_margin():
    """contact.change_margin k: each force of the rows is taken at its worst within k |its
    change from the last reading| (smoothed over 1 N): a rear load planned down from a
    reading of 70 N needs lam_y >= 20 + k sqrt((70 - lam_y)^2 + 1) N, the cone shrinks by
    the same, and a plan at the
    reading keeps (almost) the plain rows; none of it while the rear foot is unloaded."""
    m = ControllerConfig().contact.normal_margin
    reading = (0.0, 500.0, -40.0, 70.0, 0.0)
    lo, hi = m, 70.0  # the load that just meets lam_y >= m + k sqrt((70 - lam_y)^2 + 1)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mid < m + 0.2 * math.hypot(70.0 - mid, 1.0) else (lo, mid)
    need = 0.5 * (lo + hi)
    assert need > m + 5.0
    rows = contact.rear_foot(_fed((0.0, need - 0.1), (0.0, 500.0, 0.0, 70.0, 0.0)), 0).v
    assert float(rows[0]) > 0  # the plain row (lam_y >= 20 N) holds, the margin's does not
    rows = contact.rear_foot(_fed((0.0, need + 0.1), (0.0, 500.0, 0.0, 70.0, 0.0)), 0).v
    assert float(rows[0]) < 0
    assert _worst(contact.rear_foot(_fed((0.0, need - 0.1), reading, kappa=0.0), 0)) <= 0
    # the cone: lam_x planned from -40 to -10 N at lam_y 20 N: plain |lam_x| <= 12 N holds
    lam = (-10.0, 20.0)
    assert _worst(contact.rear_foot(_fed(lam, reading, kappa=0.0), 0)) <= 0
    assert _worst(contact.rear_foot(_fed(lam, reading), 0)) > 0
    # while unloading the rear rows are the plain ones
    plain = [float(v) for v in contact.rear_foot(_fed(lam, reading, unload=1.0, kappa=0.0),
                                                  0).v]
    fed = [float(v) for v in contact.rear_foot(_fed(lam, reading, unload=1.0), 0).v]
    assert fed == pytest.approx(plain)
    # at the reading only the 1 N smoothing is left
    at = contact.rear_foot(_fed((-40.0, 70.0), reading), 0).v
    flat = contact.rear_foot(_fed((-40.0, 70.0), reading, kappa=0.0), 0).v
    assert float(at[0]) - float(flat[0]) == pytest.approx(0.2 / ControllerConfig().soft.scale_force)
    # the base foot: normal force, cone and CoP rows with the base's change
    base = (0.0, 30.0)  # Fy planned from 500 N down to 30 N
    assert _worst(contact.normal_force(_fed(lam, reading, kappa=0.0, fy=30.0), 0)) <= 0
    assert _worst(contact.normal_force(_fed(lam, reading, fy=base[1]), 0)) > 0
    assert _worst(contact.friction_cone(_fed(lam, reading, kappa=0.0, fy=400.0, fx=200.0),
                                        0)) <= 0
    assert _worst(contact.friction_cone(_fed(lam, reading, fy=400.0, fx=200.0), 0)) > 0
    u1 = (P.heel - ControllerConfig().contact.cop_margin) * 300.0 - 1.0  # CoP near the heel
    assert _worst(contact.cop_on_sole(_fed(lam, reading, kappa=0.0, fy=300.0, u1=u1), 0)) <= 0
    assert _worst(contact.cop_on_sole(_fed(lam, reading, fy=300.0, u1=u1), 0)) > 0


def test_change_margin_needs_the_readings():
    """Without the feet's readings there is no change to keep a margin of: refused by name."""
    with pytest.raises(ConfigError, match="controller.contact.change_margin"):
        ControllerConfig.from_dict({"contact": {"enabled": True, "change_margin": 0.2}})
    ControllerConfig.from_dict({"contact": {"enabled": True, "force_feedback": True,
                                            "change_margin": 0.2}})


@pytest.mark.parametrize("k", [0, 1, 2])
def test_a_pull_target_drops_the_rear_cone_where_it_pulls(k):
    """unload_target < 0 (a pull, which lifts the foot as the torques apply): while
    unloading, a ramp's step keeps its load when that is at least normal_margin and is the
    pull below it; at the pull's steps the rear foot's cone and margin rows are off, at the
    ramp's steps both hold (held or pulled, no load in between); loaded, or with a target
    of 0, the cone holds."""
    def rows(target, unload, lam=(30.0, -20.0)):
        ctx = _ctx(0.0, 500.0, lam=lam, dsp=True, unload_rate=2000.0,
                   unload_target=target, liftoff_unload=True)
        ctx.data.update(unload=unload, rear_load0=100.0)
        ctx.dt = 0.02
        ctx.theta = [ca.DM.zeros(5, 1)] * 3
        ctx.forces = [ctx.forces[0]] * 3
        return [float(v) for v in contact.rear_foot(ctx, k).v]

    margin = ControllerConfig().contact.normal_margin  # 20 N
    ramp = 100.0 - 2000.0 * (k + 1) * 0.02  # 60, 20 and -20 N
    pulled = rows(-20.0, 1.0)
    if ramp >= margin:  # the ramp's target is a push: the cone, the ceiling and the margin
        assert pulled[1:4] == pytest.approx(rows(0.0, 1.0)[1:4])
        assert max(pulled[2:4]) > 0
        assert pulled[1] == pytest.approx((-20.0 - ramp) / 10.0)  # unload_scale 10 N
        assert pulled[0] == pytest.approx((margin + 20.0) / 10.0)  # a pull is not asked
        assert rows(0.0, 1.0)[0] == pytest.approx(20.0 / 10.0)  # a target of 0: floor 0 N
        assert rows(-20.0, 1.0, lam=(0.0, margin))[0] == pytest.approx(0.0)
    else:
        assert pulled[2:4] == [0.0, 0.0]
        assert pulled[1] == pytest.approx(0.0, abs=1e-12)  # at the pull's target
        assert max(rows(0.0, 1.0)[2:4]) > 0  # a target of 0 keeps the cone
    assert max(rows(-20.0, 0.0)[2:4]) > 0  # loaded: the cone holds


def test_a_pull_ramp_skips_the_loads_below_the_margin():
    """With a pull the unloading plan's rear loads (the shares the NMPCs start from) are the
    ramp's where they are at least normal_margin and the pull's below it."""
    cfg = ControllerConfig.from_dict({**PY, "contact": {
        "enabled": True, "liftoff_unload": True, "unload_rate": 3000.0,
        "unload_target": -20.0}})
    ctrl = Controller(P, cfg)
    assert ctrl._ramp_loads(150.0) == pytest.approx([90.0, 30.0, -20.0])
    assert ctrl._ramp_loads(75.0) == pytest.approx([-20.0, -20.0, -20.0])  # 15 N < 20 N
    zero = Controller(P, ControllerConfig.from_dict({**PY, "contact": {
        "enabled": True, "liftoff_unload": True, "unload_rate": 3000.0}}))
    assert zero._ramp_loads(75.0) == pytest.approx([15.0, 0.0, 0.0])
