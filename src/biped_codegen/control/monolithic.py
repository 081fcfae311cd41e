"""The monolithic baseline: one NMPC over all five torques (``architecture = "monolithic"``).

Its cost is built from the three series NMPCs' terms (stance, swing, torso), each as in its
own module, with two changes that a joint-all problem needs:

* **Each soft constraint once.** The support band (eqs. 11 / 24) is in both the stance and
  the torso NMPC; summed, it was penalised twice. In one problem a constraint on the state is
  one constraint, whichever torques serve it.
* **The rear leg's torques in DSP are eq. 20's (near zero).** In the series the swing NMPC
  decides them in DSP with eq. 20 (torque energy and the joint ranges only), so they stay at
  about 0 and the stance NMPC plans with them there. Summed, the stance NMPC's speed term
  (eq. 6, w2 = 500 per (m/s)^2 against 1e-4 per (N m)^2 of energy) drives the rear leg too:
  with both feet held in the prediction, rear-leg torques push the robot and set the internal
  force between the feet for free. The torques of the interval in which the controller asks
  for lift-off are planned in DSP and held after it, on a free leg: in the summed cost the
  rear knee held -47 ... -162 N m, the lifted foot was driven 3 mm into the ground within
  10 ms, touched down again (six times), and the run fell at 0.214 s with the foot 2 cm deep
  (0 steps, 11 solves, all in DSP). :data:`REAR_DSP_WEIGHT` keeps them near eq. 20's choice.

The swing settings of the series apply here as there (``swing.step_terms``,
``swing.push_off``): with ``contact.capture_stepping`` the SSP terms are the capture terms,
and with ``contact.dsp_push_off`` the rear leg is not held in DSP, since eq. 6's speed term,
which the series' swing NMPC then adds for it, is in this problem once already.

What this does not fix (measured, docs in the commit's note): in SSP the terms of one NMPC
also pull on the other NMPCs' joints. The first step lands at 0.29-0.30 m (the series: 0.18 m)
with the CoM 0.15 m behind the new stance ankle, and the walk that follows is sensitive to
small changes of any weight.
"""

from __future__ import annotations

import math

from biped_codegen.control import nlp, stance, swing, torso
from biped_codegen.control.nlp import Context, Terms

JOINTS = (0, 1, 2, 3, 4)

#: The rear leg's joints in DSP (swing hip, swing knee): the swing NMPC's joints.
REAR_JOINTS = swing.JOINTS

#: Weight of the rear leg's torques in DSP, per (N m)^2: 10 N m there costs as much as a CoM
#: speed error of 0.45 m/s in eq. 6 (sqrt(100 / 500)), so the speed term no longer drives the
#: rear leg, and the torques stay about 0.1 N m (eq. 20's choice in the series is ~0).
REAR_DSP_WEIGHT = 1.0

#: The stance NMPC's per-step terms in the joint-all problem (all of them).
STANCE_PER_STEP = stance.PER_STEP
#: The torso NMPC's per-step terms, without the support band the stance terms already hold.
TORSO_PER_STEP = tuple(t for t in torso.PER_STEP if t is not stance.support_band)


def rear_leg_dsp(ctx: Context) -> Terms:
    """DSP: sqrt(REAR_DSP_WEIGHT) times the rear leg's torques over the horizon (none in
    SSP). Eq. 20 gives them nothing to do; this keeps the other terms from using them."""
    if not ctx.dsp or swing.push_off(ctx.cfg):
        return Terms()
    return Terms([math.sqrt(REAR_DSP_WEIGHT) * ctx.u(REAR_JOINTS)])


def terms(ctx: Context) -> Terms:
    """The monolithic NMPC's cost: the three energies, then each prediction step's stance,
    torso and swing terms (each constraint once), and the rear leg held in DSP."""
    total = stance.energy(ctx) + swing.energy(ctx) + torso.energy(ctx)
    total = nlp.per_step(ctx, total, STANCE_PER_STEP + TORSO_PER_STEP)
    for k in range(len(ctx.theta)):
        total = total + swing.joint_ranges(ctx, k)
        if not ctx.dsp:
            f = swing.foot(ctx, k)
            for term in swing.step_terms(ctx.cfg):
                total = total + term(ctx, k, f)
    return total + rear_leg_dsp(ctx)
