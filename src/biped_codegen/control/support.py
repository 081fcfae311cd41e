"""The pieces of eqs. 11, 12 and 19 shared by the NMPCs: support band, alpha and w2.

Written on CasADi types (they also accept floats and return DM/float-like values).
"""

from __future__ import annotations

import casadi as ca

from biped_codegen.control.config import Paper


def alpha(x_travelled, paper: Paper):
    """Eq. 12: 1 - 2 / (1 + exp((x_d - x) / sigma)) = tanh((x_d - x) / (2 sigma))."""
    return ca.tanh((paper.distance - x_travelled) / (2.0 * paper.sigma))


def w2_swing(x_com_rel, paper: Paper, toe: float):
    """Eq. 19's weight for x_e > x_b (base-relative CoM x, m), FL = ``toe`` (m), with the
    denominator saturated at epsilon so the weight only grows as the CoM nears the toe."""
    eps = paper.epsilon
    den = ca.fmax(toe + eps - x_com_rel, eps)
    return paper.eta * ca.exp((toe + eps) / den - 1.0)


def band(rear_rel, dsp: bool, toe: float) -> tuple:
    """(lower, upper) support band for the CoM, base-relative (m), Fig. 2 with the foot from
    the ankle to its toe (FL = ``toe``). SSP: [x_b, x_b + FL]; DSP: from the rear ankle to the
    front foot's toe."""
    return (rear_rel if dsp else 0.0), toe


def sigmoid(x):
    """1 / (1 + exp(-x)) written as (1 + tanh(x / 2)) / 2: no overflow in it or its
    derivative for large |x|."""
    return 0.5 * (1.0 + ca.tanh(0.5 * x))


def stop_stage(stage) -> tuple:
    """(last, landed) from the controller's stop stage (``contact.capture_stepping``, the NLP
    parameter ``stop_stage``): 1, 0 during the last step; 0, 1 once it has landed; 0, 0
    walking on."""
    landed = ca.fmax(stage - 1.0, 0.0)
    return ca.fmin(stage, 1.0) - landed, landed
