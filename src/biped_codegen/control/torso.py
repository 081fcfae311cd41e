"""Torso NMPC (eqs. 21-24): torque of joint 3 (stance hip)."""

from __future__ import annotations

import math

from biped_codegen.control import nlp
from biped_codegen.control.nlp import Context, Terms, soft_range
from biped_codegen.control.support import band

JOINTS = (2,)


def terms(ctx: Context) -> Terms:
    """Torque energy with the torso band (22) and the support band (24)."""
    cfg = ctx.cfg
    r = [math.sqrt(cfg.w_torso_energy) * ctx.energy_u(JOINTS)]
    v = []
    lo, hi = band(ctx.data["rear_rel"], ctx.dsp, cfg)
    for th, y in zip(ctx.theta, ctx.y, strict=True):
        v += soft_range(th[2], cfg.limits.torso, cfg.scale_torso)
        v += soft_range(y[nlp.Y_COM_X], (lo, hi), cfg.scale_com)
    return Terms(r, 0.0, v)
