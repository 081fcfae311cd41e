"""The inner loop's torques made contact-consistent: a small QP at every sensor sample
(``controller.contact.inner_projection``, issue 14; off by default).

At a measured state the nominal model's ground forces are affine in the joint torques (eq. 1
and eq. 3 are linear in them), so the contact rows of :mod:`biped_codegen.control.contact`
become linear inequalities in u. The QP returns the torques nearest to the inner loop's
(the torque change plus the changes of the base foot's force and of the torso's angular
acceleration it causes, in the least-squares sense: N m, N and rad/s^2, :data:`FORCE_WEIGHT`,
:data:`TORSO_WEIGHT`) that keep, under u + the estimate,

* the base foot's Fy >= ``normal_margin`` and |Fx| <= ``mu_plan`` Fy;
* the CoP ``cop_margin`` inside the sole: -(toe - m) Fy <= tau1 <= (heel - m) Fy;
* in DSP the rear foot's lam_y >= ``normal_margin`` (not while it is unloaded for lift-off)
  and |lam_x| <= ``mu_plan`` lam_y (not for torques that pull it while unloading with
  ``unload_target`` < 0; with ``inner_rear_hold`` only at a control step, where the
  lift-off request follows: between control steps the foot leaves only once the ground's
  load reaches zero, and a pull by the model within its error leaves it loaded);

within the actuator limits, at the measured state and at the end of the hold until the next
sensor sample (the state there by one Taylor step of the nominal model): the forces change
within a hold, and a row that holds only at its start is broken before the next sample can
act. The rows are soft with an exact (linear) penalty on slack variables, so the QP always
has a solution and the rows hold exactly wherever they can; where no torque satisfies them
all (the robot has already passed what its feet can hold) it returns the least violation.
The NMPCs' soft rows plan within the ground over the horizon; this enforces it at every
sample, where the 20 ms hold of the plan and the estimate's change would otherwise leave it.
With ``contact.force_feedback`` the forces and tau1 of every row are the model's plus the
bias the feet's sensors give (the last reading minus the model's forces under the torques held
into it): the rows hold on the forces the ground gives, to first order in the torque change.
Solved by CasADi's qpOASES interface: a dense QP of 5 torques and at most 16 slacks.
"""

from __future__ import annotations

import contextlib
import io

import casadi as ca
import numpy as np

from biped_codegen.compiled import CompiledModel
from biped_codegen.control.config import Contact

#: Cost per unit of slack (N, or N m for the CoP rows), linear: an exact penalty, so that the
#: rows hold exactly wherever they can (their multipliers, N m per N, stay far below it), and
#: a small quadratic term that keeps the QP strictly convex.
SLACK_WEIGHT = 1e4
SLACK_CURVATURE = 1e-6
#: Cost of a change of the base foot's force (N) against a torque change of 1 N m: the
#: projection moves the CoP with the ankle and the hip rather than buying ankle budget with a
#: vertical push (a larger Fy allows a larger ankle torque, and the knee could give it).
FORCE_WEIGHT = 1.0
#: Cost of a change of the torso's angular acceleration (rad/s^2) against a torque change of
#: 1 N m: the torques the projection moves are mostly the stance leg's, whose reaction would
#: otherwise tip the torso. Both weights were chosen over 100 configurations of the strict
#: nominal (docs/experiments.md, session 8); the evidence for them is weak.
TORSO_WEIGHT = 1000.0
#: The torque step (N m) over which the affine maps of the forces are read.
PROBE_NM = 1.0
#: Number of rows: base foot (normal, two friction, two CoP), rear foot (normal, two friction).
N_BASE, N_REAR = 5, 3


