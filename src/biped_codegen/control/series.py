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
from biped_codegen.control import stance, swing, torso
from biped_codegen.control.config import ControllerConfig
from biped_codegen.control.filter import MeasurementFilter
from biped_codegen.control.nlp import Layout, Problem, Terms
from biped_codegen.control.support import alpha
from biped_codegen.params import Params, default_params
from biped_codegen.relabel import relabel, relabel_held
from biped_codegen.types import Measurement, Phase

_R = np.eye(5) - np.eye(5, k=-1)


def _relabel_joint_torque(tau: np.ndarray) -> np.ndarray:
    """A joint-space torque tau (generalized force R^T tau) in the labels after a touchdown."""
    return np.linalg.solve(_R.T, relabel(None, force=_R.T @ tau).force)


def _monolithic_terms(ctx) -> Terms:
    return stance.terms(ctx) + swing.terms(ctx) + torso.terms(ctx)


SERIES = (("stance", stance.JOINTS, stance.terms), ("swing", swing.JOINTS, swing.terms),
          ("torso", torso.JOINTS, torso.terms))
MONOLITHIC = (("monolithic", (0, 1, 2, 3, 4), _monolithic_terms),)


class Controller:
    """Trajectory-free NMPC. ``step(measurement) -> u`` (N m); after each step
    ``lift_off`` says whether the controller asks the plant to end DSP."""

    def __init__(
        self,
        params: Params | None = None,
        config: ControllerConfig | None = None,
        model: CompiledModel | None = None,
        observer=None,
    ) -> None:
        self.params = params or default_params()
        self.cfg = config or ControllerConfig()
        self.model = model or load_model()
        self.observer = observer
        self._p = self.params.vector()
        self.layout = Layout(self.cfg.horizon)
        spec = SERIES if self.cfg.architecture == "series" else MONOLITHIC
        self.problems = {
            (name, dsp): Problem(f"{name}_{'dsp' if dsp else 'ssp'}", joints, dsp, fn,
                                 self.cfg, self.model)
            for name, joints, fn in spec
            for dsp in (False, True)
        }
        self.order = [name for name, _, _ in spec]
        if self.cfg.compile_nlp and self.cfg.solver == "gauss-newton":
            from biped_codegen.control import jit

            compiled = jit.compile_all(
                self.model, {p.name: p.jit_functions() for p in self.problems.values()}
            )
            for prob in self.problems.values():
                prob.attach_compiled(compiled)
        mf = self.cfg.measurement_filter
        self.mfilter = None if mf is None else MeasurementFilter(
            mf[0], mf[1], self.cfg.measurement_filter_joints)
        self.reset()

    def reset(self, start: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Forget warm starts, the step history and the statistics. ``start = (theta,
        dtheta)`` (rad, rad/s): the state the robot is placed in, known to the measurement
        filter (if any) at the first measurement instead of that sample's noise."""
        self.plan = np.zeros((5, self.cfg.horizon))
        self._steps: int | None = None
        self._com0: float | None = None
        self.step_length = self.cfg.first_step_length
        self._step_history: deque[float] = deque(maxlen=self.cfg.step_length_memory)
        self.lift_off = False
        self._observer_started = False
        self.stats = {"solves": 0, "failures": 0, "max_iter": 0, "inner_clipped": 0,
                      "times": {name: [] for name in self.order}, "step_times": []}
        self.tau_hat = np.zeros(5)
        self.u_prev = np.zeros(5)
        self._filtered: tuple[np.ndarray, np.ndarray] | None = None  # last filtered sample
        if self.observer is not None:
            self.observer.reset()
        if self.mfilter is not None:
            self.mfilter.reset(start)

    def travelled(self, meas: Measurement) -> float:
        """CoM x travelled since the first measurement (nominal model), m."""
        com = self.model.points(meas.theta, self._p)["com"]
        return float(com[0] + meas.base_x - self._com0)

    def alpha(self, meas: Measurement) -> float:
        """Eq. 12 at the measured state."""
        return float(alpha(self.travelled(meas), self.cfg))

    def step(self, meas: Measurement) -> np.ndarray:
        """Torques for the next interval (N m, (5,)) from a measurement."""
        t_start = time.perf_counter()
        theta = np.asarray(meas.theta, dtype=float)
        dtheta = np.asarray(meas.dtheta, dtype=float)
        if theta.shape != (5,) or dtheta.shape != (5,):
            raise ValueError(f"measurement theta/dtheta must have shape (5,), got "
                             f"{theta.shape}, {dtheta.shape}")
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(dtheta))):
            raise ValueError("measurement contains NaN or infinity")
        phase = Phase.parse(meas.phase)
        samples = meas.samples
        if self.mfilter is not None:  # the controller and the observer see filtered samples
            if self.inner is not None and self._filtered is not None:
                theta, dtheta = self._filtered  # the inner loop has filtered them already
            else:
                samples = self.mfilter.update(meas.samples)
                if len(samples):
                    theta, dtheta = samples.theta[-1].copy(), samples.dtheta[-1].copy()
                    self._filtered = (theta, dtheta)
        if self._steps is None:
            self._steps = meas.steps
            self._com0 = float(self.model.points(theta, self._p)["com"][0] + meas.base_x)
            if phase is Phase.DSP and meas.rear_x is not None:
                self.step_length = abs(meas.base_x - meas.rear_x)
        elif meas.steps != self._steps:  # touchdown: the legs swapped labels
            self.plan = relabel_held(self.plan.T).T
            self.u_prev = relabel_held(self.u_prev)
            self.tau_hat = _relabel_joint_torque(self.tau_hat)
            self._steps = meas.steps
            self._step_history.append(max(abs(meas.base_x - self._base_x), 0.05))
            self.step_length = float(np.mean(self._step_history))  # L of eq. 18
        self._base_x = meas.base_x
        if self.observer is not None:
            first = not self._observer_started  # the filter starts at the first estimate
            if self.cfg.observer_loop == "control" or first:
                t_hat = self.observer.update(samples)
                self._observer_started = True
            else:  # the inner loop has read this interval's samples already
                seen = self.observer.state["t"]
                if len(meas.samples) and (seen is None or seen < float(meas.samples.t[-1])):
                    raise RuntimeError(
                        "observer_loop = 'sample': the observer has not seen this interval's "
                        "samples; pass the controller's inner loop to the plant, "
                        "plant.step(u, lift_off=ctrl.lift_off, inner=ctrl.inner), or use "
                        "ControllerConfig(observer_loop='control')")
                t_hat = self.observer.estimate
            tau_new = np.linalg.solve(_R.T, t_hat)  # R^T tau = T_hat
            if self.cfg.estimate_filter_s > 0 and not first:
                a = np.ones(5)
                a[list(self.cfg.estimate_filter_joints)] = -math.expm1(
                    -self.cfg.dt / self.cfg.estimate_filter_s)
                self.tau_hat = self.tau_hat + a * (tau_new - self.tau_hat)
            else:
                self.tau_hat = tau_new
        dsp = phase is Phase.DSP
        rear_rel = (meas.rear_x - meas.base_x) if (dsp and meas.rear_x is not None) else 0.0
        data = dict(x0=np.concatenate((theta, dtheta)), p=self._p, tau_hat=self.tau_hat,
                    rear_rel=rear_rel, s_offset=meas.base_x - self._com0,
                    step_length=self.step_length, u_prev=self.u_prev)
        n = self.cfg.horizon
        for name in self.order:
            prob = self.problems[(name, dsp)]
            own = list(prob.own)
            P = self.layout.pack(plan=self.plan, **data)
            U0 = self.plan[own, :].ravel(order="F")
            U, info = prob.solve(U0, P)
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
        self.lift_off = False
        if dsp and self.cfg.liftoff_rule == "com-past-ankle":
            com_rel = self.model.points(theta, self._p)["com"][0]
            # no new step once stopping (alpha < 1/2, within ~2 cm of the goal): stay in DSP
            self.lift_off = bool(com_rel >= self.cfg.liftoff_margin) and (
                self.alpha(meas) >= 0.5 or self.cfg.set_down_weight <= 0)
        self.plan[:, :-1] = self.plan[:, 1:].copy()  # warm start of the next interval
        self._u_plan, self._tau_ref, self._inner_steps = u.copy(), self.tau_hat.copy(), meas.steps
        self.stats["step_times"].append(time.perf_counter() - t_start)
        return u

    @property
    def inner(self):
        """The 1 kHz inner loop for ``Plant.step(..., inner=)``, or None (observer_loop =
        "control", or no observer)."""
        if self.observer is None or self.cfg.observer_loop != "sample":
            return None
        return self._inner_step

    def _inner_step(self, sample) -> np.ndarray:
        """u = u_plan - R^-T (T_hat(t) - T_hat at the plan), within the actuator limits."""
        if self.mfilter is not None:
            sample = self.mfilter.update(sample)
            self._filtered = (sample.theta[-1].copy(), sample.dtheta[-1].copy())
        t_hat = self.observer.update(sample)
        if int(sample.steps[-1]) != self._inner_steps:  # touchdown inside the interval
            self._u_plan = relabel_held(self._u_plan)
            self._tau_ref = _relabel_joint_torque(self._tau_ref)
            self._inner_steps = int(sample.steps[-1])
        u = self._u_plan - (np.linalg.solve(_R.T, t_hat) - self._tau_ref)
        lo, hi = self.cfg.limits.torque
        clipped = np.clip(u, lo, hi)
        self.stats["inner_clipped"] += int(np.any(clipped != u))
        return clipped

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
