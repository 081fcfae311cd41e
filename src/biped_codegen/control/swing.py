"""Swing-leg NMPC (eqs. 13-20): torques of joints 4-5 (swing hip, swing knee).

Its cost is a sum of named terms. The paper's: :func:`energy` (eqs. 13, 20), :func:`foot_height`
(13 with the weight of 19), :func:`joint_ranges` (14), :func:`height_range` (16),
:func:`forward_speed` (17), :func:`vertical_speed` (18); eq. 15 (torque limits) is the
solver's bounds. The departures: :func:`lift_or_set_down`, :func:`past_step`, and the landing
depth and stopping rule inside :func:`height_range` and :func:`vertical_speed`.

Smoothing (README): the switch of eq. 19 on x_e > x_b is a sigmoid of width ``gate_width``,
sgn(x_e - x_b) of eq. 18 a tanh of the same width; eq. 19's denominator is saturated at
epsilon so the weight only grows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from biped_codegen.control import nlp, stance
from biped_codegen.control.config import ControllerConfig
from biped_codegen.control.nlp import Context, Terms, joint_angles_mx, soft_range
from biped_codegen.control.support import alpha, sigmoid, stop_stage, w2_swing
from biped_codegen.params import P_GRAVITY

JOINTS = (3, 4)


@dataclass(frozen=True)
class Foot:
    """The swing tip at one prediction step (base-relative, m and m/s) and the switches the
    terms share, each built once."""

    xe: ca.MX
    ye: ca.MX
    dxe: ca.MX
    dye: ca.MX
    dx: ca.MX  # the CoM speed eqs. 17-18 scale with (capped: departure swing_speed_cap)
    ahead: ca.MX  # sigmoid of x_e > x_b
    stopping: ca.MX  # 0 while alpha >= 1/2, 1 at alpha = 0
    alpha: ca.MX


def foot(ctx: Context, k: int) -> Foot:
    """The swing tip's position, speed and switches at prediction step k."""
    cfg, y = ctx.cfg, ctx.y[k]
    dx = y[nlp.Y_DCOM_X]
    if math.isfinite(cfg.departures.swing_speed_cap):
        dx = ca.fmin(dx, cfg.departures.swing_speed_cap)
    xe = y[nlp.Y_TIP_X]
    ahead = sigmoid(xe / cfg.soft.gate_width)
    a = alpha(y[nlp.Y_COM_X] + ctx.data["s_offset"], cfg.paper)
    stopping = ca.fmin(ca.fmax(1.0 - 2.0 * a, 0.0), 1.0)
    return Foot(xe, y[nlp.Y_TIP_Y], y[nlp.Y_DTIP_X], y[nlp.Y_DTIP_Y], dx, ahead, stopping, a)


def energy(ctx: Context) -> Terms:
    """Eqs. 13 / 20, first sum: w1^Sw times the squared torques of joints 4-5. With
    ``contact.dsp_load_share``, in DSP, the torques are weighed against the rear leg's share
    of the static load (``load_share``; while unloading, at the unload ramp's load)."""
    w = math.sqrt(ctx.cfg.weights.w_swing_energy)
    c = ctx.cfg.contact
    if ctx.dsp and c.enabled and c.dsp_load_share:
        share = ca.repmat(ctx.data["load_share"][list(JOINTS)], ctx.torques.shape[1], 1)
        return Terms([w * (ctx.energy_u(JOINTS) - share)])
    return Terms([w * ctx.energy_u(JOINTS)])


def joint_ranges(ctx: Context, k: int) -> Terms:
    """Eq. 14: q4, q5 within Table 2's ranges (soft, rad); in both phases."""
    lim, scale = ctx.cfg.paper.limits, ctx.cfg.soft.scale_angle
    q = joint_angles_mx(ctx.theta[k])
    return Terms(v=soft_range(q[3], lim.q4, scale) + soft_range(q[4], lim.q5, scale))


def capture_point(ctx: Context, k: int) -> ca.MX:
    """The linear inverted pendulum's capture point x_CoM + xdot_CoM / omega, omega =
    sqrt(g / y_CoM), base-relative (m), at prediction step k."""
    return _capture_point_of(ctx, ctx.y[k])


