"""A disturbance observer that knows its rate sensors' noise: a Kalman filter (``observer.kind
= "kalman"``).

The NDO (observer.py) has one gain for every direction: L = c D_n^-1. Its fast modes
(c / lambda_min(D_n), about 1250 1/s at c 1000) differentiate the measured rates within a
sample, so the noise of one noisy rate (case 3: sigma = 0.32 rad/s per sample on theta3') is
passed through D_n's coupling into every generalized force, hundreds of N m. Yet with the other
four rates exact, only one direction of the disturbance is seen through the noisy rate alone:
the one that accelerates theta3 and nothing else, D_n e3. A Kalman filter weighs each rate by
its noise and finds that split by itself.

State x = (theta', T) in R^10 (plus the friction's K1 and the readings' biases, below): the
rates (rad/s) and the generalized disturbance force on theta (N m), with the nominal model in
between (eq. 25) and T a random walk:

    theta'_k+1 = theta'_k + h (a_free + M (R^T u + T_k)) + w_v,    T_k+1 = T_k + w_T
    y_k = theta'_k + n_k,   n_k ~ N(0, diag(r))

Var(w_T) = q h I (q in (N m)^2/s: how fast the disturbance may move), Var(w_v) = q_v h I,
r (rad/s)^2 per sample and per rate: the sensors' variances, the exact rates given a small
floor (the model's own error, not a sensor's). a_free, M are the NDO's pieces with the rear
foot's force read (``forces``: the feet's sensors) at the trapezoid mean of each sample
interval, u the torque of the interval's end sample (the plant holds it over the interval).

At a touchdown the labels are swapped (the rates and the forces both reverse their order), the
rates restart from the measured post-impact ones with their sensor variance, and the estimate is
held over the impact interval, as the NDO does; a touchdown behind the base foot likewise, with
the labels kept. With the friction's states (below), "held" means the rest T_rest by default:
the fitted friction then follows the restarted rates, and a joint whose rate changes sign at
the impact flips its term by 2 K1 at once. K1 is a random walk fitted to what the model leaves
unexplained, not a physical coefficient (the fit may hold it negative), so that flip may be
hundreds of N m the plant's friction does not make. ``friction_at_impact = "held"`` holds
the whole estimate: the flip is taken into T_rest, and the filter corrects it from the samples
after the impact. Across impacts K1 is then free against T_rest and may drift for seconds;
``k_reversion`` (1/s) makes each K1 state revert to 0 between samples, K1 <- exp(-k h) K1 (an
Ornstein-Uhlenbeck walk instead of a random walk), so it stays able to move fast but not to
drift.

The friction's form (``q_k`` set): the direction D_n e3 is where case 1's disturbance moves
fastest, by the joints' Coulomb friction flipping at each reversal (2 K1 within milliseconds).
With the Coulomb coefficient K1 of each joint as five more states, T = T_rest + R^T
(-K1_j tanh(w_j / s)), w = R theta' the filter's joint rates, a reversal acts through the sign
of the estimated rate and only K1 (a random walk, q_k) and the rest T_rest are estimated. The
viscous part and the constant stay in T_rest.

The base foot's readings (``r_force`` set; the feet's sensors, ``plant.force_sensors``): the
ground's force on the base foot (Fx, Fy) and the ankle torque tau1 the sole transmits are
measurements too. The nominal model predicts them from its accelerations under the estimate:
the whole-body reaction is linear in theta'' (``base_reaction``), theta'' is affine in T, and
tau1 = u1 + sum(T), the ankle's share of T (the rows of R^-T T sum to the moment about the
ankle). So each sample adds three rows to H, linear in T (and K1). They see the disturbance
without differentiating a rate: the torso's acceleration D_n e3, which only the noisy theta3'
shows among the rates, moves the whole body's momentum and so Fx, Fy and tau1. A robot that is
not the model gives readings the model does not predict (case 1's 50 % heavier links: about
400 N more weight on the foot), so each reading carries a bias, three more states, a random
walk (``q_bias``); ``r_force`` is the readings' variance beyond that bias, the model's fast
error in them, not the sensors' (which are exact in this plant).

A heavier robot's readings differ from the model's by more than a bias: its whole body's
momentum rate and moment are larger in proportion. With ``q_scale`` the readings are
(1 + kappa) times the model's (the reaction with the rear foot's read force added back, which
the plant carries whatever the robot's mass), plus the bias: kappa, one more state (a random
walk, q_scale), is the robot's mass over the model's, minus 1, as the readings see it.

The filter also gives the rates it estimates (``rates_estimate``): the model's motion under the
estimate between samples, pulled to each reading by its noise; the controller may read those
instead of a low-pass of the noisy rate (``controller.estimate.observer_rates``).

Why written here: the filter's model is the compiled biped's, frozen per sensor sample, with
the legs' relabelling and the impacts in it; a general Kalman library would only do the
few lines of matrix algebra below.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from biped_codegen.compiled import CompiledModel
from biped_codegen.joints import R
from biped_codegen.observer import Observer
from biped_codegen.params import Params
from biped_codegen.types import Samples

N = 5
#: The prior standard deviation of the disturbance at the first sample, N m.
T0_STD = 300.0
#: What ``observer.kind = "kalman"`` accepts besides the NDO's keys, and their meaning.
KEYS = {
    "q": "the disturbance's random-walk intensity, (N m)^2/s, >= 0",
    "r": "the five rates' variances per sample, (rad/s)^2, each > 0",
    "q_v": "the rates' own model noise, (rad/s^2)^2 s, >= 0",
    "q_k": "the friction's K1 per joint as states, its random walk in (N m)^2/s, >= 0 "
           "(absent: not modelled)",
    "k_std": "the K1 states' prior standard deviation, N m, > 0",
    "smoothing": "the Coulomb sign's tanh width, rad/s, > 0",
    "r_force": "the base foot's readings as measurements: the variances of (Fx, Fy) in N^2 "
               "and of the ankle torque tau1 in (N m)^2, each > 0 (absent: not read)",
    "q_bias": "the readings' biases (the model's error in them) as a random walk, N^2/s and "
              "(N m)^2/s, >= 0",
    "friction_at_impact": "with q_k: at an impact, \"rates\" (the fitted friction follows the "
                          "rates the filter restarts from) or \"held\" (the whole estimate "
                          "held, the fitted friction's jump taken into the rest)",
    "k_reversion": "with q_k: the rate at which the K1 states revert to 0 between samples, "
                   "1/s, >= 0 (0: a random walk)",
    "q_scale": "with r_force: the readings' scale (the robot's mass over the model's, minus 1) "
               "as a state, its random walk in 1/s, >= 0 (absent: not modelled)",
}
#: The prior standard deviation of the force readings' biases at the first sample, N and N m.
BIAS0_STD = 300.0
#: The prior standard deviation of the readings' scale kappa at the first sample.
SCALE0_STD = 0.5


def _number(key: str, v: Any, positive: bool) -> float:
    """A finite number (> 0 or >= 0); ValueError names ``observer.<key>``."""
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer) \
            or not math.isfinite(v) or (v <= 0 if positive else v < 0):
        raise ValueError(f"observer.{key}: expected {KEYS[key]}; got {v!r}")
    return float(v)


#: ``observer.friction_at_impact``'s values.
FRICTION_AT_IMPACT = ("rates", "held")


def _friction_at_impact(v: Any) -> str:
    """``observer.friction_at_impact`` checked; ValueError names the key."""
    if v not in FRICTION_AT_IMPACT:
        raise ValueError(f"observer.friction_at_impact: expected \"rates\" or \"held\" "
                         f"({KEYS['friction_at_impact']}); got {v!r}")
    return v


def check_table(table: dict[str, Any]) -> None:
    """The ``[observer]`` keys of :data:`KEYS` in ``table`` checked without building the
    filter (scenario loading); ValueError names the key."""
    for key in ("q", "q_v", "q_k", "k_reversion"):
        if table.get(key) is not None:
            _number(key, table[key], positive=False)
    for key in ("k_std", "smoothing"):
        if key in table:
            _number(key, table[key], positive=True)
    if "r" in table:
        _rates_variances(table["r"])
    if table.get("r_force") is not None:
        _force_variances(table["r_force"])
    if "q_bias" in table:
        _number("q_bias", table["q_bias"], positive=False)
    if table.get("q_scale") is not None:
        _number("q_scale", table["q_scale"], positive=False)
        if table.get("r_force") is None:
            raise ValueError("observer.q_scale: the scale multiplies the base foot's readings; "
                             "set observer.r_force too (or leave q_scale out)")
    if _friction_at_impact(table.get("friction_at_impact", "rates")) == "held" \
            and table.get("q_k") is None:
        raise ValueError("observer.friction_at_impact: \"held\" holds the fitted friction's "
                         "term, which only observer.q_k models; set q_k too (or leave "
                         "friction_at_impact out)")
    if table.get("k_reversion") and table.get("q_k") is None:
        raise ValueError("observer.k_reversion: it acts on the K1 states, which only "
                         "observer.q_k models; set q_k too (or leave k_reversion out)")
    if table.get("forces", True) is not True:
        raise ValueError("observer.forces: observer.kind = 'kalman' needs true (it reads the "
                         f"rear foot's force in double support); got {table['forces']!r}")


def _rates_variances(r: Any) -> np.ndarray:
    """The five rate variances (5,), (rad/s)^2; ValueError names ``observer.r``."""
    if isinstance(r, str) or not hasattr(r, "__len__") or len(r) != N:
        raise ValueError(f"observer.r: expected {KEYS['r']} (a list of five); got {r!r}")
    return np.array([_number("r", x, positive=True) for x in r])


def _force_variances(r: Any) -> np.ndarray:
    """The base foot's three reading variances (3,): (Fx, Fy) N^2, tau1 (N m)^2; ValueError
    names ``observer.r_force``."""
    if isinstance(r, str) or not hasattr(r, "__len__") or len(r) != 3:
        raise ValueError(f"observer.r_force: expected {KEYS['r_force']} (a list of three); "
                         f"got {r!r}")
    return np.array([_number("r_force", x, positive=True) for x in r])


class KalmanObserver(Observer):
    """Kalman-filter disturbance observer on the nominal model ``params`` (module docstring;
    the arguments are :data:`KEYS`). In double support it reads the rear foot's force
    (``forces`` must be true); samples of single support may come without readings. Same
    interface as :class:`Observer`, plus :attr:`rates_estimate` and :attr:`friction_k1`."""

    def __init__(self, params: Params, q: float = 1e4, r: Any = (1e-6,) * 5,
                 q_v: float = 0.0, q_k: float | None = None, k_std: float = 50.0,
                 smoothing: float = 0.05, r_force: Any = None, q_bias: float = 1e4,
                 q_scale: float | None = None, model: CompiledModel | None = None,
                 forces: bool = True, friction_at_impact: str = "rates",
                 k_reversion: float = 0.0) -> None:
        check_table({"forces": forces, "r_force": r_force, "q_scale": q_scale, "q_k": q_k,
                     "friction_at_impact": friction_at_impact, "k_reversion": k_reversion})
        #: at an impact: "rates" (the fitted friction follows the restarted rates) or "held"
        self.friction_at_impact = friction_at_impact
        self.k_reversion = _number("k_reversion", k_reversion, positive=False)
        super().__init__(params, c=1.0, model=model, forces=True)
        r = _rates_variances(r)
        self.q = _number("q", q, positive=False)
        self.q_v = _number("q_v", q_v, positive=False)
        self.r = r
        #: the Coulomb friction's K1 per joint as states (N m), random walk q_k (N m)^2/s;
        #: None: not modelled (the friction is all in T)
        self.q_k = None if q_k is None else _number("q_k", q_k, positive=False)
        self.k_std = _number("k_std", k_std, positive=True)
        self.smoothing = _number("smoothing", smoothing, positive=True)
        #: the base foot's (Fx, Fy, tau1) readings' variances (3,), or None: not read
        self.r_force = None if r_force is None else _force_variances(r_force)
        self.q_bias = _number("q_bias", q_bias, positive=False)
        #: the readings' scale kappa as a state, its random walk (1/s); None: not modelled
        self.q_scale = None if q_scale is None else float(q_scale)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._v = np.zeros(N)
        self._k = np.zeros(N)  # K1 per joint, N m
        self._b = np.zeros(3)  # the readings' biases (Fx, Fy N; tau1 N m)
        self._last_reading = np.zeros(3)
        self._kappa = 0.0  # the readings' scale minus 1
        self._cov: np.ndarray | None = None

    @property
    def n_state(self) -> int:
        """The filter's state size: 10, plus 5 with the friction's K1, plus 3 with the base
        foot's readings (their biases), plus 1 with their scale."""
        return 2 * N + (N if self.q_k is not None else 0) + (3 if self._reads_force else 0) \
            + (1 if self.q_scale is not None else 0)

    @property
    def _reads_force(self) -> bool:
        return self.r_force is not None

    @property
    def force_bias(self) -> np.ndarray:
        """The base foot's readings' estimated biases (Fx, Fy N; tau1 N m): what the readings
        carry beyond the nominal model under the estimate (zeros when not read)."""
        return self._b.copy()

    @property
    def force_scale(self) -> float:
        """The base foot's readings over the model's, 1 + kappa (1.0 when not modelled)."""
        return 1.0 + self._kappa

    @property
    def friction_k1(self) -> np.ndarray:
        """The Coulomb friction K1 per joint (5,), N m (zeros when not modelled)."""
        return self._k.copy()

    def _friction(self, v: np.ndarray) -> np.ndarray:
        """The regressor: generalized force on theta per unit K1 of each joint (5, 5)."""
        y = -np.tanh((R @ v) / self.smoothing)
        return R.T * y[None, :]

    @property
    def estimate(self) -> np.ndarray:
        """T_hat (5,), N m: the estimate's rest plus, when modelled, the fitted friction at
        the filter's rates."""
        if self.q_k is None:
            return self._t_hat.copy()
        return self._t_hat + self._friction(self._v) @ self._k

    def _rear_force(self, samples: Samples, k: int) -> np.ndarray:
        if samples.force is None:
            raise ValueError("observer.kind = 'kalman': the samples carry no force readings, "
                             "and in double support the filter reads the rear foot's; set "
                             "plant.force_sensors = true")
        return super()._rear_force(samples, k)

    @property
    def psi(self) -> np.ndarray:
        """The NDO's auxiliary state has no counterpart here: the estimate itself (5,), N m."""
        return self.estimate

    @property
    def state(self) -> dict[str, Any]:
        """Plain data for logging: t (s), steps, phase, kind, the estimate (N m), the filter's
        rates (rad/s), the K1 states (N m), the base foot's readings' biases (N, N m) and
        scale, and the rear foot's read force lambda (N)."""
        last = self._last
        return {
            "t": None if last is None else last["t"],
            "steps": None if last is None else last["steps"],
            "phase": None if last is None else last["phase"],
            "kind": "kalman",
            "estimate": self.estimate,
            "dtheta": self.rates_estimate,
            "k1": self.friction_k1,
            "force_bias": self.force_bias,
            "force_scale": self.force_scale,
            "lam": self._lam.copy(),
        }

    def rates(self, theta: np.ndarray) -> np.ndarray:
        """The NDO's error decay rates; the filter's gain is not fixed."""
        raise NotImplementedError("KalmanObserver.rates: the filter has no fixed gain c; its "
                                  "gain follows the covariance (kalman_observer.py)")

    @property
    def rates_estimate(self) -> np.ndarray:
        """The filter's rates at the last sample (5,), rad/s (zeros before any sample)."""
        return self._v.copy()

    def _base_readings(self, samples: Samples) -> np.ndarray:
        """The base foot's (Fx, Fy) (N) and ankle torque tau1 (N m) per sample (k, 3)."""
        if samples.force is None:
            raise ValueError("observer.r_force: the filter reads the base foot's force and "
                             "ankle torque, and the samples carry no force readings; set "
                             "plant.force_sensors = true (or leave r_force out)")
        reading = np.asarray(samples.force, dtype=float).reshape(-1, 5)[:, [0, 1, 4]]
        if not np.all(np.isfinite(reading)):
            raise ValueError("KalmanObserver.update: samples.force contains NaN or infinity")
        return reading

    def _read_forces(self, samples: Samples, k: int, phase: np.ndarray) -> np.ndarray:
        if self._reads_force:
            self._base_readings(samples)  # a missing reading named by its key
            return self._rear_force(samples, k)
        if samples.force is None and not np.any(phase == 1):
            return np.zeros((k, 2))  # single support: no rear foot, nothing to read
        return self._rear_force(samples, k)

    def update(self, samples: Samples) -> np.ndarray:
        """Filter the new sensor samples of one control interval; returns T_hat (5,), N m,
        in the labels of the last sample. The first sample ever seen starts the filter at the
        read rates with T_hat = 0 (prior std T0_STD) and K1 = 0 (prior std k_std)."""
        first = self._last is None
        read = self._read(samples)
        if read is None:
            return self.estimate
        t, theta, dtheta, u, phase, steps, lam = read
        if first:  # the rates as read, no disturbance yet
            self._v = dtheta[0].copy()
            diag = [self.r, np.full(N, T0_STD ** 2)]
            if self.q_k is not None:
                diag.append(np.full(N, self.k_std ** 2))
            if self._reads_force:
                diag.append(np.full(3, BIAS0_STD ** 2))
            if self.q_scale is not None:
                diag.append([SCALE0_STD ** 2])
            self._cov = np.diag(np.concatenate(diag))
            self._t_hat = np.zeros(N)
        reading = None
        if self._reads_force:
            reading = self._base_readings(samples)
            if not first:  # the previous interval's last sample opens this one
                reading = np.vstack((self._last_reading, reading))
        if t.shape[0] > 1:
            affine = self._affine_measured(theta, dtheta)
            a_bar, m_bar = self._measured_pieces(theta, dtheta, lam, affine)
            base = None if reading is None else (
                self._base_pieces(theta, dtheta, u, lam, affine) + (reading, lam))
            self._filter(t, dtheta, u, phase, steps, a_bar, m_bar, base)
        if reading is not None:
            self._last_reading = reading[-1].copy()
        if not np.all(np.isfinite(self._t_hat)):
            raise FloatingPointError("KalmanObserver.update: the estimate became non-finite")
        self._remember(t, theta, dtheta, u, phase, steps, lam)
        self._lam = lam[-1].copy() if self._last["phase"] == 1 else np.zeros(2)
        return self.estimate

    def _base_pieces(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray,
                     lam: np.ndarray, affine: tuple) -> tuple[np.ndarray, np.ndarray]:
        """The base foot's readings (Fx, Fy N, tau1 N m) the nominal model predicts at each
        sample, affine in the disturbance: c (n, 3) + G (n, 3, 5) T, with the rear foot's
        read force lam (N), the sample's torque u (N m) and ``affine``, the samples'
        :meth:`_affine_measured`. The reaction is linear in the accelerations, which are
        affine in T; tau1 = u1 + the sum of T (the ankle's share)."""
        n = theta.shape[0]
        a_free, mm, dj = affine
        acc0 = a_free + np.einsum("nij,nj->ni", dj, lam) + np.einsum(
            "nij,nj->ni", mm, u @ R)  # u @ R: (R^T u) per row
        m, p = self.model, self._p
        f_zero = np.asarray(m.base_reaction(theta, dtheta, np.zeros((n, N)), p, lam),
                            dtype=float).reshape(n, 2)
        b = np.empty((n, 2, N))  # d reaction / d theta''_i
        for i in range(N):
            e = np.zeros((n, N))
            e[:, i] = 1.0
            b[:, :, i] = np.asarray(m.base_reaction(theta, dtheta, e, p, lam),
                                    dtype=float).reshape(n, 2) - f_zero
        c = np.empty((n, 3))
        c[:, :2] = f_zero + np.einsum("nki,ni->nk", b, acc0)
        c[:, 2] = u[:, 0]
        g = np.empty((n, 3, N))
        g[:, :2] = b @ mm
        g[:, 2] = 1.0
        return c, g

    def _filter(self, t, dtheta, u, phase, steps, a_bar, m_bar, base=None) -> None:
        """The predict / update recursion over the sample intervals; ``base`` = (c, G,
        reading, lam) of :meth:`_base_pieces`, the readings and the rear foot's, or None."""
        v, t_hat, kf, cov = self._v, self._t_hat, self._k, self._cov
        b, kap = self._b, self._kappa
        scaled = base is not None and self.q_scale is not None
        n = self.n_state
        nk = 2 * N + (N if self.q_k is not None else 0)  # where the biases start
        r_mat = np.diag(self.r)
        qd = np.zeros(n)
        qd[:N] = self.q_v
        qd[N:2 * N] = self.q
        if self.q_k is not None:
            qd[2 * N:nk] = self.q_k
        if base is not None:
            qd[nk:nk + 3] = self.q_bias
            if scaled:
                qd[nk + 3] = self.q_scale
            r_all = np.diag(np.concatenate((self.r, self.r_force)))
        rev = np.arange(N)[::-1]
        for j in range(t.shape[0] - 1):
            h = t[j + 1] - t[j]
            if steps[j + 1] != steps[j] or (phase[j] == 0 and phase[j + 1] == 1) or h <= 0:
                # an impact: a touchdown swaps the labels; the estimate is held, the rates
                # restart from the reading
                hold_all = self.q_k is not None and self.friction_at_impact == "held"
                if hold_all:  # the whole estimate, the fitted friction's term included
                    total = t_hat + self._friction(v) @ kf
                for _ in range(int(steps[j + 1] - steps[j])):
                    t_hat = t_hat[rev].copy()
                    if hold_all:
                        total = total[rev].copy()
                    idx = np.arange(n)
                    idx[N:2 * N] = N + rev
                    cov = cov[np.ix_(idx, idx)]
                v = np.array(dtheta[j + 1], dtype=float)
                if hold_all:
                    t_hat = total - self._friction(v) @ kf
                cov[:N, :] = 0.0
                cov[:, :N] = 0.0
                cov[:N, :N] = r_mat
                continue
            hm = h * m_bar[j]
            f = np.zeros((N, n))  # d v_next / d state, besides the identity on v
            f[:, N:2 * N] = hm
            gen = R.T @ u[j + 1] + t_hat
            if self.q_k is not None:
                y = self._friction(v)
                f[:, 2 * N:nk] = hm @ y
                gen = gen + y @ kf
            v = v + h * a_bar[j] + hm @ gen
            if self.q_k is not None and self.k_reversion > 0.0:
                # K1 reverts to 0: F = I + [f on the v rows], with decay on K1's diagonal
                decay = math.exp(-self.k_reversion * h)
                kf = decay * kf
                full = np.eye(n)
                full[:N, :] += f
                full[2 * N:nk, 2 * N:nk] *= decay
                cov = full @ cov @ full.T
            else:
                # P <- F P F^T + Q with F = I + [f on the v rows]
                fp = f @ cov  # (5, n)
                cov = cov.copy()
                cov[:N, :] += fp
                cov[:, :N] += fp.T
                cov[:N, :N] += fp @ f.T
            cov[np.diag_indices(n)] += qd * h
            if base is None:  # the reading of every rate: H = [I 0]
                s_mat = cov[:N, :N] + r_mat
                gain = np.linalg.solve(s_mat, cov[:N, :]).T  # (n, 5)
                innov = dtheta[j + 1] - v
                hp = cov[:N, :]
            else:  # and the base foot's readings: (1 + kappa) (c + G (T + Y K1) + l) - l + b
                c, g, reading = base[0][j + 1], base[1][j + 1], base[2][j + 1]
                rear = np.concatenate((base[3][j + 1], [0.0]))  # l: the rear foot's force
                hmat = np.zeros((N + 3, n))
                hmat[:N, :N] = np.eye(N)
                hmat[N:, N:2 * N] = (1.0 + kap) * g
                t_eff = t_hat
                if self.q_k is not None:
                    y = self._friction(v)
                    hmat[N:, 2 * N:nk] = (1.0 + kap) * g @ y
                    t_eff = t_hat + y @ kf
                hmat[N:, nk:nk + 3] = np.eye(3)
                model = c + g @ t_eff + rear
                if scaled:
                    hmat[N:, nk + 3] = model
                hp = hmat @ cov
                s_mat = hp @ hmat.T + r_all
                gain = np.linalg.solve(s_mat, hp).T  # (n, 8)
                innov = np.concatenate((dtheta[j + 1] - v,
                                        reading - (1.0 + kap) * model + rear - b))
            dx = gain @ innov
            v = v + dx[:N]
            t_hat = t_hat + dx[N:2 * N]
            if self.q_k is not None:
                kf = kf + dx[2 * N:nk]
            if base is not None:
                b = b + dx[nk:nk + 3]
            if scaled:
                kap = kap + dx[nk + 3]
            cov = cov - gain @ hp
            cov = 0.5 * (cov + cov.T)
        self._v, self._t_hat, self._k, self._cov, self._b = v, t_hat, kf, cov, b
        self._kappa = kap
