"""Contact a real ground can give, as soft constraints of every NMPC (issue 14).

The terms, per prediction step k, at the ground forces of the start of interval k under u_k
(and, with ``contact.interval_ends``, of its end under the same u_k):

* :func:`normal_force`: the base foot's Fy >= ``normal_margin`` (N);
* :func:`friction_cone`: |Fx| <= ``mu_plan`` Fy;
* :func:`cop_on_sole`: -(toe - m) Fy <= tau1 <= (heel - m) Fy, m = ``cop_margin``, tau1 =
  u1 + tau_hat_1 (the planned ankle torque plus the estimate's ankle share, N m), i.e. the
  CoP -tau1/Fy on [-heel + m, toe - m];
* with ``change_margin`` κ each force of these rows is taken at its worst within κ |its
  change from the last reading| (``force_reading``): the reading is exact, the nominal
  model's change from it is off by the robot not being the model, more the larger it is;
* :func:`rear_foot` (DSP): lam_y >= ``normal_margin`` and |lam_x| <= ``mu_plan`` lam_y; while
  the controller unloads the rear foot for lift-off (the ``unload`` flag) lam_y is pulled to
  ``unload_target`` instead (with a finite ``unload_rate``: down to it from the measured load
  at that rate over the horizon, so that the load is handed over rather than thrown off; the
  friction rows follow, |lam_x| <= mu lam_y, at the tighter scale ``unload_friction_scale``:
  the cone must hold as the load vanishes; with a finite ``unload_band`` the load also stays
  at least the ramp's target less the band, handed over at the ramp's rate rather than
  dropped at once). A negative ``unload_target`` is a pull: torques the ground cannot hold,
  so the foot leaves as they apply. The foot is then held or pulled, never left with a few
  newtons, where the model's error breaks the cone: a ramp's step whose load would be below
  ``normal_margin`` is the pull, the steps before it keep lam_y >= ``normal_margin``, and
  the cone rows are off at the pull's steps (a lifted foot carries no tangential force). The
  floor lam_y >= 0 stays at a pull's steps, beside lam_y <= unload_target: the plan lands
  between the two (dropping it was measured worse, docs/experiments.md, session 28).

The swing and torso NMPCs keep the base foot's rows too: their torques change its reaction.
The forces are the nominal model's (``base_reaction``: (Fx, Fy), Fy positive up; lam: the
force on the rear foot) with the estimate added to the torques, as in the prediction. With
``contact.force_feedback`` the feet's sensors correct them: each force and tau1 is the model's
plus the bias of the last reading (``force_bias``, held over the horizon), so the rows hold on
the forces the ground gives, not on the ones the nominal model predicts.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import casadi as ca

from biped_codegen.control.nlp import Context, Terms
from biped_codegen.params import P_GRAVITY, param_index

#: The five link masses in the parameter vector.
P_MASSES = slice(param_index("m1"), param_index("m5") + 1)


def _bias(ctx: Context) -> ca.MX | None:
    """The sensors' bias (NLP field ``force_bias``) with ``contact.force_feedback``, else
    None."""
    return ctx.data.get("force_bias") if ctx.cfg.contact.force_feedback else None


def _forces(ctx: Context, k: int) -> Iterator[tuple[ca.MX, ca.MX]]:
    """(base, rear) forces of interval k where they are checked: its start, and its end;
    with ``force_feedback`` each plus the sensors' bias (``force_bias``: the last reading
    minus the model's forces there, N)."""
    bias = _bias(ctx)
    ends = [ctx.forces[k]]
    if ctx.cfg.contact.interval_ends and ctx.forces_end:
        ends.append(ctx.forces_end[k])
    for base, rear in ends:
        if bias is None:
            yield base, rear
        else:
            yield base + bias[0:2], (rear + bias[2:4] if ctx.dsp else rear)


def _spread(ctx: Context, value: ca.MX, i: int) -> ca.MX | float:
    """``change_margin`` times how far ``value`` (a force of the rows, N) lies from entry i of
    the last reading (NLP field ``force_reading``, force_bias's order), smoothed near 0 over
    1 N; 0 with the setting off."""
    kappa = ctx.cfg.contact.change_margin
    if kappa <= 0 or "force_reading" not in ctx.data:
        return 0.0
    d = value - ctx.data["force_reading"][i]
    return kappa * ca.sqrt(d * d + 1.0)


def normal_force(ctx: Context, k: int) -> Terms:
    """The base foot's normal force at least ``normal_margin`` (soft, N); with a finite
    ``max_normal_factor`` the feet's total normal force at most that times the weight (no
    CoP budget bought by vertical acceleration)."""
    c, s = ctx.cfg.contact, ctx.cfg.soft.scale_force
    v = [(c.normal_margin + _spread(ctx, f[1], 1) - f[1]) / s for f, _ in _forces(ctx, k)]
    if math.isfinite(c.max_normal_factor):
        p = ctx.data["p"]
        weight = ca.sum1(p[P_MASSES]) * p[P_GRAVITY]
        rear = 1.0 if ctx.dsp else 0.0
        v += [(f[1] + rear * lam[1] - c.max_normal_factor * weight) / s
              for f, lam in _forces(ctx, k)]
    return Terms(v=v)