def _capture_point_of(ctx: Context, y: ca.MX) -> ca.MX:
    omega = ca.sqrt(ctx.data["p"][P_GRAVITY] / ca.fmax(y[nlp.Y_COM_Y], 0.1))
    return y[nlp.Y_COM_X] + y[nlp.Y_DCOM_X] / omega


def foot_height(ctx: Context, k: int, f: Foot) -> Terms:
    """Eq. 13, second sum, with eq. 19's weight: w2^Sw y_e once the foot is ahead. With
    ``contact.capture_gate`` only once the foot is far enough ahead that its sole can hold the
    capture point: x_e >= x_cap - (toe - cop_margin)."""
    ahead = f.ahead
    c = ctx.cfg.contact
    if c.enabled and c.capture_gate:
        reach = capture_point(ctx, k) - (ctx.toe - c.cop_margin)
        ahead = ahead * sigmoid((f.xe - reach) / ctx.cfg.soft.gate_width)
    return Terms(c=ahead * w2_swing(ctx.y[k][nlp.Y_COM_X], ctx.cfg.paper, ctx.toe) * f.ye)


def lift_or_set_down(ctx: Context, k: int, f: Foot) -> Terms:
    """Departure behind the stance foot: -lift_reward (2 alpha - 1) y_e while walking on,
    +set_down_weight min(1 - 2 alpha, 1) y_e once stopping."""
    dep = ctx.cfg.departures
    return Terms(c=(1.0 - f.ahead) * f.ye * (-dep.lift_reward * ca.fmax(2.0 * f.alpha - 1.0, 0.0)
                                             + dep.set_down_weight * f.stopping))


def past_step(ctx: Context, k: int, f: Foot) -> Terms:
    """Departure: +past_step_weight y_e once the foot is past past_step_fraction L (eq. 18's
    step length), and with capture_point_landing no earlier than the capture point
    x_CoM + xdot_CoM / omega, omega = sqrt(g / y_CoM)."""
    cfg = ctx.cfg
    dep = cfg.departures
    x_land = dep.past_step_fraction * ctx.data["step_length"]
    if dep.capture_point_landing:
        x_land = ca.fmax(x_land, capture_point(ctx, k))
    return Terms(c=dep.past_step_weight * sigmoid((f.xe - x_land) / cfg.soft.gate_width) * f.ye)


def height_range(ctx: Context, k: int, f: Foot) -> Terms:
    """Eq. 16: 0 <= y_e <= h_m (soft). Departure ``landing_depth``: the floor is -depth where
    the foot is to land (ahead, and behind once stopping with land_when_stopping), since the
    prediction knows no ground and with y_e >= 0 it plans to hover; with capture stepping
    behind too once the last step has landed (the foot is set down where it is)."""
    cfg = ctx.cfg
    lim, dep = cfg.paper.limits, cfg.departures
    behind_depth = f.stopping if dep.land_when_stopping else 0.0
    if cfg.contact.enabled and cfg.contact.capture_stepping:  # the last step has landed
        behind_depth = ca.fmax(behind_depth, stop_stage(ctx.data["stop_stage"])[1])
    floor = lim.swing_height[0] - dep.landing_depth * ca.fmax(f.ahead, behind_depth)
    return Terms(v=soft_range(f.ye, (floor, lim.swing_height[1]), cfg.soft.scale_height))


def forward_speed(ctx: Context, k: int, f: Foot) -> Terms:
    """Eq. 17: beta_min xdot s <= xdot_e <= beta_max xdot s, s = sin(pi/2 y_e / h_m). With
    ``contact.ground_aware_swing``, s = 0 below the ground (y_e < 0), where the paper's s < 0
    asks a backward speed of a foot the plan sets down through the ground (departure
    ``landing_depth``): the foot would hover at y_e = 0 instead of landing."""
    cfg = ctx.cfg
    ye = f.ye
    if cfg.contact.enabled and cfg.contact.ground_aware_swing:  # no backward speed below it
        ye = ca.fmax(ye, 0.0)
    s = ca.sin(math.pi / 2 * ye / cfg.paper.limits.swing_height[1])
    return Terms(v=[(cfg.paper.beta_min * f.dx * s - f.dxe) / cfg.soft.scale_speed,
                    (f.dxe - cfg.paper.beta_max * f.dx * s) / cfg.soft.scale_speed])


