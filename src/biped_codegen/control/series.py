"""The controller: three NMPCs in series (stance -> swing -> torso), or one monolithic NMPC.

Every control interval each NMPC solves for its joints with the others' torques fixed at
their latest values (this interval's solutions of the NMPCs before it, the previous plan
shifted by one interval for the rest). The controller follows the legs' relabelling from the
measurement (``steps`` grows at each touchdown) and decides when DSP ends.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from biped_codegen.compiled import CompiledModel, load_model
from biped_codegen.control import monolithic, stance, swing, torso
from biped_codegen.control.config import ConfigError, ControllerConfig
from biped_codegen.control.filter import MeasurementFilter
from biped_codegen.control.nlp import Layout, Problem
from biped_codegen.control.projection import ContactProjection, dynamics_and_forces, phase_dynamics
from biped_codegen.control.solvers import make_solver
from biped_codegen.control.support import alpha
from biped_codegen.joints import R, joint_torque
from biped_codegen.params import CONTROL_DT, P_GRAVITY, Params, default_params
from biped_codegen.relabel import relabel, relabel_held
from biped_codegen.types import Measurement, Phase, Samples

#: Steps are at least this long for L of eq. 18 (m): a foot set down in place is no step.
MIN_STEP_LENGTH = 0.05


def _cone_least_squares(b: np.ndarray, a: np.ndarray, mu: float, margin: float) -> np.ndarray:
    """lam (2,) minimising |a - b lam|^2 over the cone |lam_x| <= mu lam_y, lam_y >= margin:
    the free minimiser if it is inside, else the best point on the cone's three edges (the
    cost is convex, so its constrained minimum lies on the boundary)."""
    lam, *_ = np.linalg.lstsq(b, a, rcond=None)
    if lam[1] >= margin and abs(lam[0]) <= mu * lam[1]:
        return lam
    best, cost = None, np.inf
    corner = np.array([0.0, margin])
    edges = [(np.array([mu * margin, margin]), np.array([mu, 1.0])),
             (np.array([-mu * margin, margin]), np.array([-mu, 1.0])),
             (np.array([-mu * margin, margin]), np.array([1.0, 0.0]))]
    for start, d in edges:  # start + s d, s >= 0 (the bottom edge: s <= 2 mu margin)
        bd = b @ d
        s = float(bd @ (a - b @ start) / (bd @ bd)) if bd @ bd > 0 else 0.0
        s = max(s, 0.0)
        if d[1] == 0.0:
            s = min(s, 2.0 * mu * margin)
        cand = start + s * d
        r = a - b @ cand
        if r @ r < cost:
            best, cost = cand, float(r @ r)
    r0 = a - b @ corner
    return best if cost <= r0 @ r0 else corner


def _relabel_joint_torque(tau: np.ndarray) -> np.ndarray:
    """A joint-space torque tau (generalized force R^T tau) in the labels after a touchdown."""
    return np.linalg.solve(R.T, relabel(None, force=R.T @ tau).force)


SERIES = (("stance", stance.JOINTS, stance.terms), ("swing", swing.JOINTS, swing.terms),
          ("torso", torso.JOINTS, torso.terms))
MONOLITHIC = (("monolithic", monolithic.JOINTS, monolithic.terms),)

#: Sample gaps shorter than this (s) are not the sensor period (repeated or event samples).
SAMPLE_GAP_MIN_S = 1e-6


class Controller:
    """Trajectory-free NMPC. ``step(measurement) -> u`` (N m); after each step
    ``lift_off`` says whether the controller asks the plant to end DSP.

    ``params`` is the nominal model (its heel and toe are the foot the controller plans
    with); ``dt`` the control interval (s), which the runner takes from the plant."""

    def __init__(
        self,
        params: Params | None = None,
        config: ControllerConfig | None = None,
        model: CompiledModel | None = None,
        observer=None,
        dt: float = CONTROL_DT,
    ) -> None:
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not (
                math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: the control interval must be a number > 0 (s), got {dt!r}")
        self.params = params or default_params()
        self.cfg = config or ControllerConfig()
        self.model = model or load_model()
        self.observer = observer
        if self.cfg.estimate.observer_rates and not hasattr(observer, "rates_estimate"):
            raise ConfigError("controller.estimate.observer_rates: the observer estimates no "
                              "rates (it needs observer.kind = 'kalman'); got "
                              f"{type(observer).__name__ if observer is not None else 'none'}"
                              ": set observer.kind = 'kalman' or observer_rates = false")
        self.dt = float(dt)
        self._p = self.params.vector()
        self.layout = Layout(self.cfg.paper.horizon, contact=self.cfg.contact.enabled)
        spec = SERIES if self.cfg.architecture == "series" else MONOLITHIC
        foot = (self.params.heel, self.params.toe)
        self.problems = {
            (name, dsp): Problem(f"{name}_{'dsp' if dsp else 'ssp'}", joints, dsp, fn,
                                 self.cfg, self.model, self.dt, foot)
            for name, joints, fn in spec
            for dsp in (False, True)
        }
        self.order = [name for name, _, _ in spec]
        compiled = None
        if self.cfg.solver.compile_nlp and self.cfg.solver.method.startswith("gauss-newton"):
            from biped_codegen.control import jit
            from biped_codegen.control.solvers import gn_loop

            probs = list(self.problems.values())
            compiled = jit.compile_groups(
                self.model, {p.name: p.jit_functions() for p in probs},
                solvers=gn_loop(self.cfg.solver) == "c", expand=probs[0].jit_expand)
        self.solvers = {key: make_solver(prob, self.cfg.solver, self.cfg.soft.rho, compiled)
                        for key, prob in self.problems.items()}
        c = self.cfg.contact
        self._projection = ContactProjection(
            self.model, self._p, foot, c, self.cfg.paper.limits.torque) \
            if c.enabled and c.inner_projection else None
        est = self.cfg.estimate
        mf = est.measurement_filter
        self.mfilter = None if mf is None else MeasurementFilter(
            mf[0], mf[1], est.measurement_filter_joints,
            self._filter_accel if est.measurement_filter_model else None)
        self.reset()

    def reset(self, start: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Forget warm starts, the step history and the statistics. ``start = (theta,
        dtheta)`` (rad, rad/s): the state the robot is placed in, known to the measurement
        filter (if any) at the first measurement instead of that sample's noise."""
        n = self.cfg.paper.horizon
        self.plan = np.zeros((5, n))  # torque plan, column k = interval k (N m)
        self._steps: int | None = None  # the touchdown count the labels follow
        self._com0: float | None = None  # world CoM x at the first measurement, m
        self._walk_com0: float | None = None  # _com0 while held (see hold), else None
        self._base_x: float | None = None  # world x of the base foot at the last step, m
        self.step_length = self.cfg.paper.first_step_length  # L of eq. 18, m
        self._step_history: deque[float] = deque(
            maxlen=self.cfg.experimental.step_length_memory)
        self.lift_off = False
        self._arrived = False  # the stopping mode was reached (departures.stay_stopped)
        self._at_speed = False  # contact.start_speed was reached before the first step
        self._stop_stage = 0  # contact.capture_stepping: 1 the last step, 2 it has landed
        self._refusal_offset = 0.0  # the rear load beyond the model at refused lift-offs, N
        self._unload = False  # this step's NMPCs unload the rear foot (DSP)
        #: contact.force_feedback: the feet's last reading minus the nominal model's forces
        #: there (base Fx, Fy, rear lam_x, lam_y, N; tau1, N m)
        self.force_bias = np.zeros(5)
        self.force_reading = np.zeros(5)  # that reading itself (contact.change_margin)
        self._observer_started = False
        self.stats = {"solves": 0, "failures": 0, "max_iter": 0, "inner_clipped": 0,
                      "inner_ankle_clipped": 0, "inner_projected": 0, "projection_failures": 0,
                      "touchdown_resolves": 0,
                      "times": {name: [] for name in self.order}, "step_times": []}
        self.tau_hat = np.zeros(5)  # the estimate the NMPCs plan with, joint torques (N m)
        self.u_prev = np.zeros(5)  # the torques applied last, for the rate term (N m)
        self._filtered: tuple[np.ndarray, np.ndarray] | None = None  # last filtered sample
        # what the inner loop cancels against: the plan's first torques, the estimate they
        # were planned with, and the labels they are in
        self._u_plan = np.zeros(5)
        self._tau_ref = np.zeros(5)
        self._inner_steps: int | None = None
        self._last_sample_t: float | None = None  # the inner loop's last sample time, s
        self._sample_period = 0.0  # the sensor period measured by the inner loop, s
        if self._projection is not None:
            self._projection.failures = 0
        if self.observer is not None:
            self.observer.reset()
        if self.mfilter is not None:
            self.mfilter.reset(start)

    def _filter_accel(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray,
                      phase: int) -> np.ndarray:
        """``estimate.measurement_filter_model``: the nominal model's accelerations (rad/s^2)
        under the applied torques u plus the estimate (N m); DSP with the rear foot held."""
        return phase_dynamics(self.model, self._p, theta, dtheta, u + self.tau_hat,
                              phase == int(Phase.DSP))[0]

    def hold(self, on: bool) -> None:
        """Hold the robot where it stands (``on``): the walk's goal moves to the CoM it
        started from, so alpha of eq. 12 is 0 there and the controller is in its stopping
        mode (alpha < 1/2: the CoM held, no lift-off wanted). Off: the goal is back at
        ``paper.distance`` ahead of the start. Needs the first measurement seen."""
        if self._com0 is None:
            raise RuntimeError("Controller.hold: step (or on_touchdown) has not seen a "
                               "measurement yet")
        if on and self._walk_com0 is None:
            self._walk_com0 = self._com0
            self._com0 = self._walk_com0 - self.cfg.paper.distance
        elif not on and self._walk_com0 is not None:
            self._com0, self._walk_com0 = self._walk_com0, None
            self._arrived = False  # holding was not arriving

    def travelled(self, meas: Measurement) -> float:
        """CoM x travelled since the first measurement (nominal model), m."""
        com = self.model.points(meas.theta, self._p)["com"]
        return float(com[0] + meas.base_x - self._com0)

    def alpha(self, meas: Measurement) -> float:
        """Eq. 12 at the measured state."""
        return float(alpha(self.travelled(meas), self.cfg.paper))

    # -- the control step, as named steps ------------------------------------------------------
    def step(self, meas: Measurement) -> np.ndarray:
        """Torques for the next interval (N m, (5,)) from a measurement."""
        t_start = time.perf_counter()
        theta, dtheta, samples = self.read(meas)
        phase = Phase.parse(meas.phase)
        self.on_touchdown(meas, theta, phase)
        self.update_estimate(meas, samples)
        dsp = phase is Phase.DSP
        held = self._held_estimate()  # the estimate the last sample's torques were held with
        if len(samples):
            self.update_force_bias(theta, dtheta, samples, held)
        self.update_stop_stage(meas, theta, dtheta)
        want = self.decide_lift_off(meas, theta, dsp, dtheta)
        unload = want and self.cfg.contact.enabled and self.cfg.contact.liftoff_unload
        self.update_refusal_offset(dsp, unload)
        # read by solve_series (its signature stays the verb's) and, over the interval, by
        # the inner loop's projection: an unloaded rear foot keeps no lower bound there
        self._unload = unload
        u = self.solve_series(meas, theta, dtheta, dsp)
        if self._cancels_from_start():
            # the first torques go the inner loop's way: the cancellation it applies from the
            # first sample on, then the projection with the estimate they are held with, then
            # the limits (projected before the cancellation, a limit that then binds moves the
            # forces the projection kept)
            first = self._project_and_limit(theta, dtheta, u - (held - self.tau_hat), held,
                                            dsp, unload)
            u_plan = first + (held - self.tau_hat)  # in the plan's frame, as the inner loop
        else:
            if self._projection is not None:  # the interval's first torques, before a sample
                u = self._project(theta, dtheta, u, self.tau_hat, dsp, unload)
                self.stats["projection_failures"] = self._projection.failures
            first = u_plan = u
        # the rear load under the torques the plant gets (u_plan + tau_hat = first + held)
        self.lift_off = want and (not unload or self.rear_load(theta, dtheta, u_plan)
                                  <= self.cfg.contact.liftoff_max_load)
        self.plan[:, :-1] = self.plan[:, 1:].copy()  # warm start of the next interval
        self._u_plan, self._tau_ref, self._inner_steps = u_plan.copy(), self.tau_hat.copy(), \
            meas.steps
        self.stats["step_times"].append(time.perf_counter() - t_start)
        return first

    def _project_and_limit(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray,
                           tau_j: np.ndarray, dsp: bool, unload: bool,
                           may_lift: bool = True) -> np.ndarray:
        """The torques the plant gets from the cancelled ones u (N m): through the contact
        projection with the estimate ``tau_j`` they are held with (when on; without
        ``may_lift`` a pulled rear foot keeps its cone), then within the actuator limits (a
        clip counted in ``inner_clipped``). The inner loop's last stage, and with
        ``estimate.cancel_from_start`` the control step's."""
        if self._projection is not None:
            u = self._project(theta, dtheta, u, tau_j, dsp, unload, may_lift)
        lo, hi = self.cfg.paper.limits.torque
        clipped = np.clip(u, lo, hi)
        self.stats["inner_clipped"] += int(np.any(clipped != u))
        return clipped

    def read(self, meas: Measurement) -> tuple[np.ndarray, np.ndarray, Samples]:
        """Read and filter: (theta, dtheta, samples) as the controller sees them (rad, rad/s),
        through the measurement filter when one is set (with ``estimate.observer_rates``, the
        observer's rates at the inner loop's last sample)."""
        theta = np.asarray(meas.theta, dtype=float)
        dtheta = np.asarray(meas.dtheta, dtype=float)
        if theta.shape != (5,) or dtheta.shape != (5,):
            raise ValueError(f"measurement theta/dtheta must have shape (5,), got "
                             f"{theta.shape}, {dtheta.shape}")
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(dtheta))):
            raise ValueError("measurement contains NaN or infinity")
        samples = meas.samples
        inner_read = self.mfilter is not None or self.cfg.estimate.observer_rates
        if inner_read and self.inner is not None and self._filtered is not None:
            theta, dtheta = self._filtered  # the inner loop has filtered them already
        elif self.mfilter is not None:  # the controller and the observer see filtered samples
            samples = self.mfilter.update(meas.samples)
            if len(samples):
                theta, dtheta = samples.theta[-1].copy(), samples.dtheta[-1].copy()
                self._filtered = (theta, dtheta)
        return theta, dtheta, samples

    def on_touchdown(self, meas: Measurement, theta: np.ndarray, phase: Phase) -> None:
        """At the first measurement, remember the start; at a touchdown (``steps`` grew), relabel
        the plan, ``u_prev`` and the estimate, and update L of eq. 18."""
        if self._steps is None:
            self._steps = meas.steps
            self._com0 = float(self.model.points(theta, self._p)["com"][0] + meas.base_x)
            if phase is Phase.DSP and meas.rear_x is not None:
                self.step_length = abs(meas.base_x - meas.rear_x)
            c = self.cfg.contact
            if phase is Phase.DSP and c.enabled and c.dsp_load_share:
                # the NMPCs start from the torques that hold the start pose with the load
                # shared, not from zeros (a cold plan of zeros is far from any solution)
                lo, hi = self.cfg.paper.limits.torque
                share = np.clip(self.load_share(theta) - self.tau_hat, lo, hi)
                self.plan[:, :] = share[:, None]
                self.u_prev = share.copy()
        elif meas.steps != self._steps:  # touchdown: the legs swapped labels
            # once per swap, as the observer and the sensor filter do: two touchdowns in one
            # interval (a landing and the old foot's bounce) put the labels back
            for _ in range(meas.steps - self._steps):
                self.plan = relabel_held(self.plan.T).T
                self.u_prev = relabel_held(self.u_prev)
                self.tau_hat = _relabel_joint_torque(self.tau_hat)
            self._steps = meas.steps
            self._step_history.append(max(abs(meas.base_x - self._base_x), MIN_STEP_LENGTH))
            if self._stop_stage == 1:
                self._stop_stage = 2  # the last step has landed
            self.step_length = float(np.mean(self._step_history))  # L of eq. 18
            self._touchdown_static(theta, phase)
        self._base_x = meas.base_x

    def _touchdown_static(self, theta: np.ndarray, phase: Phase = Phase.SSP) -> None:
        """``contact.touchdown_static``: after the relabelling at a touchdown, the torque-rate
        reference and/or the warm start become the torques that hold the touchdown pose
        still, R^-T G(theta) minus the estimate (N m, within the actuator limits); with
        ``contact.touchdown_share`` at a touchdown into DSP (``phase``), ``load_share(theta)``
        minus the estimate, the rear foot carrying its share of the load. The
        relabelled ones belong to the legs' old roles: the new stance knee would start from
        the old swing knee's few N m, and the rate term holds the first interval near them."""
        c = self.cfg.contact
        if not c.enabled or c.touchdown_static == "off":
            return
        lo, hi = self.cfg.paper.limits.torque
        held = self.load_share(theta) if (c.touchdown_share and phase is Phase.DSP) \
            else joint_torque(self.model.G(theta, self._p))
        static = np.clip(held - self.tau_hat, lo, hi)
        if c.touchdown_static in ("rate", "both"):
            self.u_prev = static.copy()
        if c.touchdown_static in ("warm", "both"):
            self.plan[:, :] = static[:, None]

    def _cancels_from_start(self) -> bool:
        """``estimate.cancel_from_start`` in force: the observer runs in the inner loop and
        has an estimate."""
        return (self.cfg.estimate.cancel_from_start and self.observer is not None
                and self.cfg.estimate.observer_loop == "sample" and self._observer_started)

    def _held_estimate(self) -> np.ndarray:
        """The estimate the torques of the last sample were held with (joint torques, N m).
        The inner loop moves the plan's torques by the estimate's change, u = u_plan -
        (tau_j - tau_hat), so that u + tau_j is the total the plan meant; with
        ``estimate.cancel_from_start`` that is the observer's latest estimate tau_j, so the
        force sensors' bias is the ground's departure from that total. Else ``tau_hat``
        (the first torques of each interval are the plan's, held with it)."""
        if self._cancels_from_start():
            return joint_torque(self.observer.estimate)
        return self.tau_hat

    def update_estimate(self, meas: Measurement, samples: Samples) -> None:
        """The disturbance estimate the NMPCs plan with (``tau_hat``, joint torques, N m): the
        observer's, low-passed with ``estimate.filter_s``. Nothing without an observer."""
        if self.observer is None:
            return
        est = self.cfg.estimate
        first = not self._observer_started  # the filter starts at the first estimate
        if est.observer_loop == "control" or first:
            t_hat = self.observer.update(samples)
            self._observer_started = True
        else:  # the inner loop has read this interval's samples already
            seen = self.observer.state["t"]
            if len(meas.samples) and (seen is None or seen < float(meas.samples.t[-1])):
                raise RuntimeError(
                    "observer_loop = 'sample': the observer has not seen this interval's "
                    "samples; pass the controller's inner loop to the plant, "
                    "plant.step(u, lift_off=ctrl.lift_off, inner=ctrl.inner), or use "
                    "controller.estimate.observer_loop = 'control'")
            t_hat = self.observer.estimate
        tau_new = np.linalg.solve(R.T, t_hat)  # R^T tau = T_hat
        if est.filter_s > 0 and not first:
            a = np.ones(5)
            a[list(est.filter_joints)] = -math.expm1(-self.dt / est.filter_s)
            self.tau_hat = self.tau_hat + a * (tau_new - self.tau_hat)
        else:
            self.tau_hat = tau_new

    def solve_series(self, meas: Measurement, theta: np.ndarray, dtheta: np.ndarray,
                     dsp: bool) -> np.ndarray:
        """Solve the NMPCs in order, each with the latest torques of the others (in DSP
        ``solver.dsp_passes`` times over); a failed solve keeps its clipped warm start. With
        ``_unload`` set (by ``step``) the DSP NMPCs unload the rear foot
        (controller.contact.liftoff_unload). Returns the first interval's torques (N m)."""
        rear_rel = (meas.rear_x - meas.base_x) if (dsp and meas.rear_x is not None) else 0.0
        data = dict(x0=np.concatenate((theta, dtheta)), p=self._p, tau_hat=self.tau_hat,
                    rear_rel=rear_rel, s_offset=meas.base_x - self._com0,
                    step_length=self.step_length, u_prev=self.u_prev,
                    unload=float(self._unload), stop_stage=float(self._stop_stage),
                    unload_offset=self._refusal_offset, force_bias=self.force_bias,
                    force_reading=self.force_reading,
                    rear_load0=self.rear_load(theta, dtheta, self.u_prev) if (
                        self._unload and dsp) else 0.0)
        data["load_share"] = self._load_share_now(theta, dsp, data["rear_load0"])
        n = self.cfg.paper.horizon
        P = self.layout.pack(plan=self.plan, **data)
        plan_at = self.layout.span("plan")
        # in DSP the rear foot's force depends on all five torques at once: the NMPCs there
        # may be passed over again, each from the others' latest torques
        passes = self.cfg.solver.dsp_passes if dsp and len(self.order) > 1 else 1
        for name in list(self.order) * passes:
            prob = self.problems[(name, dsp)]
            own = list(prob.own)
            P[plan_at] = self.plan.ravel(order="F")  # the others' latest torques
            U0 = self.plan[own, :].ravel(order="F")
            U, info = self.solvers[(name, dsp)].solve(U0, P)
            self.stats["solves"] += 1
            self.stats["times"][name].append(info.seconds)
            if info.failed:
                self.stats["failures"] += 1
                U = np.clip(U0, prob.lb, prob.ub)
            elif info.status == "max_iter":
                self.stats["max_iter"] += 1
            self.plan[own, :] = U.reshape(n, len(own)).T
        u = self.plan[:, 0].copy()
        self.u_prev = u.copy()
        return u

    def update_stop_stage(self, meas: Measurement, theta: np.ndarray,
                          dtheta: np.ndarray) -> None:
        """``contact.capture_stepping``: the last step begins (stage 1) once the measured
        capture point x_CoM + xdot_CoM / omega (omega^2 = g / y_CoM, nominal model) has passed
        the CoM's goal, ``paper.distance`` ahead of the start; stage 2 (set at the next
        touchdown) holds from then on. Not while held (:meth:`hold`)."""
        c = self.cfg.contact
        if not (c.enabled and c.capture_stepping) or self._stop_stage or (
                self._walk_com0 is not None):
            return
        com = self.model.points(theta, self._p)["com"]
        dcom = self.model.com_velocity(theta, dtheta, self._p)
        omega = math.sqrt(self._p[P_GRAVITY] / max(float(com[1]), 0.1))
        xcap = float(com[0] + meas.base_x + dcom[0] / omega)
        if xcap >= self._com0 + self.cfg.paper.distance:
            self._stop_stage = 1

    def update_refusal_offset(self, dsp: bool, unload: bool) -> None:
        """``contact.refusal_step``: a lift-off asked at the last step and still in DSP was
        refused, the rear foot carrying more than the nominal model predicts; each one raises
        the offset the unloading plans for by ``refusal_step`` (at most ``refusal_max``). Back
        to 0 out of DSP or when not unloading."""
        c = self.cfg.contact
        if not (dsp and unload):
            self._refusal_offset = 0.0
        elif self.lift_off and c.refusal_step > 0:
            self._refusal_offset = min(self._refusal_offset + c.refusal_step, c.refusal_max)
        if self._projection is not None:
            self._projection.rear_offset = self._refusal_offset

    def decide_lift_off(self, meas: Measurement, theta: np.ndarray, dsp: bool,
                        dtheta: np.ndarray | None = None) -> bool:
        """Ask the plant to end DSP? With ``liftoff_rule = "com-past-ankle"``: once the CoM is
        past the front ankle, unless stopping (alpha < 1/2, within ~2 cm of the goal, with
        the stopping rule on), and with ``departures.stay_stopped`` never again once stopping
        was reached (a noisy CoM estimate that crosses alpha = 1/2 back does not restart the
        walk; not while held, see :meth:`hold`). With ``contact.start_speed`` the walk's first
        lift-off also waits until the CoM speed at (theta, ``dtheta``: the filtered rates, the
        measurement's when None) has reached it. With "reaction" the plant ends DSP by
        itself."""
        dep = self.cfg.departures
        if not dsp or dep.liftoff_rule != "com-past-ankle":
            return False
        com_rel = self.model.points(theta, self._p)["com"][0]
        c = self.cfg.contact
        ahead = c.unload_com_ahead if (c.enabled and c.liftoff_unload) else 0.0
        a = self.alpha(meas)
        stopping_rule = dep.set_down_weight > 0
        if stopping_rule and dep.stay_stopped and a < 0.5:
            self._arrived = True  # the walk has ended: no lift-off from here on
        if (self._arrived or self._stop_stage == 2) and self._walk_com0 is None:
            return False
        if c.enabled and c.start_speed > 0 and not (self._step_history or self._at_speed):
            dth = meas.dtheta if dtheta is None else dtheta
            speed = float(self.model.com_velocity(theta, dth, self._p)[0])
            self._at_speed = speed >= c.start_speed  # once reached, it stays reached
            if not self._at_speed:
                return False  # the first step starts at speed
        return bool(com_rel >= ahead) and (a >= 0.5 or not stopping_rule)

    def load_share(self, theta: np.ndarray, lam_y: float | None = None) -> np.ndarray:
        """``contact.dsp_load_share``: the joint torques (N m, nominal model) that hold the DSP
        pose theta still with the least sum of squares, the rear foot's ground force lam in
        the cone of ``mu_plan`` with lam_y >= ``normal_margin``: u = R^-T (G - J^T lam), J
        the rear foot's (the swing tip's) Jacobian. With ``lam_y`` (N, while unloading) the
        rear foot's force is that share's scaled to lam_y: unloaded along its own direction,
        its friction ratio stays the share's as the load vanishes."""
        return self._load_shares(theta, None if lam_y is None else [lam_y])[0]

    def _load_shares(self, theta: np.ndarray, loads: list[float] | None) -> list[np.ndarray]:
        """:meth:`load_share` at each rear load of ``loads`` (N; None: the whole share), the
        statics and the cone's least squares solved once."""
        c = self.cfg.contact
        a = joint_torque(self.model.G(theta, self._p))
        b = np.linalg.solve(R.T, self.model.tip_jacobian(theta, self._p).T)  # (5, 2)
        lam = _cone_least_squares(b, a, c.mu_plan, c.normal_margin)
        if loads is None:
            return [a - b @ lam]
        # unloaded along the shared force's own direction
        return [a - b @ (lam * (max(float(y), 0.0) / lam[1])) for y in loads]

    def _load_share_now(self, theta: np.ndarray, dsp: bool, rear_load0: float) -> np.ndarray:
        """The ``load_share`` the NMPCs plan with this step: zeros unless in DSP with
        contact.dsp_load_share; while unloading, with the rear foot's load at the unload
        ramp's first target, and then the plan's rear-leg torques (which the NMPCs solved
        before the swing NMPC plan with) become the shares at the ramp's load at the end of
        each interval, instead of the last solve's, which held the rear foot's full share.
        ``rear_load0``: the rear load the ramp starts from (N, ``rear_load`` under the last
        torques)."""
        c = self.cfg.contact
        if not (dsp and c.enabled and c.dsp_load_share):
            return np.zeros(5)
        if not self._unload:
            return self._load_shares(theta, None)[0]
        shares = self._load_shares(theta, self._ramp_loads(rear_load0))
        rear = list(swing.JOINTS)
        lo, hi = self.cfg.paper.limits.torque
        for k, share in enumerate(shares):
            # the plan holds applied torques: the share is what the nominal robot needs, so
            # the estimate comes off it (as the energy term weighs u + tau_hat against it)
            self.plan[rear, k] = np.clip((share - self.tau_hat)[rear], lo, hi)
        return shares[0]

    def _ramp_loads(self, load: float) -> list[float]:
        """The unload ramp's rear load at the end of each interval of the horizon (N): the
        rear load ``load`` now less unload_rate (k + 1) dt, not below unload_target (less the
        refusals' offset), as the rear-foot rows hold it; with a pull (unload_target < 0) a
        ramp's load below normal_margin is the pull's."""
        c = self.cfg.contact
        floor = c.unload_target - self._refusal_offset
        if not math.isfinite(c.unload_rate):
            return [floor] * self.plan.shape[1]
        ramp = [load - c.unload_rate * (k + 1) * self.dt for k in range(self.plan.shape[1])]
        if c.unload_target < 0:  # through zero: at least normal_margin, else the pull
            return [floor if r < c.normal_margin else r for r in ramp]
        return [max(floor, r) for r in ramp]

    def rear_load(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray) -> float:
        """The rear foot's vertical reaction in DSP (N) that the nominal model predicts at
        (theta, dtheta) under u + the estimate (N m), plus the sensors' bias (0 without
        contact.force_feedback)."""
        _, lam = self.model.dsp_dynamics(theta, dtheta, u + self.tau_hat, self._p)
        return float(np.asarray(lam).ravel()[1]) + self.force_bias[3]

    def update_force_bias(self, theta: np.ndarray, dtheta: np.ndarray, samples: Samples,
                          tau_j: np.ndarray) -> None:
        """``contact.force_feedback``: ``force_bias`` from the last sample's force reading,
        minus the nominal model's forces at (theta, dtheta) (rad, rad/s: the sample as the
        controller sees it) under the torques held into it plus ``tau_j`` (the estimate,
        joint torques, N m), and its tau1 minus u1 + tau_j[0]. The rear entries are 0 in
        SSP. Nothing without force_feedback."""
        c = self.cfg.contact
        if not (c.enabled and c.force_feedback):
            return
        if samples.force is None:
            raise RuntimeError(
                "controller.contact.force_feedback reads the feet's force sensors, and the "
                "samples carry none: set plant.force_sensors = true (or turn "
                "controller.contact.force_feedback off)")
        dsp = Phase.parse(int(samples.phase[-1])) is Phase.DSP
        q = np.asarray(samples.u[-1], dtype=float) + tau_j
        f = dynamics_and_forces(self.model, self._p, theta, dtheta, q, dsp)[1]
        model = np.zeros(5)
        model[: f.size] = f
        model[4] = q[0]
        reading = np.asarray(samples.force[-1], dtype=float).copy()
        if not dsp:
            reading[2:4] = 0.0  # no rear foot (the model's rear entries are 0 too)
        self.force_bias = reading - model
        self.force_reading = reading

    @property
    def inner(self):
        """The 1 kHz inner loop for ``Plant.step(..., inner=)``, or None (observer_loop =
        "control", or no observer, and neither a re-solve at a touchdown nor the contact
        projection)."""
        resolve = self.cfg.contact.enabled and self.cfg.contact.touchdown_resolve
        if (self.observer is None or self.cfg.estimate.observer_loop != "sample") \
                and not resolve and self._projection is None:
            return None
        return self._inner_step

    def _resolve_at_touchdown(self, sample: Samples) -> None:
        """An event-triggered control step at the first sample after a touchdown inside an
        interval (at the touchdown itself with ``plant.event_samples``): relabel
        (``on_touchdown``) and solve the NMPCs of the sample's phase (DSP; SSP when the
        plant released the old base foot at the impact) from that sample; its first torques
        are held to the interval's end."""
        theta = np.asarray(sample.theta[-1], dtype=float)
        dtheta = np.asarray(sample.dtheta[-1], dtype=float)
        phase = Phase.parse(int(sample.phase[-1]))
        rear_rel = float(self.model.points(theta, self._p)["swing_tip"][0])  # old base, < 0
        base_x = float(self._base_x) - rear_rel
        rear_x = float(self._base_x) if phase is Phase.DSP else None
        meas = Measurement(float(sample.t[-1]), theta, dtheta, phase, base_x, rear_x, sample,
                           int(sample.steps[-1]))
        self.on_touchdown(meas, theta, phase)
        self.update_force_bias(theta, dtheta, sample, self.tau_hat)  # in the new labels
        self._unload = False  # a new double support: its rear foot is not being unloaded
        u = self.solve_series(meas, theta, dtheta, dsp=phase is Phase.DSP)
        self.stats["touchdown_resolves"] += 1
        self._u_plan, self._tau_ref, self._inner_steps = u.copy(), self.tau_hat.copy(), \
            meas.steps

    def _inner_step(self, sample) -> np.ndarray:
        """u = u_plan - R^-T (T_hat(t) - T_hat at the plan), within the actuator limits;
        with contact.touchdown_resolve a touchdown inside the interval re-solves."""
        t = float(sample.t[-1])
        if self._last_sample_t is not None and t - self._last_sample_t > SAMPLE_GAP_MIN_S:
            # the hold until the next sample, for the projection: the longest gap seen (an
            # event sample makes a shorter one)
            self._sample_period = max(self._sample_period, t - self._last_sample_t)
        self._last_sample_t = t
        if self.mfilter is not None:
            rates = self.observer.rates_estimate if self.cfg.estimate.filter_observer_rates \
                else None
            sample = self.mfilter.update(sample, rates)
            self._filtered = (sample.theta[-1].copy(), sample.dtheta[-1].copy())
        if self.observer is not None and self.cfg.estimate.observer_loop == "sample":
            t_hat = self.observer.update(sample)
            if self.cfg.estimate.observer_rates:  # the rest of the step reads the filter's
                sample = self._with_rates(sample, self.observer.rates_estimate)
        else:
            t_hat = R.T @ self.tau_hat  # no inner-loop estimate: no correction
        if int(sample.steps[-1]) != self._inner_steps:  # touchdown inside the interval
            resolve = self.cfg.contact.enabled and self.cfg.contact.touchdown_resolve
            if resolve and self._steps is not None \
                    and int(sample.steps[-1]) == self._steps + 1:
                self._resolve_at_touchdown(sample)
            else:
                swaps = 1 if self._inner_steps is None else \
                    int(sample.steps[-1]) - self._inner_steps
                for _ in range(swaps):  # once per swap
                    self._u_plan = relabel_held(self._u_plan)
                    self._tau_ref = _relabel_joint_torque(self._tau_ref)
                self._inner_steps = int(sample.steps[-1])
        tau_j = np.linalg.solve(R.T, t_hat)  # the estimate at this sample, joint torques
        self.update_force_bias(sample.theta[-1], sample.dtheta[-1], sample, tau_j)
        u = self._u_plan - (tau_j - self._tau_ref)
        c = self.cfg.contact
        if c.enabled and c.inner_ankle_clip:
            u = self._clip_ankle(sample, u, tau_j)
        return self._project_and_limit(sample.theta[-1], sample.dtheta[-1], u, tau_j,
                                       Phase.parse(int(sample.phase[-1])) is Phase.DSP,
                                       self._unload, may_lift=not c.inner_rear_hold)

    def _with_rates(self, sample: Samples, rates: np.ndarray) -> Samples:
        """``estimate.observer_rates``: the sample with its last rates (rad/s) replaced by
        the observer's, which the control step then reads too."""
        dtheta = np.array(sample.dtheta, dtype=float)
        dtheta[-1] = rates
        self._filtered = (np.array(sample.theta[-1], dtype=float), dtheta[-1].copy())
        return Samples(t=sample.t, theta=sample.theta, dtheta=dtheta, u=sample.u,
                       phase=sample.phase, steps=sample.steps, force=sample.force)

    def _project(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray,
                 tau_j: np.ndarray, dsp: bool, unloading: bool,
                 may_lift: bool = True) -> np.ndarray:
        """u through the contact projection (held until the next sample), counted."""
        c = self.cfg.contact
        u, changed = self._projection.project(
            theta, dtheta, u, tau_j, dsp, unloading=unloading, hold_s=self._sample_period,
            bias=self.force_bias if c.force_feedback else None, may_lift=may_lift)
        self.stats["inner_projected"] += int(changed)
        self.stats["projection_failures"] = self._projection.failures
        return u

    def _clip_ankle(self, sample, u: np.ndarray, tau_j: np.ndarray) -> np.ndarray:
        """u with u1 clipped so that the CoP stays on the nominal sole (contact.
        inner_ankle_clip): -(toe - m) Fy <= u1 + tau_j[0] <= (heel - m) Fy, Fy the base
        foot's vertical force the nominal model predicts at the sample under u + tau_j (N)."""
        theta = np.asarray(sample.theta[-1], dtype=float)
        dtheta = np.asarray(sample.dtheta[-1], dtype=float)
        dsp = Phase.parse(int(sample.phase[-1])) is Phase.DSP
        fy = max(float(dynamics_and_forces(self.model, self._p, theta, dtheta, u + tau_j,
                                           dsp)[1][1]), 0.0)
        m = self.cfg.contact.cop_margin
        lo1 = -max(self.params.toe - m, 0.0) * fy - tau_j[0]
        hi1 = max(self.params.heel - m, 0.0) * fy - tau_j[0]
        u1 = min(max(float(u[0]), lo1), hi1)
        if u1 != u[0]:
            self.stats["inner_ankle_clipped"] += 1
            u = u.copy()
            u[0] = u1
        return u

    def timing(self) -> dict:
        """Median / p99 / max solve time per NMPC and per control step, ms."""
        def summ(xs):
            a = np.asarray(xs) * 1e3
            if a.size == 0:
                return {"median": math.nan, "p99": math.nan, "max": math.nan}
            return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
                    "max": float(a.max())}
        out = {name: summ(ts) for name, ts in self.stats["times"].items()}
        out["control_step"] = summ(self.stats["step_times"])
        return out
