"""Stance-leg NMPC (eqs. 6-11): torques of joints 1-2 (ankle, stance knee).

Its cost is a sum of named terms, one per equation: :func:`energy` and :func:`speed_tracking`
(eq. 6), :func:`joint_ranges` (7), :func:`moving_forward` (8), :func:`hip_height` (9),
:func:`support_band` (11), and the departure :func:`min_normal_force`. Eq. 10 (torque limits)
is the solver's bounds.
"""

from __future__ import annotations

import math

import casadi as ca

from biped_codegen.control import nlp
from biped_codegen.control.nlp import Context, Terms, joint_angles_mx, soft_range
from biped_codegen.control.support import alpha, band, stop_stage
from biped_codegen.params import P_GRAVITY

JOINTS = (0, 1)


def energy(ctx: Context) -> Terms:
    """Eq. 6, first sum: w1^St times the squared torques of joints 1-2 over the horizon."""
    return Terms([math.sqrt(ctx.cfg.weights.w_stance_energy) * ctx.energy_u(JOINTS)])


def speed_target(ctx: Context, k: int):
    """Eq. 6's target alpha v_d at prediction step k (alpha: eq. 12), m/s; departures, with
    the contact rows on:

    * ``contact.speed_reachable``: reached from the measured CoM speed v0 only as fast as the
      sole allows the linear inverted pendulum, v0 + clip(alpha v_d - v0, a_lo t_k, a_hi
      t_k), t_k = (k + 1) dt, with a = omega^2 (x_CoM - x_CoP) over the CoP's range: the
      base sole (heel - m .. toe - m from the ankle), back to the rear ankle in DSP;
      omega^2 = g / y_CoM, all at the measured state;
    * ``contact.speed_accel_max`` A: the same with the rates also within [-A, A];
    * ``contact.capture_stepping``: 0 once the last step has landed (the controller's stop
      stage 2): the CoM is braked to rest over the new foot; with ``contact.rest_pull``
      -rest_pull (x_CoM - rest_x) then, and with ``contact.rest_accel_max`` A is that then.
    """
    cfg, y = ctx.cfg, ctx.y[k]
    c = cfg.contact
    travelled = y[nlp.Y_COM_X] + ctx.data["s_offset"]
    target = alpha(travelled, cfg.paper) * cfg.paper.speed
    landed = None  # 1 once the last step has landed (contact.capture_stepping), else 0
    if c.enabled and c.capture_stepping:  # once the last step has landed: brake to rest
        landed = stop_stage(ctx.data["stop_stage"])[1]
        target = target * (1.0 - landed)
        if c.rest_pull > 0:  # and then toward the rest point
            target = target - landed * c.rest_pull * (y[nlp.Y_COM_X] - c.rest_x)
    A = c.speed_accel_max
    finite = math.isfinite(A)
    if not c.enabled or (not c.speed_reachable and not finite):
        return target
    if landed is not None and c.rest_accel_max > 0 and finite:
        A = A + landed * (c.rest_accel_max - A)
    y0, t = ctx.y0, (k + 1) * ctx.dt
    v0 = y0[nlp.Y_DCOM_X]
    lo, hi = -A, A
    if c.speed_reachable:
        x0 = y0[nlp.Y_COM_X]
        w2 = ctx.data["p"][P_GRAVITY] / ca.fmax(y0[nlp.Y_COM_Y], 0.1)
        back = ctx.data["rear_rel"] if ctx.dsp else -(ctx.heel - c.cop_margin)
        a_lo, a_hi = w2 * (x0 - (ctx.toe - c.cop_margin)), w2 * (x0 - back)
        if finite:
            a_hi = ca.fmax(ca.fmin(a_hi, A), a_lo)
            a_lo = ca.fmin(ca.fmax(a_lo, -A), a_hi)
        lo, hi = a_lo, a_hi
    return v0 + ca.fmin(ca.fmax(target - v0, lo * t), hi * t)


def speed_tracking(ctx: Context, k: int) -> Terms:
    """Eq. 6, second sum: w2^St (xdot_CoM - alpha v_d)^2 at prediction step k (alpha: eq. 12;
    the target: :func:`speed_target`)."""
    y = ctx.y[k]
    return Terms([math.sqrt(ctx.cfg.weights.w_stance_speed)
                  * (y[nlp.Y_DCOM_X] - speed_target(ctx, k))])


def joint_ranges(ctx: Context, k: int) -> Terms:
    """Eq. 7: q1, q2 within Table 2's ranges (soft, rad)."""
    lim, scale = ctx.cfg.paper.limits, ctx.cfg.soft.scale_angle
    q = joint_angles_mx(ctx.theta[k])
    return Terms(v=soft_range(q[0], lim.q1, scale) + soft_range(q[1], lim.q2, scale))


def moving_forward(ctx: Context, k: int) -> Terms:
    """Eq. 8: xdot_CoM >= 0 (soft); off once the last step has landed with
    ``contact.rest_pull`` (the CoM then may go back to its rest point)."""
    v = -ctx.y[k][nlp.Y_DCOM_X] / ctx.cfg.soft.scale_speed
    c = ctx.cfg.contact
    if c.enabled and c.capture_stepping and c.rest_pull > 0:
        v = v * (1.0 - stop_stage(ctx.data["stop_stage"])[1])
    return Terms(v=[v])


def hip_height(ctx: Context, k: int) -> Terms:
    """Eq. 9: the hip height within the band (departure ``hip_band``; None: Table 2's)."""
    cfg = ctx.cfg
    bounds = cfg.departures.hip_band or cfg.paper.limits.hip_height
    return Terms(v=soft_range(ctx.y[k][nlp.Y_HIP_Y], bounds, cfg.soft.scale_height))


def support_band(ctx: Context, k: int) -> Terms:
    """Eqs. 11 / 24: the CoM over the support band of the phase (Fig. 2, soft, m)."""
    lo, hi = band(ctx.data["rear_rel"], ctx.dsp, ctx.toe)
    return Terms(v=soft_range(ctx.y[k][nlp.Y_COM_X], (lo, hi), ctx.cfg.soft.scale_com))


def min_normal_force(ctx: Context, k: int) -> Terms:
    """Departure: the base foot's vertical reaction at least ``min_normal_force`` (N), soft;
    nothing when it is -inf (the paper)."""
    cfg = ctx.cfg
    if not math.isfinite(cfg.departures.min_normal_force):
        return Terms()
    f_base = ctx.forces[k][0]
    return Terms(v=[(cfg.departures.min_normal_force - f_base[1]) / cfg.soft.scale_force])


PER_STEP = (speed_tracking, joint_ranges, moving_forward, hip_height, support_band,
            min_normal_force)


def terms(ctx: Context) -> Terms:
    """The stance NMPC's cost: energy, then each prediction step's terms."""
    return nlp.per_step(ctx, energy(ctx), PER_STEP)