def vertical_speed(ctx: Context, k: int, f: Foot) -> Terms:
    """Eq. 18: delta xdot sin(pi x_e / L) sin(pi y_e / h_m) + sgn(x_e) ydot_e <= 0. Behind the
    stance foot it makes the foot rise, so it is dropped there once stopping (departure
    set_down_weight > 0). ``experimental.eq18_past_step`` changes what it asks past L."""
    cfg = ctx.cfg
    L = ctx.data["step_length"]
    h_m = cfg.paper.limits.swing_height[1]
    sin18 = ca.sin(math.pi * f.xe / L)
    if cfg.experimental.eq18_past_step == "hold":  # past L: sin(pi) = 0, the foot may not rise
        sin18 = ca.sin(math.pi * ca.fmin(f.xe, L) / L)
    elif cfg.experimental.eq18_past_step == "descend":  # past L: the descent bound mirrored
        sin18 = ca.if_else(f.xe > L, -sin18, sin18)
    keep18 = (1.0 - f.stopping * (1.0 - f.ahead) if cfg.departures.set_down_weight > 0
              else 1.0)
    return Terms(v=[keep18 * (cfg.paper.delta * f.dx * sin18 * ca.sin(math.pi * f.ye / h_m)
                              + ca.tanh(f.xe / cfg.soft.gate_width) * f.dye)
                    / cfg.soft.scale_speed])


def landing_cone(ctx: Context, k: int, f: Foot) -> Terms:
    """``contact.landing_cone`` (issue 14): where the foot is ahead and within
    ``landing_height`` of the ground (with capture stepping, once the last step has landed,
    behind as well), its horizontal speed at most mu_plan times its downward
    speed, |xdot_e| <= mu_plan max(-ydot_e, 0) (soft, m/s): the touchdown's impulse, which stops
    the foot, then points into the friction cone (exactly so for an isotropic effective mass
    at the tip; the leg's is larger along its axis, which is near vertical at a landing)."""
    c = ctx.cfg.contact
    if not (c.enabled and c.landing_cone):
        return Terms()
    where = f.ahead
    if c.capture_stepping:  # once the last step has landed a foot behind is set down too
        where = ca.fmax(where, stop_stage(ctx.data["stop_stage"])[1])
    near = where * sigmoid((c.landing_height - f.ye) / ctx.cfg.soft.gate_width)
    down = ca.fmax(-f.dye, 0.0)
    scale = ctx.cfg.soft.scale_speed
    return Terms(v=[near * (f.dxe - c.mu_plan * down) / scale,
                    near * (-f.dxe - c.mu_plan * down) / scale])


def capture_target(ctx: Context, k: int, f: Foot) -> ca.MX:
    """``contact.capture_stepping``: where the swing foot is to land, base-relative (m).
    Walking on: ``capture_offset`` behind the capture point x_cap (the linear inverted
    pendulum then carries the CoM over the new foot), at least ``min_step`` ahead of the
    stance ankle (slow starts otherwise close the feet). The last step (the controller's stop
    stage 1, from when the measured x_cap passed the CoM's goal): ``stop_offset`` behind
    x_cap, so that braking with the CoP toward the toe stops the CoM over the new sole. At
    most ``max_step`` ahead: a runaway capture point does not keep the foot in the air."""
    c = ctx.cfg.contact
    xcap = capture_point(ctx, k)
    last, _ = stop_stage(ctx.data["stop_stage"])
    offset = c.capture_offset + last * (c.stop_offset - c.capture_offset)
    target = ca.fmax(xcap - offset, c.min_step)
    return ca.fmin(target, c.max_step) if math.isfinite(c.max_step) else target


