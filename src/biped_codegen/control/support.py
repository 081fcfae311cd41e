"""The pieces of eqs. 11, 12 and 19 shared by the NMPCs: support band, alpha and w2.

Written on CasADi types (they also accept floats and return DM/float-like values).
"""

from __future__ import annotations

import casadi as ca

from biped_codegen.control.config import ControllerConfig


def alpha(x_travelled, cfg: ControllerConfig):
    """Eq. 12: 1 - 2 / (1 + exp((x_d - x) / sigma)) = tanh((x_d - x) / (2 sigma))."""
    return ca.tanh((cfg.distance - x_travelled) / (2.0 * cfg.sigma))


def w2_swing(x_com_rel, cfg: ControllerConfig):
    """Eq. 19's weight for x_e > x_b (base-relative CoM x, m), with the denominator saturated
    at epsilon so the weight only grows as the CoM nears the front margin."""
    fl, eps = cfg.foot_length, cfg.epsilon
    den = ca.fmax(fl + eps - x_com_rel, eps)
    return cfg.eta * ca.exp((fl + eps) / den - 1.0)


def band(rear_rel, dsp: bool, cfg: ControllerConfig) -> tuple:
    """(lower, upper) support band for the CoM, base-relative (m). SSP: the stance foot,
    [x_b, x_b + FL]; DSP: from the rear ankle to the front foot's toe."""
    upper = cfg.foot_length - cfg.front_margin
    lower = rear_rel + cfg.dsp_back if dsp else cfg.ssp_back
    return lower, upper


def sigmoid(x):
    """1 / (1 + exp(-x)) written as (1 + tanh(x / 2)) / 2: no overflow in it or its
    derivative for large |x|."""
    return 0.5 * (1.0 + ca.tanh(0.5 * x))