def friction_cone(ctx: Context, k: int) -> Terms:
    """|Fx| <= mu_plan Fy at the base foot (soft, N)."""
    c, s = ctx.cfg.contact, ctx.cfg.soft.scale_force
    v = []
    for f, _ in _forces(ctx, k):
        # the worst force within the change margin of each component
        fx, fy = _spread(ctx, f[0], 0), f[1] - _spread(ctx, f[1], 1)
        v += [(f[0] + fx - c.mu_plan * fy) / s, (-f[0] + fx - c.mu_plan * fy) / s]
    return Terms(v=v)


def ankle_torque(ctx: Context, k: int) -> ca.MX:
    """tau1 over interval k: the planned u1 plus the estimate's ankle share (N m); with
    ``force_feedback`` plus the sensors' bias (the last reading of tau1 minus the same sum
    under the torques held into it)."""
    tau1 = ctx.torques[0, k] + ctx.data["tau_hat"][0]
    bias = _bias(ctx)
    return tau1 if bias is None else tau1 + bias[4]


def cop_on_sole(ctx: Context, k: int) -> Terms:
    """-(toe - m) Fy <= tau1 <= (heel - m) Fy (soft, N m): the CoP m inside the sole."""
    c = ctx.cfg.contact
    tau1 = ankle_torque(ctx, k)
    heel, toe = ctx.heel - c.cop_margin, ctx.toe - c.cop_margin
    v = []
    for f, _ in _forces(ctx, k):
        fy = f[1] - _spread(ctx, f[1], 1)
        v += [(tau1 - heel * fy) / c.scale_torque, (-toe * fy - tau1) / c.scale_torque]
    return Terms(v=v)


def rear_foot(ctx: Context, k: int) -> Terms:
    """DSP: the rear foot's lam_y >= normal_margin and |lam_x| <= mu_plan lam_y (soft, N);
    while unloading (flag ``unload``) lam_y at most unload_target instead, both lowered by
    ``unload_offset`` (the load the ground carried beyond the model at refused lift-offs,
    ``contact.refusal_step``), which the cone rows then add to lam_y; with a ramp
    (``unload_rate``) and a finite ``unload_band``, also lam_y >= the ramp's target less the
    band; with a pull (unload_target < 0) held or pulled (the module's notes). Nothing in
    SSP."""
    if not ctx.dsp:
        return Terms()
    c = ctx.cfg.contact
    unload = ctx.data["unload"] if "unload" in ctx.data else 0.0
    lower = (1.0 - unload) * c.normal_margin
    s = (1.0 - unload) * ctx.cfg.soft.scale_force + unload * c.unload_scale
    # the cone must hold as the load vanishes: a tighter scale for the friction rows then
    sf = (1.0 - unload) * ctx.cfg.soft.scale_force + unload * c.unload_friction_scale
    # refused lift-offs: the ground carries `offset` more than the model says
    offset = unload * ctx.data["unload_offset"] if "unload_offset" in ctx.data else 0.0
    target = c.unload_target - offset
    ramped = math.isfinite(c.unload_rate) and "rear_load0" in ctx.data
    if ramped:  # ramped down from its load
        ramp = ctx.data["rear_load0"] - c.unload_rate * (k + 1) * ctx.dt
        if c.unload_target < 0:  # through zero: held at normal_margin or more, else pulled
            target = ca.if_else(ramp < c.normal_margin, target, ramp)
        else:
            target = ca.fmax(target, ramp)
    if c.unload_target < 0:
        # a pull lifts the foot as the torques apply: it carries no tangential force then.
        # Where the target is still a push the foot keeps its cone and normal_margin: it is
        # held or pulled, never left with a few newtons whose cone the model's error breaks
        held_rows = 1.0 - unload * (target <= 0)
        lower, cone = held_rows * c.normal_margin, held_rows
    else:
        cone = 1.0
    v = []
    for _, lam in _forces(ctx, k):
        held = lam[1] + offset
        # the change margin only while the load is held, not while it is handed over
        sx, sy = ((1.0 - unload) * _spread(ctx, lam[0], 2),
                  (1.0 - unload) * _spread(ctx, lam[1], 3))
        v += [(lower + sy - lam[1]) / s, unload * (lam[1] - target) / s,
              cone * (lam[0] + sx - c.mu_plan * (held - sy)) / sf,
              cone * (-lam[0] + sx - c.mu_plan * (held - sy)) / sf]
        if ramped and math.isfinite(c.unload_band):  # handed over at the ramp's rate
            v.append(unload * (target - c.unload_band - lam[1]) / s)
    return Terms(v=v)


PER_STEP = (normal_force, friction_cone, cop_on_sole, rear_foot)


def terms(ctx: Context) -> Terms:
    """The contact rows of one NMPC, each prediction step's terms in order (nothing when
    ``controller.contact.enabled`` is off)."""
    total = Terms()
    if not ctx.cfg.contact.enabled:
        return total
    for k in range(len(ctx.theta)):
        for term in PER_STEP:
            total = total + term(ctx, k)
    return total
