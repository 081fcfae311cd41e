"""Torso NMPC (eqs. 21-24): torque of joint 3 (stance hip)."""

from __future__ import annotations

import math

from biped_codegen.control import nlp
from biped_codegen.control.nlp import Context, Terms, soft_range
from biped_codegen.control.support import band

JOINTS = (2,)


def torso_regulation(th, dth, cfg) -> list:
    """Departure: residuals sqrt(w) theta3 and sqrt(w) dtheta3 that keep the torso near
    upright inside the band (empty when both weights are 0, the paper)."""
    r = []
    if cfg.w_torso_angle > 0:
        r.append(math.sqrt(cfg.w_torso_angle) * th[2])
    if cfg.w_torso_rate > 0:
        r.append(math.sqrt(cfg.w_torso_rate) * dth[2])
    return r


def terms(ctx: Context) -> Terms:
    """Torque energy with the torso band (22) and the support band (24)."""
    cfg = ctx.cfg
    r = [math.sqrt(cfg.w_torso_energy) * ctx.energy_u(JOINTS)]
    v = []
    lo, hi = band(ctx.data["rear_rel"], ctx.dsp, cfg)
    for th, dth, y in zip(ctx.theta, ctx.dtheta, ctx.y, strict=True):
        r += torso_regulation(th, dth, cfg)
        v += soft_range(th[2], cfg.limits.torso, cfg.scale_torso)
        v += soft_range(y[nlp.Y_COM_X], (lo, hi), cfg.scale_com)
    return Terms(r, 0.0, v)
