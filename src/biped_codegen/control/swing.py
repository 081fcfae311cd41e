"""Swing-leg NMPC (eqs. 13-20): torques of joints 4-5 (swing hip, swing knee).

Smoothing (documented in README): the switch of eq. 19 on x_e > x_b is a sigmoid of width
``gate_width``, sgn(x_e - x_b) of eq. 18 a tanh of the same width; eq. 19's denominator is
saturated at epsilon so the weight only grows. Departure (option ``lift_reward``): a reward
-lift_reward * y_e while the foot is behind the stance foot, where the paper's cost is zero
and gives no reason to lift the foot. Options off by default (README, "Departures"):
``eq18_past_step`` (what eq. 18 asks past x_e = L), ``capture_overshoot_weight`` (an upper
bound on the step from the capture point).
"""

from __future__ import annotations

import math

import casadi as ca

from biped_codegen.control import nlp
from biped_codegen.control.nlp import Context, Terms, joint_angles_mx, soft_range
from biped_codegen.control.support import alpha, sigmoid, w2_swing

JOINTS = (3, 4)


def terms(ctx: Context) -> Terms:
    """SSP: eq. 13 with (14)-(18); DSP: eq. 20 with (14) (the rear foot is held)."""
    cfg = ctx.cfg
    lim = cfg.limits
    h_m = lim.swing_height[1]
    gw = cfg.gate_width
    L = ctx.data["step_length"]
    r = [math.sqrt(cfg.w_swing_energy) * ctx.energy_u(JOINTS)]
    c = 0
    v = []
    for th, y in zip(ctx.theta, ctx.y, strict=True):
        q = joint_angles_mx(th)
        v += soft_range(q[3], lim.q4, cfg.scale_angle)  # (14)
        v += soft_range(q[4], lim.q5, cfg.scale_angle)
        if ctx.dsp:
            continue
        xe, ye = y[nlp.Y_TIP_X], y[nlp.Y_TIP_Y]
        dxe, dye = y[nlp.Y_DTIP_X], y[nlp.Y_DTIP_Y]
        dx = y[nlp.Y_DCOM_X]
        if math.isfinite(cfg.swing_speed_cap):  # the CoM speed eqs. 17-18 scale with
            dx = ca.fmin(dx, cfg.swing_speed_cap)
        ahead = sigmoid(xe / gw)
        c += ahead * w2_swing(y[nlp.Y_COM_X], cfg) * ye  # (13), (19)
        # behind: lift while walking, put the foot down when stopping (alpha -> 0)
        a = alpha(y[nlp.Y_COM_X] + ctx.data["s_offset"], cfg)
        stopping = ca.fmin(ca.fmax(1.0 - 2.0 * a, 0.0), 1.0)  # 0 while alpha >= 1/2, 1 at 0
        c += (1.0 - ahead) * ye * (-cfg.lift_reward * ca.fmax(2.0 * a - 1.0, 0.0)
                                   + cfg.set_down_weight * stopping)
        x_land = cfg.past_step_fraction * L
        omega = ca.sqrt(ctx.data["p"][20] / ca.fmax(y[nlp.Y_COM_Y], 0.1))
        x_cap = y[nlp.Y_COM_X] + y[nlp.Y_DCOM_X] / omega
        if cfg.capture_point_landing:
            x_land = ca.fmax(x_land, x_cap)
        c += cfg.past_step_weight * sigmoid((xe - x_land) / gw) * ye
        if cfg.capture_overshoot_weight > 0:
            c += (cfg.capture_overshoot_weight
                  * sigmoid((xe - x_cap - cfg.capture_overshoot_margin) / gw) * ye)
        # plan below the ground where the foot is to land: ahead of the stance foot, and
        # behind it once stopping (alpha < 1/2), or it hovers over the ground it cannot see
        behind_depth = stopping if cfg.land_when_stopping else 0.0
        floor = lim.swing_height[0] - cfg.landing_depth * ca.fmax(ahead, behind_depth)
        v += soft_range(ye, (floor, lim.swing_height[1]), cfg.scale_height)  # (16)
        s = ca.sin(math.pi / 2 * ye / h_m)
        v.append((cfg.beta_min * dx * s - dxe) / cfg.scale_speed)  # (17)
        v.append((dxe - cfg.beta_max * dx * s) / cfg.scale_speed)
        # (18); behind the stance foot it makes the foot rise, so it is dropped there once
        # stopping (with set_down_weight, the rear foot is put down)
        sin18 = ca.sin(math.pi * xe / L)
        if cfg.eq18_past_step == "hold":  # past L: sin(pi) = 0, the foot may not rise
            sin18 = ca.sin(math.pi * ca.fmin(xe, L) / L)
        elif cfg.eq18_past_step == "descend":  # past L: the descent bound mirrored
            sin18 = ca.if_else(xe > L, -sin18, sin18)
        keep18 = 1.0 - stopping * (1.0 - ahead) if cfg.set_down_weight > 0 else 1.0
        v.append(keep18 * (
            cfg.delta * dx * sin18 * ca.sin(math.pi * ye / h_m)
            + ca.tanh(xe / gw) * dye) / cfg.scale_speed
        )
    return Terms(r, c, v)
