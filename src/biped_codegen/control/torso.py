"""Torso NMPC (eqs. 21-24): torque of joint 3 (stance hip).

Its cost is a sum of named terms: :func:`energy` (eq. 21), :func:`torso_band` (22),
:func:`support_band` (24, shared with the stance NMPC), and the departure
:func:`torso_regulation`. Eq. 23 (torque limits) is the solver's bounds.
"""

from __future__ import annotations

import math

from biped_codegen.control import nlp, stance
from biped_codegen.control.nlp import Context, Terms, soft_range

JOINTS = (2,)


def energy(ctx: Context) -> Terms:
    """Eq. 21: the weighted squared torque of joint 3 over the horizon."""
    return Terms([math.sqrt(ctx.cfg.weights.w_torso_energy) * ctx.energy_u(JOINTS)])


def torso_regulation(ctx: Context, k: int) -> Terms:
    """Departure: residuals sqrt(w) theta3 and sqrt(w) dtheta3 that keep the torso near upright
    inside its band (none when both weights are 0, the paper)."""
    dep = ctx.cfg.departures
    r = []
    if dep.w_torso_angle > 0:
        r.append(math.sqrt(dep.w_torso_angle) * ctx.theta[k][2])
    if dep.w_torso_rate > 0:
        r.append(math.sqrt(dep.w_torso_rate) * ctx.dtheta[k][2])
    return Terms(r)


def torso_band(ctx: Context, k: int) -> Terms:
    """Eq. 22: alpha_min <= theta3 <= alpha_max (Table 2's +-3 deg, soft)."""
    cfg = ctx.cfg
    return Terms(v=soft_range(ctx.theta[k][2], cfg.paper.limits.torso, cfg.soft.scale_torso))


PER_STEP = (torso_regulation, torso_band, stance.support_band)


def terms(ctx: Context) -> Terms:
    """The torso NMPC's cost: energy, then each prediction step's terms."""
    return nlp.per_step(ctx, energy(ctx), PER_STEP)
