"""A measurement filter inside the controller (case 3: noisy torso sensors).

Per filtered joint, at each sensor sample (step h):

    rate:   w_p = w_f + h a;        w_f <- w_p + (1 - exp(-h / tau_rate)) (w_meas - w_p)
    angle:  p = th_f + h w_f;   th_f <- p + (1 - exp(-h / tau_angle)) (th_meas - p)

a first-order low-pass on the rate and a complementary filter on the angle (it integrates the
filtered rate and is pulled toward the measured angle). White noise of standard deviation s per
sample comes out at about s sqrt(h / (2 tau)): case 3's 0.1 rad on theta3 at tau_angle = 50 ms
and h = 1 ms gives ~0.01 rad. Without a model (a = 0) the cost is lag: about tau_rate on the
rate. With ``accel`` (``estimate.measurement_filter_model``), a is the nominal model's
acceleration at the filtered state under the torques held into the sample, so the rate follows
the model's motion at once and the low-pass only corrects its error (a constant acceleration
error e leaves about tau_rate e on the rate).

The filter follows the legs' relabelling: at a touchdown (``steps`` grows) its angles are
relabelled with the state and its rates restart from the measured (post-impact) ones; at a
touchdown behind the base foot (SSP -> DSP, no swap) the rates restart too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from biped_codegen.relabel import relabel
from biped_codegen.types import Samples


class MeasurementFilter:
    """Filters ``theta``/``dtheta`` of sensor samples on the given joints (0-based; angles in
    rad, rates in rad/s); time constants in s, both > 0."""

    def __init__(self, tau_angle: float, tau_rate: float, joints: Sequence[int],
                 accel: Callable[[np.ndarray, np.ndarray, np.ndarray, int], np.ndarray]
                 | None = None) -> None:
        for name, v in (("tau_angle", tau_angle), ("tau_rate", tau_rate)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"MeasurementFilter.{name} must be > 0 (s), got {v!r}")
        self.tau_angle = float(tau_angle)
        self.tau_rate = float(tau_rate)
        #: (theta, dtheta, u, phase) -> the model's accelerations (5,), rad/s^2, or None
        self.accel = accel
        self.joints = np.array(sorted(set(int(j) for j in joints)), dtype=int)
        if self.joints.size and not (0 <= self.joints.min() and self.joints.max() <= 4):
            raise ValueError(f"MeasurementFilter.joints: 0-based indices 0..4, got {joints!r}")
        self.reset()

    def reset(self, start: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Forget the state. Without ``start`` the next sample is taken as it is; with
        ``start = (theta, dtheta)``, a state known at the first sample's instant (the robot
        placed at rest in its start pose), the filter starts from it on its joints and the
        first sample's noise is not taken in."""
        self._last: tuple[float, np.ndarray, np.ndarray, int, int] | None = None
        self._start = None
        if start is not None:
            th0, dth0 = (np.array(x, dtype=float).reshape(5) for x in start)
            if not (np.all(np.isfinite(th0)) and np.all(np.isfinite(dth0))):
                raise ValueError("MeasurementFilter.reset: start contains NaN or infinity")
            self._start = (th0, dth0)

    def update(self, samples: Samples, rates: np.ndarray | None = None) -> Samples:
        """The samples with theta / dtheta filtered on the filter's joints (the rest, and t,
        u, phase, steps, unchanged). ``rates`` (5,), rad/s: the rates at the last filtered
        sample to integrate the angles with over the next interval (an observer's estimate)
        instead of the filter's own; not across a touchdown (they are in the old labels)."""
        theta = np.array(samples.theta, dtype=float).reshape(-1, 5)
        dtheta = np.array(samples.dtheta, dtype=float).reshape(-1, 5)
        t = np.asarray(samples.t, dtype=float).reshape(-1)
        phase = np.asarray(samples.phase, dtype=int).reshape(-1)
        steps = np.asarray(samples.steps, dtype=int).reshape(-1)
        u = np.asarray(samples.u, dtype=float).reshape(-1, 5)
        j = self.joints
        given = None if rates is None else np.asarray(rates, dtype=float)
        for k in range(t.shape[0]):
            if self._last is None:
                if self._start is not None:  # the known start state on the filtered joints
                    theta[k, j], dtheta[k, j] = self._start[0][j], self._start[1][j]
                self._last = (t[k], theta[k].copy(), dtheta[k].copy(), phase[k], steps[k])
                continue
            t0, th_f, w_f, ph0, st0 = self._last
            th_f, w_f = th_f.copy(), w_f.copy()
            for _ in range(int(steps[k] - st0)):  # touchdown(s): the legs swapped labels
                th_f = relabel(th_f, w_f).theta
            h = t[k] - t0
            impact = steps[k] != st0 or (ph0 == 0 and phase[k] == 1) or h <= 0
            if impact:
                w_f[j] = dtheta[k, j]  # an impact: the rates jumped
            else:
                if self.accel is not None:  # the model's motion over the sample
                    state = dtheta[k].copy()
                    state[j] = w_f[j]
                    w_f[j] += h * self.accel(th_f, state, u[k], int(phase[k]))[j]
                w_f[j] += -math.expm1(-h / self.tau_rate) * (dtheta[k, j] - w_f[j])
            # the given rates hold for the interval into this call's first sample only
            w_int = given[j] if given is not None and k == 0 and not impact else w_f[j]
            pred = th_f[j] + h * w_int
            th_f[j] = pred + -math.expm1(-h / self.tau_angle) * (theta[k, j] - pred)
            theta[k, j], dtheta[k, j] = th_f[j], w_f[j]
            self._last = (t[k], theta[k].copy(), dtheta[k].copy(), phase[k], steps[k])
        return Samples(t=samples.t, theta=theta, dtheta=dtheta, u=samples.u,
                       phase=samples.phase, steps=samples.steps, force=samples.force)
