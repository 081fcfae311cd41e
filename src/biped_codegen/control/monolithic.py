"""The monolithic baseline: one NMPC over all five torques (``architecture = "monolithic"``).

Its cost is the three series NMPCs' costs summed (stance, swing, torso), each term as in its
own module.
"""

from __future__ import annotations

from biped_codegen.control import stance, swing, torso
from biped_codegen.control.nlp import Context, Terms

JOINTS = (0, 1, 2, 3, 4)


def terms(ctx: Context) -> Terms:
    """The monolithic NMPC's cost: stance + swing + torso terms."""
    return stance.terms(ctx) + swing.terms(ctx) + torso.terms(ctx)