def capture_step(ctx: Context, k: int, f: Foot) -> Terms:
    """``contact.capture_stepping`` (issue 14), in place of eqs. 17-19: speed targets that
    carry the swing foot to :func:`capture_target` x_t, sqrt(w) (xdot_e - v_x) and
    sqrt(w) (ydot_e - v_y), w = ``capture_weight``:

    * v_x = clip(g (x_t - x_e), -v_max, v_max) min(y_e / (h/2), 1): toward the target, not
      while the foot is still at the ground behind the stance foot (g ``swing_gain``, v_max
      ``swing_speed_max``, h ``swing_clearance``);
    * v_y = g (y_ref - y_e) - v_land (1 - y_ref / h), y_ref = clip(x_t - x_e, 0, h): up to
      the clearance, down a 45 degree glide path to the target, and onto the ground there at
      ``landing_speed`` v_land (the prediction knows no ground);
    * the target's own speed is added to v_x, so the foot reaches a moving target; v_x is
      reached from the measured tip speed at most at ``swing_accel_max`` (the swing's
      reaction on the stance leg and torso);
    * once the last step has landed (stop stage 2), a foot in the air is set down where it
      is."""
    c = ctx.cfg.contact
    h, g = c.swing_clearance, c.swing_gain
    _, landed = stop_stage(ctx.data["stop_stage"])
    gap = (1.0 - landed) * (capture_target(ctx, k, f) - f.xe)  # landed: down where it is
    # the target's own speed over the step before (from the measured state at k = 0)
    before = capture_point(ctx, k - 1) if k > 0 else _capture_point_of(ctx, ctx.y0)
    moving = (1.0 - landed) * (capture_point(ctx, k) - before) / ctx.dt
    lifted = ca.fmax(ca.fmin(ca.fmax(f.ye / (0.5 * h), 0.0), 1.0), f.ahead)
    vx = ca.fmin(ca.fmax(moving + g * gap, -c.swing_speed_max), c.swing_speed_max) * lifted
    if math.isfinite(c.swing_accel_max):  # reached from the measured tip speed at that rate
        v0, reach = ctx.y0[nlp.Y_DTIP_X], c.swing_accel_max * (k + 1) * ctx.dt
        vx = ca.fmin(ca.fmax(vx, v0 - reach), v0 + reach)
    y_ref = ca.fmin(ca.fmax(gap, 0.0), h)
    vy = g * (y_ref - f.ye) - c.landing_speed * (1.0 - y_ref / h)
    w = math.sqrt(c.capture_weight)
    return Terms([w * (f.dxe - vx), w * (f.dye - vy)])


#: The SSP terms of each prediction step, in the order they are summed.
SSP_TERMS = (foot_height, lift_or_set_down, past_step, height_range, forward_speed,
             vertical_speed, landing_cone)

#: With ``contact.capture_stepping``: the foot placed by the capture point (eqs. 17-19 off).
CAPTURE_TERMS = (lift_or_set_down, height_range, capture_step, landing_cone)


def step_terms(cfg: ControllerConfig) -> tuple:
    """The SSP terms of each prediction step under ``cfg``: CAPTURE_TERMS with
    ``contact.capture_stepping``, SSP_TERMS otherwise."""
    c = cfg.contact
    return CAPTURE_TERMS if c.enabled and c.capture_stepping else SSP_TERMS


def push_off(cfg: ControllerConfig) -> bool:
    """``contact.dsp_push_off``: in DSP the rear leg helps track the speed (eq. 6's term)."""
    return cfg.contact.enabled and cfg.contact.dsp_push_off


def terms(ctx: Context) -> Terms:
    """SSP: eq. 13 with (14)-(19) and the departures; DSP: eq. 20 with (14) (the rear foot is
    held)."""
    total = energy(ctx)
    for k in range(len(ctx.theta)):
        total = total + joint_ranges(ctx, k)
        if ctx.dsp:
            if push_off(ctx.cfg):
                total = total + stance.speed_tracking(ctx, k)
            continue
        f = foot(ctx, k)
        for term in step_terms(ctx.cfg):
            total = total + term(ctx, k, f)
    return total
