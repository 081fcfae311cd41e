"""Stance-leg NMPC (eqs. 6-11): torques of joints 1-2 (ankle, stance knee)."""

from __future__ import annotations

import math

from biped_codegen.control import nlp
from biped_codegen.control.nlp import Context, Terms, joint_angles_mx, soft_range
from biped_codegen.control.support import alpha, band

JOINTS = (0, 1)


def terms(ctx: Context) -> Terms:
    """Torque energy, CoM speed toward alpha * v_d, and the soft constraints (7)-(11)."""
    cfg = ctx.cfg
    lim = cfg.limits
    r = [math.sqrt(cfg.w_stance_energy) * ctx.energy_u(JOINTS)]
    v = []
    lo, hi = band(ctx.data["rear_rel"], ctx.dsp, cfg)
    for th, y, (f_base, _) in zip(ctx.theta, ctx.y, ctx.forces, strict=True):
        travelled = y[nlp.Y_COM_X] + ctx.data["s_offset"]
        r.append(math.sqrt(cfg.w_stance_speed)
                 * (y[nlp.Y_DCOM_X] - alpha(travelled, cfg) * cfg.speed))
        q = joint_angles_mx(th)
        v += soft_range(q[0], lim.q1, cfg.scale_angle)  # (7)
        v += soft_range(q[1], lim.q2, cfg.scale_angle)
        v.append(-y[nlp.Y_DCOM_X] / cfg.scale_speed)  # (8) moving forward
        v += soft_range(y[nlp.Y_HIP_Y], cfg.hip_band or lim.hip_height, cfg.scale_height)  # (9)
        v += soft_range(y[nlp.Y_COM_X], (lo, hi), cfg.scale_com)  # (11)
        if math.isfinite(cfg.min_normal_force):  # departure: a unilateral base foot
            v.append((cfg.min_normal_force - f_base[1]) / cfg.scale_force)
    return Terms(r, 0.0, v)