def phase_dynamics(model: CompiledModel, p: np.ndarray, theta: np.ndarray,
                   dtheta: np.ndarray, q: np.ndarray, dsp: bool
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """(theta'' (5,), rad/s^2; the rear foot's (lam_x, lam_y), N, in DSP, else None) under
    the joint torques q (N m) by the nominal model of the phase (DSP: the rear foot held)."""
    if dsp:
        acc, lam = model.dsp_dynamics(theta, dtheta, q, p)
        lam = np.asarray(lam, dtype=float).ravel()
    else:
        acc, lam = model.forward_dynamics(theta, dtheta, q, p), None
    return np.asarray(acc, dtype=float).ravel(), lam


def dynamics_and_forces(model: CompiledModel, p: np.ndarray, theta: np.ndarray,
                        dtheta: np.ndarray, q: np.ndarray, dsp: bool
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(theta'' (5,), rad/s^2; forces, N) under the joint torques q (N m) by the nominal
    model of the phase: the base foot's (Fx, Fy), and in DSP the rear foot's (lam_x, lam_y)
    after them."""
    acc, lam = phase_dynamics(model, p, theta, dtheta, q, dsp)
    f = np.asarray(model.base_reaction(theta, dtheta, acc, p, lam), dtype=float).ravel()
    return acc, (np.concatenate((f, lam)) if dsp else f)


class ContactProjection:
    """``project(theta, dtheta, u, tau_j, dsp, unloading, hold_s) -> (u, changed)`` (N m)."""

    def __init__(self, model: CompiledModel, p: np.ndarray, foot: tuple[float, float],
                 contact: Contact, limits: tuple[float, float]) -> None:
        self.model, self.p = model, p
        self.heel, self.toe = foot
        self.c = contact
        self.lo, self.hi = limits
        self.failures = 0  # QPs that did not solve
        #: while unloading: how much more than the model the rear foot carries (N), the
        #: controller's estimate from refused lift-offs (contact.refusal_step)
        self.rear_offset = 0.0
        self._qp = {(dsp, hold): self._build((N_BASE + (N_REAR if dsp else 0))
                                             * (2 if hold else 1))
                    for dsp in (False, True) for hold in (False, True)}

    @staticmethod
    def _build(m: int) -> ca.Function:
        n = 5 + m
        h = ca.Sparsity.dense(n, n)
        a = ca.Sparsity.dense(m, n)
        with contextlib.redirect_stdout(io.StringIO()):  # qpOASES' banner at every build
            return ca.conic("contact_projection", "qpoases", {"h": h, "a": a},
                            {"printLevel": "none", "error_on_fail": False})

    def forces(self, theta: np.ndarray, dtheta: np.ndarray, q: np.ndarray,
               dsp: bool) -> np.ndarray:
        """(Fx, Fy) of the base foot and, in DSP, (lam_x, lam_y) of the rear foot (N) under
        the joint torques q (N m), by the nominal model."""
        return dynamics_and_forces(self.model, self.p, theta, dtheta, q, dsp)[1]

    def rows(self, f: np.ndarray, tau1: float, dsp: bool, unloading: bool,
             bias: np.ndarray | None = None, rear_cone: bool = True) -> np.ndarray:
        """The contact rows g <= 0 at forces f and total ankle torque tau1 (N, N m), each
        plus ``bias`` (base Fx, Fy, rear lam_x, lam_y, tau1: the sensors' correction of the
        model, contact.force_feedback) when given; without ``rear_cone`` the rear foot's
        friction rows are off (-inf: a foot the torques lift carries no tangential force)."""
        if bias is not None:
            f = f + (bias[:4] if dsp else bias[:2])
            tau1 = tau1 + bias[4]
        c = self.c
        mu, nm, m = c.mu_plan, c.normal_margin, c.cop_margin
        fx, fy = f[0], f[1]
        g = [nm - fy, fx - mu * fy, -fx - mu * fy,
             tau1 - (self.heel - m) * fy, -(self.toe - m) * fy - tau1]
        if dsp:
            lx, ly = f[2], f[3]
            held = ly + (self.rear_offset if unloading else 0.0)
            off = -np.inf
            g += [off if unloading else nm - ly,  # no lower bound while unloaded
                  lx - mu * held if rear_cone else off, -lx - mu * held if rear_cone else off]
        return np.asarray(g, dtype=float)

    def all_rows(self, theta: np.ndarray, dtheta: np.ndarray, q: np.ndarray, dsp: bool,
                 unloading: bool, hold_s: float, bias: np.ndarray | None = None,
                 rear_cone: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
        """(the rows at the state and at the end of the hold, the base foot's (Fx, Fy) and
        the torso's theta3'' (rad/s^2) at the state) under the joint torques q held for
        ``hold_s`` seconds (the state at its end by one Taylor step of the nominal model);
        the forces corrected by ``bias`` (see :meth:`rows`)."""
        acc, f = dynamics_and_forces(self.model, self.p, theta, dtheta, q, dsp)
        g = [self.rows(f, q[0], dsp, unloading, bias, rear_cone)]
        if hold_s > 0.0:
            th1 = theta + hold_s * dtheta + 0.5 * hold_s ** 2 * acc
            g.append(self.rows(self.forces(th1, dtheta + hold_s * acc, q, dsp), q[0], dsp,
                               unloading, bias, rear_cone))
        return np.concatenate(g), f[:2], float(acc[2])

    def pulled(self, theta: np.ndarray, dtheta: np.ndarray, q: np.ndarray,
               bias: np.ndarray | None = None) -> bool:
        """DSP, ``unload_target`` < 0: do the joint torques q (N m) pull the rear foot (its
        lam_y, plus the sensors' ``bias`` and the refusals' offset, <= 0 N)? The ground
        cannot hold a pull: the foot leaves as they apply, with no tangential force."""
        if self.c.unload_target >= 0.0:
            return False
        ly = self.forces(theta, dtheta, q, True)[3] + (0.0 if bias is None else bias[3])
        return bool(ly + self.rear_offset <= 0.0)

    def project(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray,
                tau_j: np.ndarray, dsp: bool, unloading: bool = False, hold_s: float = 0.0,
                bias: np.ndarray | None = None, may_lift: bool = True
                ) -> tuple[np.ndarray, bool]:
        """The torques nearest to ``u`` whose forces under u + ``tau_j`` (the estimate, joint
        torques) keep the contact rows, at the state and, with ``hold_s`` > 0, at the end of
        the hold until the next sample (s); with ``bias`` (5,) the forces and tau1 are the
        model's plus it (the feet's sensors, contact.force_feedback); without ``may_lift``
        (between control steps, where no lift-off is asked) a pulled rear foot keeps its
        cone; (u, whether it changed)."""
        theta = np.asarray(theta, dtype=float)
        dtheta = np.asarray(dtheta, dtype=float)
        u = np.clip(np.asarray(u, dtype=float), self.lo, self.hi)
        q0 = u + tau_j
        rear_cone = not (dsp and unloading and may_lift
                         and self.pulled(theta, dtheta, q0, bias))
        g0, f0, a0 = self.all_rows(theta, dtheta, q0, dsp, unloading, hold_s, bias, rear_cone)
        live = np.isfinite(g0)  # a row switched off (the unloaded rear foot) is -inf
        if np.all(g0[live] <= 0.0):
            return u, False
        # g(delta) = g0 + G delta: affine at the state (forces and tau1 are linear in the
        # torques), and to first order at the end of the hold
        G = np.zeros((g0.size, 5))
        F = np.empty((2, 5))  # d(Fx, Fy)/du of the base foot, N per N m
        a3 = np.empty(5)  # d(theta3'')/du, rad/s^2 per N m
        for i in range(5):
            dq = np.zeros(5)
            dq[i] = PROBE_NM
            g, f, a = self.all_rows(theta, dtheta, q0 + dq, dsp, unloading, hold_s, bias,
                                    rear_cone)
            G[live, i] = (g[live] - g0[live]) / PROBE_NM
            F[:, i] = (f - f0) / PROBE_NM
            a3[i] = (a - a0) / PROBE_NM
        g0 = np.where(live, g0, -1.0)
        m = g0.size
        H = np.diag(np.concatenate((np.ones(5), np.full(m, SLACK_CURVATURE))))
        H[:5, :5] += FORCE_WEIGHT * F.T @ F + TORSO_WEIGHT * np.outer(a3, a3)
        grad = np.concatenate((np.zeros(5), np.full(m, SLACK_WEIGHT)))
        A = np.hstack((G, -np.eye(m)))
        lbx = np.concatenate((self.lo - u, np.zeros(m)))
        ubx = np.concatenate((self.hi - u, np.full(m, np.inf)))
        qp = self._qp[(dsp, hold_s > 0.0)]
        sol = qp(h=H, g=grad, a=A, lba=np.full(m, -np.inf), uba=-g0, lbx=lbx, ubx=ubx)
        delta = np.asarray(sol["x"], dtype=float).ravel()[:5]
        if not (qp.stats().get("success", False) and np.all(np.isfinite(delta))):
            self.failures += 1  # counted (the controller's stats), the torques left as given
            return u, False
        return np.clip(u + delta, self.lo, self.hi), bool(np.any(np.abs(delta) > 1e-9))
