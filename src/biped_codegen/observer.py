"""Nonlinear disturbance observer (NDO) of section 4 of the paper (eqs. 25-35).

The nominal model with an additive disturbance (eq. 25) is

    D_n theta'' + H_n theta' + G_n = R^T u + T_dist + J^T lambda_n,

with R^T u the generalized force of the actuator torques (R = eye(5) - eye(5, k=-1)) and
J^T lambda_n the rear-foot ground force in DSP (zero in SSP); T'_n = R^T u + J^T lambda_n.
T_dist and its estimate T_hat are generalized forces on theta (N m).

Observer (eqs. 28-31). With P(theta') = c theta', L = c D_n^-1 and T_hat = Psi + P(theta'),
eq. 28, T_hat' = L (D_n theta'' + H_n theta' + G_n - T'_n - T_hat), becomes the
acceleration-free

    Psi' = c D_n^-1 (H_n theta' + G_n - T'_n - c theta' - Psi)                    (eq. 31)

and the error e = T_dist - T_hat obeys e' = -c D_n^-1 e for a slowly varying T_dist.

Equivalently, D_n^-1 (D_n theta'' + H_n theta' + G_n - T'_n - T_hat) = theta'' - a_n(q), the
measured acceleration minus the nominal model's acceleration a_n under the generalized force
q = R^T u + T_hat; a_n(q) = a_free + M q is affine in q, with M = D_n^-1 in SSP.

DSP (eqs. 33-34), the reading chosen here: lambda_n is the ground force that the nominal
constrained dynamics (rear foot held, J theta'' = -Jdot theta') give under the actuator torques
*plus the current estimate*, i.e. ``model.dsp_dynamics(theta, dtheta, u + R^-T T_hat, p_n)[1]``
(eq. 33 with T_dist replaced by its estimate, eq. 34). It is affine in T_hat,
lambda_n = lambda_0 + Lambda (R^T u + T_hat), Lambda = -(J D^-1 J^T)^-1 J D^-1, and is taken at
the *new* estimate (implicitly). Then M = D^-1 - D^-1 J^T (J D^-1 J^T)^-1 J D^-1, symmetric
positive semi-definite with null space range(J^T): the error obeys e' = -c M e, so the part
of the disturbance along range(J^T) is carried by the ground and cannot be observed (it stays
at its initial value), while the part orthogonal to range(J^T) converges.

Discretisation (the choice): T_hat' = -A T_hat + f with A = c M (symmetric, eigenvalues up to
c / lambda_min(D_n) ~ 1250 1/s at the start pose, so explicit Euler would need h < 1.6 ms and
diverges at 20 ms). Over each sample interval [t_k, t_k+1] the observer is integrated
*exactly* (exponential integrator, unconditionally stable) with

* theta' linear between samples (first-order hold: the integral of c theta'' is c (theta'_k+1 -
  theta'_k), which is what the Psi form of eq. 31 integrates, no acceleration is measured),
* M and a_free frozen at the mean of their values at the two samples (trapezoid),
* u the torque of the sample at the interval's end (the plant holds it over the interval):

    T_hat_k+1 = E T_hat_k + h phi(hA) f,  E = exp(-hA),  h phi(hA) = A^-1 (I - E),
    f = c ((theta'_k+1 - theta'_k) / h - a_free - M R^T u).

A constant disturbance is then a fixed point to the trapezoid's accuracy, and the error
contracts by exp(-hA) per interval, as in continuous time. Psi = T_hat - c theta' is the state.

Measured rear force (``forces=True``, with the plant's ``force_sensors``): the feet's
sensors read the rear foot's ground force lambda, so the DSP equations are those of SSP with a
known external force J^T lambda, and nothing is left unobservable:
a_n(q) = a_free + D_n^-1 q with a_free = D_n^-1 (J^T lambda - H_n theta' - G_n) and M = D_n^-1,
so e' = -c D_n^-1 e in DSP too. In interval j the reading of sample j+1 (taken under u[j+1], the
torque held over the interval) is used at both ends of the trapezoid. A robot that is not the
nominal model then gets its whole difference (its extra weight included) as T_hat, and the
nominal constrained dynamics under u + R^-T T_hat give the measured ground force back.

Touchdown (``steps`` grows between two samples): the legs swap labels and the velocities jump
in the impact. The estimate is held across that interval and relabelled as a generalized force
on theta (``relabel(None, force=T_hat)``: reversed order); Psi is then re-formed from the
post-impact rate, Psi = T_hat - c theta'^+, so the impact impulse is not taken as disturbance.
(A disturbance defined in the current labels, like the plant's ConstantTorque, does not map
this way: after a touchdown the observer re-converges to it.) A touchdown behind the base foot
(SSP -> DSP with no swap: how the robot stops) is an impact too: the estimate is held over
that interval in the same labels.

Impulses (``impulse_rate``, rad/s; off, inf, by default: the paper's observer): a push
modelled as an impact (the paper's case 2: theta3' jumps by 1 rad/s at one instant) is a
rate jump no bounded torque gives within one sample. Taken as disturbance it moves T_hat by
about c times the jump (~900 N m at c 1000) within a sample, and the estimate then decays
over tens of ms: a torque pulse the inner loop cancels after the push has ended, and the
NMPCs' filtered estimate carries it too. With a finite ``impulse_rate`` an interval whose
rate change departs from the model's under u and the estimate by more than that (any
component, rad/s: theta'_k+1 - theta'_k - h a_n(R^T u + T_hat)) is taken as an impact, as at
a touchdown: the estimate is held over it (counted in ``impulses``, the times in
``impulse_times``). The NMPCs see the jump in the measured state.

Noise: T_hat = Psi + c theta' passes rate-sensor noise into the estimate with gain ~c (N m per
rad/s); e.g. case 3's sigma = 0.32 rad/s on theta3' gives ~300 N m of noise on T_hat_3.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from biped_codegen.compiled import CompiledModel, load_model
from biped_codegen.joints import R
from biped_codegen.params import Params
from biped_codegen.relabel import relabel
from biped_codegen.types import Samples

N = 5


class Observer:
    """NDO on the nominal model ``params`` with gain ``c`` (1/s scale: L = c D_n^-1, P = c theta').
    ``forces``: the rear foot's ground force in DSP is read from ``samples.force`` (the
    plant's ``force_sensors``) instead of the nominal model's lambda_n. ``impulse_rate``
    (rad/s, > 0; inf: off): a sample interval whose rate change the model does not explain by
    more than that is held as an impact (module docstring, "Impulses").

    Feed it the sensor samples of each control interval with :meth:`update`; it returns the
    estimate T_hat (5,), a generalized force on theta in N m, in the labels of the last sample.
    """

    def __init__(
        self, params: Params, c: float = 1000.0, model: CompiledModel | None = None,
        forces: bool = False, impulse_rate: float = math.inf,
    ) -> None:
        if isinstance(c, bool) or not isinstance(c, int | float | np.floating | np.integer):
            raise ValueError(f"observer.c: expected a number (the gain, 1/s), got {c!r}")
        c = float(c)
        if not (np.isfinite(c) and c > 0.0):
            raise ValueError(f"observer.c: must be > 0 and finite (the gain, 1/s), got {c}")
        if not isinstance(forces, bool):
            raise ValueError(f"observer.forces: expected true or false (read the rear foot's "
                             f"measured force in DSP), got {forces!r}")
        if isinstance(impulse_rate, bool) or not isinstance(
                impulse_rate, int | float | np.floating | np.integer) or not (
                impulse_rate > 0.0):
            raise ValueError(f"observer.impulse_rate: expected a number > 0 (rad/s; inf turns "
                             f"it off), got {impulse_rate!r}")
        self.params = params
        self.c = c
        self.forces = forces
        self.impulse_rate = float(impulse_rate)
        self.model = model or load_model()
        self._p = params.vector()
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: the next update starts from T_hat = 0 at its first sample."""
        self._t_hat = np.zeros(N)
        self._last: dict[str, Any] | None = None
        self._lam = np.zeros(2)
        self.impulses = 0  # intervals held as impacts (impulse_rate)
        self.impulse_times: list[float] = []  # their ends, s

    @property
    def estimate(self) -> np.ndarray:
        """The current estimate T_hat (5,), N m (generalized force on theta)."""
        return self._t_hat.copy()

    @property
    def psi(self) -> np.ndarray:
        """The auxiliary state Psi = T_hat - c theta' (5,), N m (zeros before any sample)."""
        if self._last is None:
            return np.zeros(N)
        return self._t_hat - self.c * self._last["dtheta"]

    @property
    def state(self) -> dict[str, Any]:
        """Plain data for logging: t (s), steps, phase, estimate and psi (N m), the last
        theta' (rad/s) and the rear-foot force lambda_n (N, zeros in SSP): the nominal model's,
        or with ``forces`` the last reading."""
        last = self._last
        return {
            "t": None if last is None else last["t"],
            "steps": None if last is None else last["steps"],
            "phase": None if last is None else last["phase"],
            "c": self.c,
            "estimate": self.estimate,
            "psi": self.psi,
            "dtheta": np.zeros(N) if last is None else last["dtheta"].copy(),
            "lam": self._lam.copy(),
        }

    def _rear_force(self, samples: Samples, k: int) -> np.ndarray:
        """The rear foot's measured (lambda_x, lambda_y) per sample (k, 2), N (0 in SSP)."""
        force = samples.force
        if force is None:
            raise ValueError("observer.forces: the samples carry no force readings; set "
                             "plant.force_sensors = true (or observer.forces = false)")
        lam = np.asarray(force, dtype=float).reshape(k, -1)[:, 2:4]
        if not np.all(np.isfinite(lam)):
            raise ValueError("Observer.update: samples.force contains NaN or infinity")
        return lam

    # -- model pieces ----------------------------------------------------------------------
    def _d_inv(self, theta: np.ndarray) -> np.ndarray:
        """D_n^-1 per state (n, 5, 5), 1/(kg m^2), symmetrised."""
        n = theta.shape[0]
        d_inv = np.linalg.inv(self.model.D(theta, self._p).reshape(n, N, N))
        return 0.5 * (d_inv + d_inv.transpose(0, 2, 1))

    def _affine(
        self, theta: np.ndarray, dtheta: np.ndarray, phase: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per state (n, 5): nominal acceleration a_n(q) = a_free + M q (rad/s^2) and the DSP
        force lambda_n(q) = lam_free + Lam q (N), for the generalized force q on theta."""
        m, p = self.model, self._p
        n = theta.shape[0]
        d_inv = self._d_inv(theta)
        mm = d_inv.copy()
        a_free = np.empty((n, N))
        lam_free = np.zeros((n, 2))
        lam_q = np.zeros((n, 2, N))
        ssp = phase == 0
        zeros = np.zeros((n, N))
        if ssp.any():
            a_free[ssp] = m.forward_dynamics(theta[ssp], dtheta[ssp], zeros[ssp], p).reshape(-1, N)
        dsp = ~ssp
        if dsp.any():
            acc, lam = m.dsp_dynamics(theta[dsp], dtheta[dsp], zeros[dsp], p)
            a_free[dsp] = acc.reshape(-1, N)
            lam_free[dsp] = lam.reshape(-1, 2)
            j = m.tip_jacobian(theta[dsp], p).reshape(-1, 2, N)
            dj = d_inv[dsp] @ j.transpose(0, 2, 1)  # D^-1 J^T, (k, 5, 2)
            s = j @ dj  # J D^-1 J^T, (k, 2, 2)
            lam_q[dsp] = -np.linalg.solve(s, dj.transpose(0, 2, 1))  # -(J D^-1 J^T)^-1 J D^-1
            corr = dj @ lam_q[dsp]  # D^-1 J^T Lambda
            mm[dsp] = d_inv[dsp] + 0.5 * (corr + corr.transpose(0, 2, 1))
        return a_free, mm, lam_free, lam_q

    def _affine_measured(
        self, theta: np.ndarray, dtheta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per state (n, 5), every phase unconstrained: a_free = D_n^-1 (-H_n theta' - G_n)
        (rad/s^2), M = D_n^-1, and D_n^-1 J^T (n, 5, 2) of the swing/rear tip, which maps the
        rear foot's ground force (N) to accelerations."""
        m, p = self.model, self._p
        n = theta.shape[0]
        d_inv = self._d_inv(theta)
        a_free = m.forward_dynamics(theta, dtheta, np.zeros((n, N)), p).reshape(n, N)
        j = m.tip_jacobian(theta, p).reshape(n, 2, N)
        return a_free, d_inv, d_inv @ j.transpose(0, 2, 1)

    def ground_force(
        self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray, t_hat: np.ndarray
    ) -> np.ndarray:
        """lambda_n (2,) N, the nominal DSP rear-foot force under actuator torques u (N m) plus
        the estimate t_hat (N m, on theta): dsp_dynamics(theta, dtheta, u + R^-T t_hat)[1]."""
        th = np.asarray(theta, dtype=float).reshape(1, N)
        dth = np.asarray(dtheta, dtype=float).reshape(1, N)
        _, _, lam_free, lam_q = self._affine(th, dth, np.ones(1, dtype=int))
        q = R.T @ np.asarray(u, dtype=float) + np.asarray(t_hat, dtype=float)
        return lam_free[0] + lam_q[0] @ q

    def rates(self, theta: np.ndarray) -> np.ndarray:
        """Eigenvalues of c D_n^-1(theta) (5,), 1/s, ascending: the SSP error decay rates."""
        d = self.model.D(np.asarray(theta, dtype=float), self._p)
        return self.c / np.linalg.eigvalsh(d)[::-1]

    # -- the update ------------------------------------------------------------------------
    def _read_forces(self, samples: Samples, k: int, phase: np.ndarray) -> np.ndarray | None:
        """The rear foot's readings (k, 2), N, with ``forces``; else None (the model's)."""
        return self._rear_force(samples, k) if self.forces else None

    def _read(self, samples: Samples) -> tuple | None:
        """The samples of one control interval as arrays (t, theta, dtheta, u, phase, steps,
        lam), checked, with the previous interval's last sample put in front (it opens this
        one); lam the rear foot's readings (None without them). None for no samples."""
        t = np.asarray(samples.t, dtype=float).reshape(-1)
        k = t.shape[0]
        if k == 0:
            return None
        theta = np.asarray(samples.theta, dtype=float).reshape(k, N)
        dtheta = np.asarray(samples.dtheta, dtype=float).reshape(k, N)
        u = np.asarray(samples.u, dtype=float).reshape(k, N)
        phase = np.asarray(samples.phase, dtype=int).reshape(k)
        steps = np.asarray(samples.steps, dtype=int).reshape(k)
        who = f"{type(self).__name__}.update"
        for name, a in (("t", t), ("theta", theta), ("dtheta", dtheta), ("u", u)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{who}: samples.{name} contains NaN or infinity")
        lam = self._read_forces(samples, k, phase)
        if self._last is not None:  # the previous interval's last sample opens this one
            last = self._last
            if lam is not None:
                lam = np.vstack((last["lam_meas"], lam))
            t = np.concatenate(([last["t"]], t))
            theta = np.vstack((last["theta"], theta))
            dtheta = np.vstack((last["dtheta"], dtheta))
            u = np.vstack((last["u"], u))
            phase = np.concatenate(([last["phase"]], phase))
            steps = np.concatenate(([last["steps"]], steps))
        if np.any(np.diff(steps) < 0):
            raise ValueError(f"{who}: samples.steps decreased (call reset())")
        return t, theta, dtheta, u, phase, steps, lam

    def _remember(self, t, theta, dtheta, u, phase, steps, lam) -> None:
        """Keep the interval's last sample: it opens the next one."""
        self._last = {
            "t": float(t[-1]),
            "theta": theta[-1].copy(),
            "dtheta": dtheta[-1].copy(),
            "u": u[-1].copy(),
            "phase": int(phase[-1]),
            "steps": int(steps[-1]),
            "lam_meas": np.zeros(2) if lam is None else lam[-1].copy(),
        }

    def _measured_pieces(self, theta: np.ndarray, dtheta: np.ndarray, lam: np.ndarray,
                         affine: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per sample interval, at the trapezoid mean, every phase unconstrained with the read
        rear force lam (N) as a known external force: a_free (n-1, 5), rad/s^2, and M = D_n^-1
        (n-1, 5, 5). In interval j the reading of sample j+1 is used at both ends. ``affine``:
        :meth:`_affine_measured` at the samples, when the caller has it already."""
        a_free, mm, dj = affine if affine is not None else self._affine_measured(theta, dtheta)
        a_bar = 0.5 * (a_free[:-1] + a_free[1:]) + np.einsum(
            "nij,nj->ni", 0.5 * (dj[:-1] + dj[1:]), lam[1:])
        return a_bar, 0.5 * (mm[:-1] + mm[1:])

    def update(self, samples: Samples) -> np.ndarray:
        """Run the observer over the new sensor samples of one control interval; returns T_hat
        (5,), N m, in the labels of the last sample. The first sample ever seen (after
        construction or :meth:`reset`) starts the observer with T_hat = 0."""
        read = self._read(samples)
        if read is None:
            return self.estimate
        t, theta, dtheta, u, phase, steps, lam_meas = read
        t_hat = self._t_hat.copy()
        n_int = t.shape[0] - 1
        if n_int > 0:
            h = np.diff(t)
            dsteps = np.diff(steps)
            # Interval j: samples j -> j+1, torque u[j+1], model pieces at the trapezoid mean.
            if lam_meas is None:
                a_free, mm, _, _ = self._affine(theta, dtheta, phase)
                a_bar = 0.5 * (a_free[:-1] + a_free[1:])
                m_bar = 0.5 * (mm[:-1] + mm[1:])
            else:  # unconstrained, with the read rear force as a known external force
                a_bar, m_bar = self._measured_pieces(theta, dtheta, lam_meas)
            f = self.c * (
                np.diff(dtheta, axis=0) / np.where(h > 0, h, 1.0)[:, None]
                - a_bar
                - np.einsum("nij,nj->ni", m_bar, u[1:] @ R)
            )
            alpha, v = np.linalg.eigh(self.c * m_bar)
            alpha = np.maximum(alpha, 0.0)
            ha = h[:, None] * alpha
            decay = np.exp(-ha)
            # h phi(h alpha) = (1 - exp(-h alpha)) / alpha, -> h as alpha -> 0
            small = ha < 1e-8
            gain = np.where(small, h[:, None] * (1.0 - 0.5 * ha),
                            -np.expm1(-ha) / np.where(small, 1.0, alpha))
            vt = v.transpose(0, 2, 1)
            e_mat = v @ (decay[:, :, None] * vt)
            w = np.einsum("nij,nj->ni", v @ (gain[:, :, None] * vt), f)
            # a touchdown behind the base foot (DSP without a swap) is an impact too
            rear_td = (phase[:-1] == 0) & (phase[1:] == 1) & (dsteps == 0)
            watch = math.isfinite(self.impulse_rate)
            for j in range(n_int):
                if dsteps[j] > 0:  # touchdown: hold the estimate, swap the labels
                    for _ in range(int(dsteps[j])):
                        t_hat = relabel(None, force=t_hat).force
                elif rear_td[j]:  # hold the estimate over the impact, keep the labels
                    continue
                elif h[j] > 0:
                    # the rate change the model leaves unexplained under u and the estimate:
                    # f / c = dtheta'/h - a_n(R^T u), less M T_hat
                    if watch and np.max(np.abs(h[j] * (f[j] / self.c - m_bar[j] @ t_hat))) \
                            > self.impulse_rate:
                        self.impulses += 1  # an impulse: held, as an impact
                        self.impulse_times.append(float(t[j + 1]))
                        continue
                    t_hat = e_mat[j] @ t_hat + w[j]
        if not np.all(np.isfinite(t_hat)):
            raise FloatingPointError("Observer.update: the estimate became non-finite")
        self._t_hat = t_hat
        self._remember(t, theta, dtheta, u, phase, steps, lam_meas)
        if lam_meas is not None:
            self._lam = lam_meas[-1].copy() if self._last["phase"] == 1 else np.zeros(2)
        elif self._last["phase"] == 1:
            self._lam = self.ground_force(theta[-1], dtheta[-1], u[-1], t_hat)
        else:
            self._lam = np.zeros(2)
        return self.estimate


# -- eq. 35 --------------------------------------------------------------------------------
def inertia_coefficients(params: Params, model: CompiledModel | None = None) -> np.ndarray:
    """p_ij (5, 5), kg m^2: D_n(theta)_ij = p_ij cos(theta_i - theta_j) for i != j in the
    absolute angles (the diagonal is constant), so p = D_n(0). Diagonal set to 0."""
    m = model or load_model()
    p = np.array(m.D(np.zeros(N), params.vector()), dtype=float)
    np.fill_diagonal(p, 0.0)
    return p


def relative_rate_bound(dtheta: np.ndarray) -> np.ndarray:
    """max over samples of |theta'_i - theta'_j| (5, 5), rad/s, from rates (K, 5) (e.g. a walk)."""
    d = np.asarray(dtheta, dtype=float).reshape(-1, N)
    return np.abs(d[:, :, None] - d[:, None, :]).max(axis=0)


def gain_bound(
    params: Params, dtheta_max: float | np.ndarray, model: CompiledModel | None = None
) -> float:
    """Eq. 35: the gain c (same units as c) above which the NDO is stable,
    c > n (n - 1) / 4 * max_{i>j} |p_ij theta'_ij|, n = 5.

    ``dtheta_max`` bounds the relative rates theta'_ij = theta'_i - theta'_j (rad/s): a scalar
    (every pair), a (5,) per-link bound on |theta'_i| (then |theta'_ij| <= b_i + b_j), or a
    (5, 5) pairwise bound (see :func:`relative_rate_bound`).

    Derivation, after ref. [18] (Chen et al.) with this paper's P and L: for a constant
    disturbance e' = -c D^-1 e. With V = e^T D e, V' = e^T D' e - 2 c |e|^2. In absolute angles
    D_ii is constant and D_ij = p_ij cos(theta_i - theta_j), so
    D'_ij = -p_ij sin(theta_i - theta_j) theta'_ij and
    |e^T D' e| <= 2 sum_{i>j} |p_ij theta'_ij| |e_i e_j| <= 2 m (n (n - 1) / 2) |e|^2 / 2
    (|e_i e_j| <= |e|^2 / 2 over the n (n - 1) / 2 pairs, m the max of |p_ij theta'_ij|):
    V' < 0 when 2 c > m n (n - 1) / 2, i.e. c > n (n - 1) / 4 * m.
    """
    b = np.asarray(dtheta_max, dtype=float)
    if b.ndim == 0:
        w = np.full((N, N), float(b))
    elif b.shape == (N,):
        w = np.abs(b)[:, None] + np.abs(b)[None, :]
    elif b.shape == (N, N):
        w = b
    else:
        raise ValueError(f"gain_bound: dtheta_max must be a scalar, (5,) or (5, 5), got {b.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("gain_bound: dtheta_max must be finite and >= 0")
    p = inertia_coefficients(params, model)
    lower = np.tril_indices(N, k=-1)
    worst = float(np.max(np.abs(p[lower] * w[lower])))
    return N * (N - 1) / 4.0 * worst
