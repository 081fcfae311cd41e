"""The plant: a hybrid walking simulator (SSP, impact, DSP, lift-off) with disturbances.

One control interval (default 20 ms, torques held) is integrated by fixed-step RK4 sub-steps
(default 1/3 ms) inside one compiled call per 60 sub-steps. (At 0.5 ms a fast passive fall
drifted 1.8e-7 of max K in energy over 1 s, at 1/3 ms about 4e-8.) Events are located inside a
sub-step by bisection on the step size (to ``event_tol``):

* touchdown: the swing tip reaches the ground moving down, ahead of the base foot; eq. 5 is
  applied, the legs are relabelled (:func:`biped_codegen.relabel.relabel`) and DSP begins with
  the new leading foot as base and the old base as the constrained rear foot;
* lift-off: in DSP when the controller asks (at the start of an interval) or when the rear
  foot's vertical reaction reaches zero; SSP continues with the rear leg swinging.

The impact (``PlantConfig.impact``): "pinned" (default) is eq. 5, the old base foot held
whatever impulse that takes. "unilateral" (:mod:`biped_codegen.impact`) holds it only if the
ground pushes it (case A, as eq. 5); else it is released (case B: only the landing foot held,
zero impulse at the other). A released foot moves up and carries no load, so it is no
support: the plant goes to SSP on the landed foot at once (the legs swap labels and ``steps``
grows, also when the landed foot is behind; events "touchdown" or "rear-touchdown" with
``relabelled``, then "lift-off" with cause "released at impact"), and where the released foot
comes back to the ground it lands (no clearance or 3 mm depth first). A foot that would leave
slower than g h / 2 is held (it would be back within a sub-step). Impact events record the
case and the impulses.

In DSP the constraint is kept by Baumgarte stabilisation inside the compiled step
(J theta'' = -Jdot theta' - 2a J theta' - a^2 (tip - contact), a = ``baumgarte`` 1/s), which
holds the drift of the rear foot far below 1e-6 m (see the tests).

A state that goes non-finite (e.g. after a push of 1e9 rad/s) ends the run as a :class:`Fall`
with reason "diverged" at the last finite sub-step, with or without the fall criteria (they are
not asked of the chunk that overflowed: its finite part is already far from physical). The
run's log and samples hold finite states only.

Contact checks (``PlantConfig.contact_check``; tolerances: the module constants below). At
every sub-step, for each foot on the ground: "lift" (normal force below
:data:`LIFT_MIN_NORMAL_N`), "slip" (|tangential| > :data:`CONE_FACTOR` mu max(normal, 0)),
"cop" (the base foot's stance-ankle torque tau1 outside [-(toe + m) Fy+, (heel + m) Fy+], i.e.
the CoP -tau1/Fy outside [-heel - m, toe + m], m = :data:`COP_MARGIN_M`, Fy+ = max(Fy, 0): a
sole without load transmits no torque); in SSP "penetration" (the swing tip below
-:data:`PENETRATION_DEPTH_M`); at every impact "impact" (:func:`impact_flags`; pinned: at the
landing foot and at the foot already on the ground, normal impulse < 0 or outside the cone;
unilateral: only what the ground cannot give). tau1 = u1 + the ankle's share
of the constant torque and of the friction: for a generalized force Q on theta it is the joint
torque (R^-T Q)_1 = sum(Q). The rear foot of DSP is a point (its ankle passive, its CoP at the
ankle). "ideal" (default) is the plant as it was: it counts episodes (a run of consecutive
violating sub-steps of one kind at one foot) and records each one's time; "strict" ends the run
at the first as a :class:`Fall` ("contact lift at the base foot (...)"), and refuses a
controller's lift-off while the rear foot carries more than :data:`LIFTOFF_MAX_REAR_LOAD_N`
(DSP continues; counted in ``liftoff_refusals``).

A computation delay (``PlantConfig.delay_s``, a whole number of sub-steps): the torques passed
to :meth:`Plant.step` at t apply from t + delay, the ones before are held until then (a queue:
delays longer than an interval work too). A sensor-rate inner loop is not delayed: its output
minus the newest command is added to the command in force (e.g. the observer's cancellation
acts at once on the torques still held). A controller's lift-off request is not delayed.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from biped_codegen.compiled import CompiledModel, load_model
from biped_codegen.disturbances import Disturbance, combined_friction
from biped_codegen.impact import (
    IMPACT_MODELS,
    RELEASE_MIN_NORMAL_VELOCITY_MPS,
    ImpactResult,
    pinned_impact,
    unilateral_impact,
)
from biped_codegen.joints import generalized_force
from biped_codegen.log import Log
from biped_codegen.params import Params, default_params
from biped_codegen.relabel import relabel, relabel_held
from biped_codegen.types import POINT_INDEX, Measurement, Phase, Samples

#: "lift": a foot on the ground needs a normal force >= this, N.
LIFT_MIN_NORMAL_N = -1.0
#: "slip" and "impact": |tangential| <= CONE_FACTOR * mu * normal (force or impulse).
CONE_FACTOR = 1.01
#: "cop": the base foot's CoP within [-heel - COP_MARGIN_M, toe + COP_MARGIN_M], m.
COP_MARGIN_M = 1e-3
#: "impact": every impact impulse's normal part >= this, N s.
IMPACT_MIN_NORMAL_NS = 0.0
#: "penetration": the swing tip never below -PENETRATION_DEPTH_M, m.
PENETRATION_DEPTH_M = 1e-3
#: strict: a lift-off request while the rear foot carries more than this is refused, N.
LIFTOFF_MAX_REAR_LOAD_N = 1.0
#: The kinds of contact violation, in the order a fall names them when several coincide.
CONTACT_KINDS: tuple[str, ...] = ("lift", "slip", "cop", "impact", "penetration")
#: PlantConfig choices.
ENGINES: tuple[str, ...] = ("hybrid", "mujoco")
CONTACT_CHECKS: tuple[str, ...] = ("ideal", "strict")


def force_violations(ft: np.ndarray, fn: np.ndarray, mu: float) -> dict[str, np.ndarray]:
    """"lift" and "slip" masks of contact forces (tangential ``ft``, normal ``fn``, N)."""
    ft, fn = np.asarray(ft, dtype=float), np.asarray(fn, dtype=float)
    return {"lift": fn < LIFT_MIN_NORMAL_N,
            "slip": np.abs(ft) > CONE_FACTOR * mu * np.maximum(fn, 0.0)}


def cop_violation(tau1: np.ndarray, fy: np.ndarray, heel: float, toe: float) -> np.ndarray:
    """"cop" mask: the ankle torque tau1 (N m) outside what the sole transmits at the normal
    force fy (N): -(toe + m) Fy+ <= tau1 <= (heel + m) Fy+ (m = COP_MARGIN_M, Fy+ = max(Fy, 0);
    the CoP -tau1/Fy lies on [-heel - m, toe + m])."""
    tau1, fy = np.asarray(tau1, dtype=float), np.maximum(np.asarray(fy, dtype=float), 0.0)
    return (tau1 < -(toe + COP_MARGIN_M) * fy) | (tau1 > (heel + COP_MARGIN_M) * fy)


def impact_violation(impulse: np.ndarray, mu: float) -> bool:
    """An impact impulse (tangential, normal; N s) with a negative normal part or outside the
    cone."""
    it, inn = float(impulse[0]), float(impulse[1])
    return inn < IMPACT_MIN_NORMAL_NS or abs(it) > CONE_FACTOR * mu * max(inn, 0.0)


def impact_flags(res: ImpactResult, mu: float) -> list[tuple[str, str]]:
    """The "impact" violations of an impact, as (foot, what) pairs, "landing" first.

    Pinned (eq. 5): the landing impulse and the pinned base foot's impulse, each with a
    negative normal part or outside the cone. Unilateral: only what the ground cannot give:
    the landing impulse so; a held base foot's impulse outside the cone, or negative where
    released it would move into the ground (``feasible`` False; a slow release is not
    flagged: its impulse stands for bounces the ground can give); a released foot moving
    into the ground."""
    def impulse(imp: np.ndarray) -> str:
        return f"impulse ({imp[0]:.4g}, {imp[1]:.4g}) N s, mu = {mu:g}"

    bad = []
    if impact_violation(res.landing_impulse, mu):
        bad.append(("landing", impulse(res.landing_impulse)))
    if res.case == "pinned" or (res.case == "held" and not res.slow_release):
        if impact_violation(res.base_impulse, mu):
            what = impulse(res.base_impulse)
            if not res.feasible and res.release_velocity is not None:
                v = res.release_velocity
                what += f"; released it would move into the ground at ({v[0]:.4g}, {v[1]:.4g}) m/s"
            bad.append(("base", what))
    elif res.case == "released" and res.base_velocity[1] < -RELEASE_MIN_NORMAL_VELOCITY_MPS:
        v = res.base_velocity
        bad.append(("base", f"released, moving into the ground at ({v[0]:.4g}, {v[1]:.4g}) m/s"))
    return bad


def _check_choice(key: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"plant.{key}: expected one of {', '.join(map(repr, choices))}, "
                         f"got {value!r}")


def _check_number(key: str, value: object, lo: float, lo_open: bool = False) -> None:
    ok = (not isinstance(value, bool) and isinstance(value, int | float)
          and math.isfinite(value) and (value > lo if lo_open else value >= lo))
    if not ok:
        raise ValueError(f"plant.{key}: expected a finite number {'>' if lo_open else '>='} "
                         f"{lo:g}, got {value!r}")


# Columns of the points array.
_KNEE1, _HIP, _TOP, _KNEE2, _TIP, _COM = (
    POINT_INDEX[k] for k in ("knee1", "hip", "torso_top", "knee2", "swing_tip", "com")
)
#: The (kind, foot) pairs checked at sub-steps; "impact" is checked at impacts.
_SUBSTEP_CHECKS = (("lift", "base"), ("slip", "base"), ("cop", "base"), ("lift", "rear"),
                   ("slip", "rear"), ("penetration", "swing"))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in a 1-D mask."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate(([idx[0]], idx[breaks + 1]))
    ends = np.concatenate((idx[breaks], [idx[-1]]))
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def concat_samples(parts: list[Samples]) -> Samples:
    """One Samples from consecutive single samples."""
    if not parts:
        return Samples(np.zeros(0), np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 5)),
                       np.zeros(0, dtype=int), np.zeros(0, dtype=int))
    force = None if any(p.force is None for p in parts) else np.concatenate(
        [p.force for p in parts])
    return Samples(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("t", "theta", "dtheta", "u", "phase", "steps")), force=force)


#: Settings only the hybrid plant has, with their defaults (MuJoCo resolves contacts and
#: impacts itself; another value is refused with plant.engine = "mujoco").
HYBRID_ONLY: dict[str, object] = {"impact": "pinned", "event_samples": False}


@dataclass(frozen=True)
class PlantConfig:
    """Integration, event and validity settings (SI units)."""

    dt: float = 0.02  # control interval, torques held (zero-order hold)
    substeps: int = 60  # RK4 sub-steps per interval (h = dt / substeps = 1/3 ms)
    sample_every: int = 3  # sub-steps per sensor sample (1 kHz at the defaults)
    contacts: bool = True  # touchdown / lift-off events
    falls: bool = True  # stop at a fall (a non-finite state always ends the run, "diverged")
    baumgarte: float = 20.0  # DSP constraint stabilisation rate a, 1/s
    event_tol: float = 1e-9  # event time tolerance, s
    mu: float = 0.8  # the ground's friction coefficient: limits the contact checks
    reaction_slack: float = 1.0  # N: vertical reaction may dip this far below 0 (numerics)
    negative_force_time: float = 0.05  # s of negative contact force that count as a fall
    fall_hip_height: float = 0.5  # m
    fall_torso_deg: float = 45.0
    fall_scuff_depth: float = 0.02  # m: a swing tip this far below the ground is a fall (trip)
    rear_touchdown: bool = True  # a swing foot landing behind the base foot starts DSP
    # without swapping the legs (stopping), once it has been lifted above touchdown_clearance
    touchdown_clearance: float = 0.005  # m
    rear_contact_depth: float = 0.003  # m: a tip behind the base foot that sinks this far
    # below the height it lifted off from (<= 0) without having cleared touchdown_clearance (a
    # foot pushed back down right after a lift-off) touches down there, instead of sinking
    # through the ground
    engine: str = "hybrid"  # "hybrid" (this plant) or "mujoco" (biped_codegen.mujoco_plant)
    contact_check: str = "ideal"  # "ideal": violations counted; "strict": the first ends the
    # run as a fall, and the ground may refuse a lift-off
    delay_s: float = 0.0  # computation delay: NMPC torques apply from t + delay, s (a whole
    # number of sub-steps h, any length; the inner loop is not delayed)
    impact: str = "pinned"  # the touchdown impact of this plant: "pinned" (eq. 5: the old base
    # foot held whatever impulse that takes) or "unilateral" (the old base foot held if the
    # ground pushes it, else released: biped_codegen.impact); MuJoCo's contacts are its own
    event_samples: bool = False  # with an inner loop: one more sensor sample at each contact
    # event (touchdown, rear touchdown, lift-off), so the inner loop reads the post-event state
    # at the event instead of at the next 1 kHz sample (an event-triggered control step)
    force_sensors: bool = False  # the feet's force/torque sensors: every sensor sample carries
    # the ground's forces on the feet and the base sole's ankle torque (Samples.force)
    mujoco_timestep: float = 0.0005  # s, the MuJoCo plant's integration step
    foot_mass: float = 0.1  # kg, each foot body of the MuJoCo plant (the paper's: massless)

    def __post_init__(self) -> None:
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"PlantConfig.dt must be > 0, got {self.dt}")
        if self.substeps < 1 or self.sample_every < 1 or self.substeps % self.sample_every:
            raise ValueError("PlantConfig.substeps must be a positive multiple of sample_every")
        if not (self.rear_contact_depth > 0 and math.isfinite(self.rear_contact_depth)):
            raise ValueError(f"PlantConfig.rear_contact_depth must be > 0, got "
                             f"{self.rear_contact_depth}")
        for name in ("contacts", "falls", "rear_touchdown", "event_samples", "force_sensors"):
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise ValueError(f"plant.{name}: expected true or false, got {value!r}")
        _check_choice("engine", self.engine, ENGINES)
        _check_choice("contact_check", self.contact_check, CONTACT_CHECKS)
        _check_choice("impact", self.impact, IMPACT_MODELS)
        if self.engine == "mujoco":  # hybrid-plant settings: MuJoCo resolves contacts itself
            for key, default in HYBRID_ONLY.items():
                if getattr(self, key) != default:
                    raise ValueError(f"plant.{key}: a setting of the hybrid plant (MuJoCo "
                                     f"resolves contacts and impacts itself); leave it at "
                                     f"{default!r} with plant.engine = 'mujoco', got "
                                     f"{getattr(self, key)!r}")
        _check_number("mu", self.mu, 0.0)
        _check_number("delay_s", self.delay_s, 0.0)
        n = self.delay_s / self.h
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"plant.delay_s: must be a whole number of sub-steps h = dt / "
                             f"substeps = {self.h * 1e3:.6g} ms, got {self.delay_s} s")
        _check_number("mujoco_timestep", self.mujoco_timestep, 0.0, lo_open=True)
        if self.mujoco_timestep > self.dt:
            raise ValueError(f"plant.mujoco_timestep: must be <= plant.dt = {self.dt} s, got "
                             f"{self.mujoco_timestep}")
        _check_number("foot_mass", self.foot_mass, 0.0, lo_open=True)

    @property
    def h(self) -> float:
        return self.dt / self.substeps

    @property
    def delay_substeps(self) -> int:
        """The delay in sub-steps."""
        return int(round(self.delay_s / self.h))


@dataclass(frozen=True)
class PlantState:
    """The true state: time (s), phase, theta (rad), dtheta (rad/s), feet world x (m)."""

    t: float
    theta: np.ndarray
    dtheta: np.ndarray
    phase: Phase
    base_x: float
    rear_x: float | None
    steps: int


@dataclass(frozen=True)
class Fall:
    """Why and when (s) the robot fell. ``reason`` "diverged": the integrated state went
    non-finite; the run ends at ``last_finite_state`` (its time is ``t``)."""

    t: float
    reason: str
    last_finite_state: PlantState | None = field(default=None, compare=False)  # arrays


@dataclass
class Validity:
    """Physical validity over the run, updated at every sub-step."""

    min_vertical_reaction: float = math.inf  # N, any foot in contact, outside impacts: not in
    # the rest of an interval with a touchdown, where the held torques are relabelled ones
    min_vertical_reaction_touchdown: float = math.inf  # N, in those remainders
    max_friction_ratio: float = 0.0  # |Fx / Fy| at feet in contact
    friction_flags: int = 0  # sub-steps with the ratio above mu
    max_cop_excursion: float = 0.0  # m outside the base foot's extent
    min_link_height: float = math.inf  # m, knees, hip, torso top
    scuff_samples: int = 0  # sub-steps with the swing tip below ground, not in contact
    min_swing_tip_height: float = math.inf  # m, in SSP
    impact_faults: int = 0  # touchdowns with a negative vertical impulse
    negative_force_time: float = 0.0  # s, current run of negative contact force
    # contact checks (both plants, both contact_check modes): episodes (a run of consecutive
    # violating sub-steps of one kind at one foot counts once) per kind, "lift", "slip",
    # "cop", "impact", "penetration"
    contact_violations: dict = field(default_factory=dict)
    first_contact_violation: dict | None = None  # {"t", "kind", "foot"} or None
    max_foot_slip: float = 0.0  # m, how far a loaded foot slid (0 on the hybrid plant)
    max_liftoff_rear_load: float = 0.0  # N, the rear foot's load at lift-off requests
    liftoff_refusals: int = 0  # lift-off requests the ground refused (strict / MuJoCo)
    contact_episodes: list = field(default_factory=list)  # each episode: {"t", "t_end" (s,
    # its first and last violating sub-step), "kind", "foot"}

    def as_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and math.isinf(v) else v)
                for k, v in self.__dict__.items()}


@dataclass
class _Seg:
    """Quantities of one integrated chunk (columns = sub-step ends)."""

    X: np.ndarray  # (10, n) states
    times: np.ndarray  # (n,)
    pts: np.ndarray = field(default=None)  # type: ignore[assignment]  (n, 2, 7)


def true_params(nominal: Params, disturbances: Sequence[Disturbance]) -> Params:
    """A plant's own parameters: the nominal ones after each disturbance's change (e.g.
    :class:`~biped_codegen.disturbances.ParameterMismatch`)."""
    true = nominal
    for d in disturbances:
        true = d.params(true)
    return true


class PlantBase:
    """What every plant shares: the parameters it is built from, its true state and its log.

    ``nominal`` (the parameters it is given), ``true_params`` (after the disturbances) and
    their vectors ``p_nom``, ``p_true``."""

    _state: PlantState | None
    _log: Log

    def _set_params(self, params: Params | None, disturbances: Sequence[Disturbance]) -> None:
        self.nominal = params or default_params()
        self.disturbances = tuple(disturbances)
        self.true_params = true_params(self.nominal, self.disturbances)
        self.p_true = self.true_params.vector()
        self.p_nom = self.nominal.vector()

    @property
    def state(self) -> PlantState:
        """The true state in the current labels (a copy)."""
        if self._state is None:
            raise RuntimeError(f"{type(self).__name__}.reset(...) must be called first")
        s = self._state
        return replace(s, theta=s.theta.copy(), dtheta=s.dtheta.copy())

    @property
    def log(self) -> Log:
        """The run's log (one row per control instant)."""
        return self._log


class Plant(PlantBase):
    """Hybrid five-link walker. ``params`` are the nominal parameters; a
    :class:`~biped_codegen.disturbances.ParameterMismatch` makes the plant's own differ."""

    def __init__(
        self,
        params: Params | None = None,
        disturbances: Sequence[Disturbance] = (),
        seed: int = 0,
        config: PlantConfig | None = None,
        model: CompiledModel | None = None,
    ) -> None:
        self._set_params(params, disturbances)
        true = self.true_params
        self.fric = combined_friction(self.disturbances)
        self.tau_ext = sum((d.joint_torque() for d in self.disturbances), np.zeros(5))
        self.seed = seed
        self.config = config or PlantConfig()
        self.model = model or load_model()
        m = self.model
        self._ssp_steps = m.fn("ssp_steps")
        self._dsp_steps = m.fn("dsp_steps")
        self._ssp_step = m.fn("ssp_step")
        self._dsp_step = m.fn("dsp_step")
        self._ssp_acc = m.fn("ssp_accel_total")
        self._dsp_acc = m.fn("dsp_accel_total")
        self._points = m.fn("points")
        self._friction = m.fn("friction")
        self._has_friction = bool(self.fric[0] != 0.0 or self.fric[1] != 0.0)
        self._strict = self.config.contact_check == "strict"
        self._unilateral = self.config.impact == "unilateral"
        self._pending_impact: tuple[float, ImpactResult] | None = None
        self._delay_n = self.config.delay_substeps
        self._nsub = m.n_substeps
        self._heel, self._toe = true.heel, true.toe  # the CoP check's foot, m
        self._state: PlantState | None = None

    # -- public API --------------------------------------------------------------------------
    def reset(
        self,
        theta: Sequence[float] | np.ndarray,
        dtheta: Sequence[float] | np.ndarray,
        phase: Phase | str = Phase.DSP,
        base_x: float = 0.0,
        t: float = 0.0,
    ) -> Measurement:
        """Start from a state; rejects states off the ground or violating the DSP constraint."""
        theta = self._vec("theta", theta)
        dtheta = self._vec("dtheta", dtheta)
        phase = Phase.parse(phase)
        pts = self._points(theta, self.p_true)[0]
        links_y = pts[1, [_KNEE1, _HIP, _TOP, _KNEE2]]
        if self.config.contacts and links_y.min() < 0.0:
            raise ValueError(f"reset: a link point is below the ground (y = {links_y.min():.4g} m)")
        tip = pts[:, _TIP]
        rear_x = None
        if phase is Phase.DSP:
            if abs(tip[1]) > 1e-6:
                raise ValueError(
                    f"reset: DSP needs the rear foot on the ground, its height is {tip[1]:.3g} m"
                )
            if tip[0] >= 0.0:
                raise ValueError(
                    f"reset: in DSP the leading foot is the base; the other foot is at "
                    f"x = {tip[0]:+.4f} m relative to it (must be < 0)"
                )
            v_tip = self.model.tip_jacobian(theta, self.p_true) @ dtheta
            if np.linalg.norm(v_tip) > 1e-6:
                raise ValueError(f"reset: DSP needs the rear foot at rest, its velocity is {v_tip}")
            rear_x = float(base_x) + float(tip[0])
        elif self.config.contacts and tip[1] < 0.0:
            raise ValueError(f"reset: the swing tip is below the ground (y = {tip[1]:.4g} m)")
        self._state = PlantState(float(t), theta, dtheta, phase, float(base_x), rear_x, 0)
        self._u_held = np.zeros(5)
        self._rng = np.random.default_rng(self.seed)
        self._log = Log()
        self.validity = Validity(contact_violations={k: 0 for k in CONTACT_KINDS})
        self._open_episodes: dict[tuple[str, str], dict] = {}  # (kind, foot) -> the episode
        # running at the end of the last checked sub-step
        self._cmds = deque(np.zeros(5) for _ in range(self._delay_n // self.config.substeps + 1))
        self._u_active = np.zeros(5)  # the delayed command in force
        self._switch_at: int | None = None  # sub-step of the interval where the next applies
        self._inner = None
        self.fall: Fall | None = None
        self.substeps_taken = 0
        self._touched_down_this_interval = False
        self._pending_impact = None
        self._swing_released = False  # the swing foot was released at an impact
        self._released_at: float | None = None  # when (s)
        self._swing_peak = max(float(tip[1]), 0.0) if phase is Phase.SSP else 0.0
        self._liftoff_y = min(float(tip[1]), 0.0) if phase is Phase.SSP else 0.0
        for d in self.disturbances:
            self._log.event(t, "disturbance", disturbance=d.describe())
        self._record(np.zeros(5))
        samples = self._make_samples([self._state], [np.zeros(5)])
        return self._measurement(samples)

    def step(
        self,
        u: Sequence[float] | np.ndarray,
        lift_off: bool = False,
        inner: Callable[[Samples], np.ndarray] | None = None,
    ) -> Measurement:
        """Advance one control interval with the actuator torques u (N m) held.

        ``lift_off`` asks the plant to lift the rear foot at the start of the interval (DSP).
        ``inner``, if given, is a sensor-rate inner loop: called at every sensor sample with
        that one sample (as the sensors give it), it returns the torques to hold until the next
        sample (e.g. disturbance-observer cancellation at 1 kHz). The plant integrates one
        sample period per compiled call then.
        """
        if self._state is None:
            raise RuntimeError("Plant.reset(...) must be called first")
        if self.fall is not None:
            raise RuntimeError(f"the robot fell at t = {self.fall.t:.3f} s ({self.fall.reason}); "
                               "reset the plant")
        u = self._vec("u", u)
        cfg = self.config
        s = self._state
        t0, t1 = s.t, s.t + cfg.dt
        theta, dtheta = s.theta.copy(), s.dtheta.copy()
        for d in self.disturbances:
            jump = d.jump(t0, t1)
            if jump is not None:
                theta += jump[0]
                dtheta += jump[1]
                self._log.event(t0, "push", delta_theta=list(jump[0]),
                                delta_dtheta=list(jump[1]))
        s = replace(s, theta=theta, dtheta=dtheta)
        self._inner = inner
        self._begin_interval(u)
        if lift_off and s.phase is Phase.DSP:
            load = self._rear_load(s)
            v = self.validity
            v.max_liftoff_rear_load = max(v.max_liftoff_rear_load, load)
            if self._strict and load > LIFTOFF_MAX_REAR_LOAD_N:
                v.liftoff_refusals += 1
                self._log.event(t0, "lift-off-refused", rear_load=load)
            else:
                s = replace(s, phase=Phase.SSP, rear_x=None)
                self._lifted(s)
                self._log.event(t0, "lift-off", cause="controller")
                self._end_episodes(("rear",))
        self._state = s
        self._touched_down_this_interval = False
        self._inner_samples: list[Samples] = []
        states, us = self._integrate(t0)
        if inner is None:
            samples = self._make_samples(states, us)
        else:
            samples = concat_samples(self._inner_samples)
        self._record(self._u_held)
        return self._measurement(samples)

    def _begin_interval(self, u: np.ndarray) -> None:
        """The torques held from the interval's start: u, or with a delay the command in force
        (its queue: c_(k-q-1) for the first r sub-steps, then c_(k-q), q, r = divmod(delay in
        sub-steps, substeps))."""
        if not self._delay_n:
            self._u_held = u.copy()
            self._switch_at = None
            return
        self._cmds.append(u.copy())
        first = self._cmds.popleft()  # c_(k-q-1); c_(k-q) is now self._cmds[0]
        r = self._delay_n % self.config.substeps
        self._switch_at = r if r else None
        self._u_active = (first if r else self._cmds[0]).copy()
        self._u_held = self._u_active.copy()

    def _switch_command(self) -> None:
        """The delayed command c_(k-q) takes over inside the interval; an inner loop's
        correction (held minus the command in force) is kept."""
        new = self._cmds[0].copy()
        if self._inner is None:
            self._u_held = new.copy()
        else:
            self._u_held = self._u_held + (new - self._u_active)
        self._u_active = new
        self._switch_at = None

    def _rear_load(self, s: PlantState) -> float:
        """The rear foot's vertical reaction (N) in DSP at ``s`` with the torques held."""
        x = np.concatenate((s.theta, s.dtheta))[:, None]
        return float(self._accel(s, x)[1][0, 1])

    # -- integration ---------------------------------------------------------------------------
    def _integrate(self, t0: float) -> tuple[list[PlantState], list[np.ndarray]]:
        """Integrate to the end of the interval; returns the states and actuator torques at
        the sensor sample times."""
        cfg = self.config
        h = cfg.h
        n_total = cfg.substeps
        grid = t0 + h * np.arange(n_total + 1)
        sample_states: list[PlantState] = []
        sample_us: list[np.ndarray] = []
        j = 0  # index of the next grid point to reach
        while j < n_total:
            if self._switch_at is not None and j >= self._switch_at:
                self._switch_command()
            s = self._state
            n = min(self._nsub, n_total - j)
            if self._switch_at is not None:  # the delayed command applies from a grid point
                n = min(n, self._switch_at - j)
            if self._inner is not None:  # end every chunk on a sample for the inner loop
                n = min(n, cfg.sample_every - j % cfg.sample_every)
            hs = np.zeros(self._nsub)
            hs[:n] = h
            if s.t != grid[j]:  # after an event: first a partial step back onto the grid
                hs[0] = grid[j + 1] - s.t
            x0 = np.concatenate((s.theta, s.dtheta))
            u_act = self._u_held + self.tau_ext
            if s.phase is Phase.SSP:
                X = self._ssp_steps(x0, u_act, self.p_true, self.fric, hs[None, :])[0][:, :n]
            else:
                X = self._dsp_steps(x0, u_act, self.p_true, self.fric, self._contact(s),
                                    [cfg.baumgarte], hs[None, :])[0][:, :n]
            times = grid[j + 1 : j + 1 + n]
            finite = np.all(np.isfinite(X), axis=0)
            k_bad = None if finite.all() else int(np.argmin(finite))
            if k_bad is None:
                k_event, kind = self._scan(s, X, times, x0)
            else:  # events before the overflow count; the fall criteria are not asked
                k_event, kind = (None, None) if k_bad == 0 else self._scan(
                    s, X[:, :k_bad], times[:k_bad], x0, check_falls=False)
                if k_event is None:
                    k_event, kind = k_bad, "diverged"
            if kind == "fall":  # keep the sub-steps up to the fall and stop there
                n_keep = k_event + 1
            else:
                n_keep = n if k_event is None else k_event
            for k in range(n_keep):
                jj = j + 1 + k
                if jj % cfg.sample_every == 0:
                    self._on_sample(self._state_at(s, X[:, k], times[k]), sample_states,
                                    sample_us)
            self.substeps_taken += n_keep
            if kind == "fall":
                self._state = self._state_at(s, X[:, k_event], times[k_event])
                break
            if kind == "diverged":
                last = s if k_event == 0 else self._state_at(s, X[:, k_event - 1],
                                                             times[k_event - 1])
                self._diverged(last, float(times[k_event]))
                break
            if k_event is None:
                self._state = self._state_at(s, X[:, n - 1], times[n - 1])
                j += n
                continue
            # An event inside sub-step k_event: locate it from the state before it.
            x_prev = x0 if k_event == 0 else X[:, k_event - 1]
            t_prev = s.t if k_event == 0 else times[k_event - 1]
            tau, x_ev = self._locate(s, x_prev, times[k_event] - t_prev, kind)
            self._state = self._state_at(s, x_ev, t_prev + tau)
            self.substeps_taken += 1
            if not np.all(np.isfinite(x_ev)):
                self._diverged(self._state_at(s, x_prev, t_prev), t_prev + tau)
                break
            at_event, u_at_event = self._state, self._u_held.copy()
            if kind != "lift-off" and self._check_impact(self._state):
                break  # strict: the ground cannot give this impulse; the run ends before it
            if kind == "touchdown":
                self._touchdown()
                self._end_episodes(("base", "rear", "swing"))
            elif kind in ("rear-touchdown", "rear-contact"):
                self._rear_touchdown(kind)
                self._end_episodes(("swing",) if self._state.phase is Phase.DSP
                                   else ("base", "rear", "swing"))  # relabelled: all changed
            else:
                self._state = replace(self._state, phase=Phase.SSP, rear_x=None)
                self._lifted(self._state)
                self._log.event(self._state.t, "lift-off", cause="rear reaction reached zero")
                self._end_episodes(("rear",))
            if not np.all(np.isfinite(self._state.dtheta)):  # the impact overflowed
                self._u_held = u_at_event
                self._diverged(at_event, at_event.t)
                break
            j = j + k_event  # the grid point after the event is reached next
            sampled = False
            if abs(self._state.t - grid[j + 1]) < 1e-15:
                j += 1
                if j % cfg.sample_every == 0:
                    self._on_sample(self._state, sample_states, sample_us)
                    sampled = True
            if cfg.event_samples and self._inner is not None and not sampled:
                self._on_sample(self._state, sample_states, sample_us)  # at the event
        if self.fall is None:
            self._state = replace(self._state, t=t0 + cfg.dt)  # exact interval end
        return sample_states, sample_us

    def _diverged(self, last: PlantState, t_bad: float) -> None:
        """The state went non-finite at ``t_bad`` (s): end the run as a fall ("diverged") at
        the last finite state ``last``, which becomes the plant's state."""
        self._state = last
        self.fall = Fall(last.t, "diverged", last_finite_state=last)
        self._log.event(last.t, "fall", reason="diverged", non_finite_at=t_bad,
                        theta=last.theta.tolist(), dtheta=last.dtheta.tolist())

    def _on_sample(self, state: PlantState, states: list, us: list) -> None:
        """Record a sensor sample; with an inner loop, read it now and take its torques."""
        states.append(state)
        us.append(self._u_held.copy())
        if self._inner is not None:
            sample = self._make_samples([state], [self._u_held])
            self._inner_samples.append(sample)
            out = self._vec("inner-loop torque", self._inner(sample))
            if self._delay_n:  # the loop's correction on the command in force
                out = out + (self._u_active - self._cmds[-1])
            self._u_held = out

    def _lifted(self, s: PlantState) -> None:
        """The rear foot left the ground: restart the swing's peak and remember the height it
        left from (<= 0 m; a foot pushed rear_contact_depth below it touches down again)."""
        self._swing_peak = 0.0
        self._swing_released = False
        self._released_at = None
        self._liftoff_y = min(float(self._points(s.theta, self.p_true)[0][1, _TIP]), 0.0)

    def _contact(self, s: PlantState) -> np.ndarray:
        return np.array([s.rear_x - s.base_x, 0.0])

    @staticmethod
    def _state_at(s: PlantState, x: np.ndarray, t: float) -> PlantState:
        return PlantState(float(t), x[:5].copy(), x[5:].copy(), s.phase, s.base_x, s.rear_x,
                          s.steps)

    def _accel(self, s: PlantState, X: np.ndarray, u: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """(theta'' (n, 5), rear-foot force lambda (n, 2)) of the true plant at the states X
        under the actuator torques u (N m; default: those held)."""
        th, dth = X[:5].T, X[5:].T
        u_act = (self._u_held if u is None else u) + self.tau_ext
        if s.phase is Phase.SSP:
            acc = self._ssp_acc(th, dth, u_act, self.p_true, self.fric)[0]
            return acc, np.zeros((X.shape[1], 2))
        return self._dsp_acc(th, dth, u_act, self.p_true, self.fric, self._contact(s),
                             [self.config.baumgarte])

    def _scan(self, s: PlantState, X: np.ndarray, times: np.ndarray, x0: np.ndarray,
              check_falls: bool = True):
        """Check validity and (with ``check_falls``) falls at every sub-step; find the first
        event.

        Returns (index of the sub-step whose end passes the event, kind) or (None, None).
        """
        cfg = self.config
        if not (cfg.contacts or cfg.falls or self._strict):
            return None, None
        pts = self._points(X[:5].T, self.p_true)[0]  # (n, 2, 7)
        acc, lam = self._accel(s, X)
        base_f = self.model.base_reaction(X[:5].T, X[5:].T, acc, self.p_true, lam)
        n = X.shape[1]
        k_event, kind = None, None
        if cfg.contacts:
            tip_y = pts[:, 1, _TIP]
            if s.phase is Phase.SSP:
                tip_x = pts[:, 0, _TIP]
                y_prev = np.concatenate(([self._points(x0[:5], self.p_true)[0][1, _TIP]],
                                         tip_y[:-1]))
                crossing = (tip_y <= 0.0) & (y_prev > 0.0)
                if self._released_at == s.t:  # a foot released here starts on the ground:
                    crossing[0] |= tip_y[0] <= 0.0  # down again within the first sub-step
                down = crossing & (tip_x > 0.0)
                if cfg.rear_touchdown:
                    peak = np.maximum.accumulate(np.concatenate(([self._swing_peak], y_prev[1:])))
                    # a foot released at an impact left moving up: its return is a landing
                    cleared = (peak >= cfg.touchdown_clearance) | self._swing_released
                    behind = crossing & (tip_x <= 0.0) & cleared
                    d = self._liftoff_y - cfg.rear_contact_depth  # below where it left
                    pushed = (tip_y <= d) & (y_prev > d) & (tip_x <= 0.0)
                    down = down | behind | pushed
                if down.any():
                    k_event = int(np.argmax(down))
                    kind = "touchdown" if tip_x[k_event] > 0.0 else "rear-touchdown"
                    if kind == "rear-touchdown" and not behind[k_event]:
                        kind = "rear-contact"
                keep = n if k_event is None else k_event
                if keep:
                    self._swing_peak = max(self._swing_peak, float(tip_y[:keep].max()))
            else:
                lam_y = lam[:, 1]
                off = lam_y <= 0.0
                if off.any():
                    k_event, kind = int(np.argmax(off)), "lift-off"
        upto = n if k_event is None else k_event
        k_fall = self._check_validity(
            s, X[:, :upto], times[:upto], pts[:upto], base_f[:upto], lam[:upto], check_falls
        )
        if k_fall is not None:
            return k_fall, "fall"
        return k_event, kind

    def _check_validity(self, s, X, times, pts, base_f, lam,
                        check_falls: bool = True) -> int | None:
        """Update the validity record; returns the index of a fall, if one happened."""
        cfg = self.config
        v = self.validity
        if X.shape[1] == 0:
            return None
        in_dsp = s.phase is Phase.DSP
        tau1 = np.full(X.shape[1], self._u_held[0] + self.tau_ext[0]) + self._friction_ankle(X)
        masks = self._contact_masks(s, pts, base_f, lam, tau1)
        k_contact = None
        if self._strict and check_falls:
            firsts = [int(np.argmax(m)) for m in masks.values() if m.any()]
            if firsts:  # the run ends at the first violation: nothing after it counts
                k_contact = min(firsts)
                keep = k_contact + 1
                X, times, pts, base_f, lam, tau1 = (X[:, :keep], times[:keep], pts[:keep],
                                                    base_f[:keep], lam[:keep], tau1[:keep])
                masks = {key: m[:keep] for key, m in masks.items()}
        self._count_episodes(masks, times)
        fy = base_f[:, 1]
        fy_all = np.minimum(fy, lam[:, 1]) if in_dsp else fy
        if self._touched_down_this_interval:
            v.min_vertical_reaction_touchdown = min(v.min_vertical_reaction_touchdown,
                                                    float(fy_all.min()))
        else:
            v.min_vertical_reaction = min(v.min_vertical_reaction, float(fy_all.min()))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.abs(base_f[:, 0] / fy)
            if in_dsp:
                ratio = np.maximum(ratio, np.abs(lam[:, 0] / lam[:, 1]))
        ratio = np.where(fy_all > 0, ratio, np.inf)
        finite = ratio[np.isfinite(ratio)]
        if finite.size:
            v.max_friction_ratio = max(v.max_friction_ratio, float(finite.max()))
        v.friction_flags += int(np.sum(ratio > cfg.mu))
        with np.errstate(divide="ignore", invalid="ignore"):
            cop = -tau1 / fy
        exc = np.maximum(-self._heel - cop, cop - self._toe)
        exc = np.where(fy > 0, np.maximum(exc, 0.0), 0.0)
        v.max_cop_excursion = max(v.max_cop_excursion, float(exc.max()))
        links_y = pts[:, 1, [_KNEE1, _HIP, _TOP, _KNEE2]]
        v.min_link_height = min(v.min_link_height, float(links_y.min()))
        if s.phase is Phase.SSP:
            tip_y = pts[:, 1, _TIP]
            v.min_swing_tip_height = min(v.min_swing_tip_height, float(tip_y.min()))
            v.scuff_samples += int(np.sum(tip_y < -1e-9))
        if not (cfg.falls and check_falls):
            return self._contact_fall(k_contact, masks, times, base_f, lam, tau1, pts)
        h = cfg.h
        negative = fy_all < -cfg.reaction_slack
        if not negative.any():  # the usual case, without the loop: no criterion crossed?
            crossed = ((pts[:, 1, _HIP] < cfg.fall_hip_height)
                       | (np.abs(X[2]) > math.radians(cfg.fall_torso_deg))
                       | (links_y.min(axis=1) < 0.0))
            if s.phase is Phase.SSP:
                crossed |= pts[:, 1, _TIP] < -cfg.fall_scuff_depth
            if not crossed.any():
                v.negative_force_time = 0.0
                return self._contact_fall(k_contact, masks, times, base_f, lam, tau1, pts)
        for k in range(X.shape[1]):
            reason = None
            if pts[k, 1, _HIP] < cfg.fall_hip_height:
                reason = f"hip below {cfg.fall_hip_height} m"
            elif abs(X[2, k]) > math.radians(cfg.fall_torso_deg):
                reason = f"torso tilted past {cfg.fall_torso_deg} deg"
            elif links_y[k].min() < 0.0:
                reason = "a link point touched the ground"
            elif s.phase is Phase.SSP and pts[k, 1, _TIP] < -cfg.fall_scuff_depth:
                reason = f"swing foot more than {cfg.fall_scuff_depth} m below the ground"
            else:
                v.negative_force_time = v.negative_force_time + h if negative[k] else 0.0
                if v.negative_force_time > cfg.negative_force_time:
                    reason = f"contact force negative for > {cfg.negative_force_time} s"
            if reason is not None:
                self.fall = Fall(float(times[k]), reason)
                self._log.event(times[k], "fall", reason=reason)
                return k
        return self._contact_fall(k_contact, masks, times, base_f, lam, tau1, pts)

    # -- contact checks ------------------------------------------------------------------------
    def _friction_ankle(self, X: np.ndarray) -> np.ndarray | float:
        """The stance ankle's share of the joint friction at the states X (10, n), N m: the
        joint torque (R^-T Q)_1 = sum(Q) of its generalized force Q (0 without friction)."""
        if not self._has_friction:
            return 0.0
        return self._friction(X[:5].T, X[5:].T, self.fric)[0].sum(axis=1)

    def _contact_masks(self, s: PlantState, pts: np.ndarray, base_f: np.ndarray,
                       lam: np.ndarray, tau1) -> dict[tuple[str, str], np.ndarray]:
        """Violation masks over the sub-steps, per (kind, foot) checked in this phase."""
        mu = self.config.mu
        base = force_violations(base_f[:, 0], base_f[:, 1], mu)
        masks = {("lift", "base"): base["lift"], ("slip", "base"): base["slip"],
                 ("cop", "base"): cop_violation(tau1, base_f[:, 1], self._heel, self._toe)}
        if s.phase is Phase.DSP:
            rear = force_violations(lam[:, 0], lam[:, 1], mu)
            masks[("lift", "rear")] = rear["lift"]
            masks[("slip", "rear")] = rear["slip"]
        else:
            masks[("penetration", "swing")] = pts[:, 1, _TIP] < -PENETRATION_DEPTH_M
        return masks

    def _count_episodes(self, masks: dict[tuple[str, str], np.ndarray],
                        times: np.ndarray) -> None:
        """Count the episodes of the checked sub-steps (a run continuing from the previous
        chunk extends its episode) and record each one's time."""
        if not any(m.any() for m in masks.values()):  # the usual case: nothing to count
            self._open_episodes.clear()
            return
        for key in _SUBSTEP_CHECKS:
            m = masks.get(key)
            if m is None:
                self._open_episodes.pop(key, None)
                continue
            runs = _runs(m)
            open_ep = self._open_episodes.pop(key, None)
            for a, b in runs:
                if a == 0 and open_ep is not None:
                    open_ep["t_end"] = float(times[b])
                    ep = open_ep
                else:
                    ep = self._new_episode(float(times[a]), key[0], key[1])
                    ep["t_end"] = float(times[b])
                if b == len(m) - 1:
                    self._open_episodes[key] = ep

    def _new_episode(self, t: float, kind: str, foot: str) -> dict:
        """Record a new episode of a violation (and the run's first one)."""
        v = self.validity
        v.contact_violations[kind] = v.contact_violations.get(kind, 0) + 1
        ep = {"t": t, "t_end": t, "kind": kind, "foot": foot}
        v.contact_episodes.append(ep)
        first = v.first_contact_violation
        if first is None or t < first["t"]:
            v.first_contact_violation = {"t": t, "kind": kind, "foot": foot}
        return ep

    def _end_episodes(self, feet: tuple[str, ...]) -> None:
        """An event changed these feet's contact: their running episodes end."""
        for key in list(self._open_episodes):
            if key[1] in feet:
                del self._open_episodes[key]

    def _contact_fall(self, k: int | None, masks, times, base_f, lam, tau1, pts) -> int | None:
        """strict: end the run at sub-step k, naming the first kind violated there."""
        if k is None:
            return None
        kind, foot = next(key for key in sorted(masks, key=lambda kf: CONTACT_KINDS.index(kf[0]))
                          if masks[key][k])
        fx, fy = base_f[k] if foot == "base" else (lam[k] if foot == "rear" else (0.0, 0.0))
        if kind == "lift":
            what = f"normal force {fy:.4g} N"
        elif kind == "slip":
            what = f"|Fx| = {abs(fx):.4g} N at Fy = {fy:.4g} N, mu = {self.config.mu:g}"
        elif kind == "cop":
            t1 = float(tau1[k])
            what = (f"CoP {-t1 / fy:+.4g} m" if fy > 0 else f"tau1 {t1:.4g} N m") + \
                f" at Fy = {fy:.4g} N, sole [{-self._heel:g}, {self._toe:g}] m"
        else:
            what = f"tip at {pts[k, 1, _TIP] * 1e3:.3g} mm"
        self._contact_fall_at(float(times[k]), kind, foot, what)
        return k

    def _contact_fall_at(self, t: float, kind: str, foot: str, what: str) -> None:
        reason = f"contact {kind} at the {foot} foot ({what})"
        self.fall = Fall(t, reason)
        self._log.event(t, "fall", reason=reason, contact_kind=kind, foot=foot)

    def _solve_impact(self, s: PlantState) -> ImpactResult:
        """The impact at ``s`` with the plant's impact model (``PlantConfig.impact``)."""
        if not self._unilateral:
            return pinned_impact(self.model, s.theta, s.dtheta, self.p_true)
        # a foot leaving slower than g h / 2 is back on the ground within a sub-step: held
        v_min = 0.5 * self.true_params.gravity * self.config.h
        return unilateral_impact(self.model, s.theta, s.dtheta, self.p_true, v_min)

    def _check_impact(self, s: PlantState) -> bool:
        """Solve the impact at ``s`` and check its impulses (:func:`impact_flags`); the result
        is kept for the touchdown that follows. Records the violations; returns True when
        strict ends the run here (the state stays before the impact)."""
        res = self._solve_impact(s)
        self._pending_impact = (s.t, res)
        bad = impact_flags(res, self.config.mu)
        for foot, _ in bad:
            self._new_episode(s.t, "impact", foot)
        if not (self._strict and bad):
            return False
        foot, what = bad[0]
        self._contact_fall_at(s.t, "impact", foot, what)
        return True

    def _locate(self, s: PlantState, x_prev: np.ndarray, h_full: float, kind: str):
        """Bisect the step size from x_prev to the event; returns (tau, state at tau)."""
        u_act = self._u_held + self.tau_ext
        cfg = self.config

        def advance(tau: float) -> np.ndarray:
            if s.phase is Phase.SSP:
                return self._ssp_step(x_prev, u_act, self.p_true, self.fric, [tau])[0]
            return self._dsp_step(x_prev, u_act, self.p_true, self.fric, self._contact(s),
                                  [cfg.baumgarte], [tau])[0]

        def g(x: np.ndarray) -> float:
            if kind in ("touchdown", "rear-touchdown"):
                return float(self._points(x[:5], self.p_true)[0][1, _TIP])
            if kind == "rear-contact":
                y = float(self._points(x[:5], self.p_true)[0][1, _TIP])
                return y - (self._liftoff_y - cfg.rear_contact_depth)
            lam = self._dsp_acc(x[:5], x[5:], u_act, self.p_true, self.fric, self._contact(s),
                                [cfg.baumgarte])[1]
            return float(lam[1])

        lo, hi = 0.0, h_full
        x_hi = advance(hi)
        while hi - lo > cfg.event_tol:
            mid = 0.5 * (lo + hi)
            x_mid = advance(mid)
            if g(x_mid) > 0.0:
                lo = mid
            else:
                hi, x_hi = mid, x_mid
        return hi, x_hi

    def _impact(self, s: PlantState) -> tuple[ImpactResult, np.ndarray]:
        """The impact at ``s`` (the one :meth:`_check_impact` solved there, else solved now)
        and the landing tip's position (m, relative to the base foot); a negative vertical
        landing impulse is recorded as a fault."""
        pending, self._pending_impact = self._pending_impact, None
        res = pending[1] if pending is not None and pending[0] == s.t else self._solve_impact(s)
        impulse = res.landing_impulse
        if impulse[1] < 0.0:
            self.validity.impact_faults += 1
            self._log.event(s.t, "fault", what="negative vertical impulse at touchdown",
                            impulse=list(impulse))
        self._touched_down_this_interval = True
        return res, self._points(s.theta, self.p_true)[0][:, _TIP]

    @staticmethod
    def _impact_detail(res: ImpactResult) -> dict:
        """The event fields of a unilateral impact (none for the pinned one): the case, the
        old base foot's impulse (N s) and velocity (m/s), and whether the case is feasible."""
        if res.case == "pinned":
            return {}
        out = {"impact_case": res.case, "base_impulse": res.base_impulse.tolist(),
               "base_velocity": res.base_velocity.tolist(), "impact_feasible": res.feasible}
        if res.case == "held" and res.release_velocity is not None:
            out["release_velocity"] = res.release_velocity.tolist()
            out["slow_release"] = res.slow_release
        if res.case == "released":
            out["pinned_base_impulse"] = res.pinned_base_impulse.tolist()
        return out

    def _swap_held(self) -> None:
        """The torques held (and, with a delay, still to apply) in the new labels."""
        self._u_held = relabel_held(self._u_held)
        if self._delay_n:  # the commands still to apply, in the new labels
            self._u_active = relabel_held(self._u_active)
            self._cmds = deque(relabel_held(c) for c in self._cmds)

    def _released(self, s: PlantState) -> None:
        """Case B of the unilateral impact: the old base foot left the ground at the impact;
        SSP on the landed foot, the released foot swinging from where it left. It left moving
        up, so where it comes back to the ground it lands (behind the base too, without the
        clearance a lifted foot needs first)."""
        self._lifted(s)
        self._swing_released = True
        self._released_at = s.t
        self._log.event(s.t, "lift-off", cause="released at impact")

    def _touchdown(self) -> None:
        """Impact, relabel, and DSP with the new leading foot as base; after a released
        (case B) impact, SSP on the new base at once: the old base foot moves up."""
        s = self._state
        m = self.model
        res, tip = self._impact(s)
        dth_plus = res.dtheta_plus
        released = res.case == "released"
        k0, _ = m.energy(s.theta, s.dtheta, self.p_true)
        sw = relabel(s.theta, dth_plus, base_x=s.base_x, tip_x=tip[0])
        if released:  # the kinetic energy about the new base (the old one moves)
            k1, _ = m.energy(sw.theta, sw.dtheta, self.p_true)
        else:
            k1, _ = m.energy(s.theta, dth_plus, self.p_true)
        self._swap_held()
        self._state = PlantState(s.t, sw.theta, sw.dtheta,
                                 Phase.SSP if released else Phase.DSP, sw.base_x,
                                 None if released else sw.rear_x, s.steps + 1)
        self._log.event(s.t, "touchdown", step=s.steps + 1, step_length=float(tip[0]),
                        impulse=list(res.landing_impulse), kinetic_loss=float(k0 - k1),
                        base_x=sw.base_x, **self._impact_detail(res))
        if released:
            self._released(self._state)

    def _rear_touchdown(self, kind: str = "rear-touchdown") -> None:
        """The swing foot lands behind the base foot: impact, DSP with the same labels (the
        base stays the leading foot, the landed foot is the rear one). ``kind`` is
        "rear-contact" when the foot was pushed back into the ground before clearing it.

        After a released (case B) impact the landed foot is the only support: the legs swap
        labels (``steps`` grows, the event has ``relabelled`` and ``step``), SSP on it with
        the old base foot, ahead, swinging."""
        s = self._state
        res, tip = self._impact(s)
        cause = ("landed" if kind == "rear-touchdown" else
                 f"pushed {self.config.rear_contact_depth} m into the ground")
        if res.case != "released":
            self._state = replace(s, dtheta=res.dtheta_plus, phase=Phase.DSP,
                                  rear_x=s.base_x + float(tip[0]))
            self._log.event(s.t, "rear-touchdown", offset=float(tip[0]),
                            impulse=list(res.landing_impulse), cause=cause,
                            **self._impact_detail(res))
            return
        m = self.model
        k0, _ = m.energy(s.theta, s.dtheta, self.p_true)
        sw = relabel(s.theta, res.dtheta_plus, base_x=s.base_x, tip_x=tip[0])
        k1, _ = m.energy(sw.theta, sw.dtheta, self.p_true)
        self._swap_held()
        self._state = PlantState(s.t, sw.theta, sw.dtheta, Phase.SSP, sw.base_x, None,
                                 s.steps + 1)
        self._log.event(s.t, "rear-touchdown", offset=float(tip[0]),
                        impulse=list(res.landing_impulse), cause=cause, relabelled=True,
                        step=s.steps + 1, kinetic_loss=float(k0 - k1), base_x=sw.base_x,
                        **self._impact_detail(res))
        self._released(self._state)

    # -- outputs -------------------------------------------------------------------------------
    def _make_samples(self, states: list[PlantState], us: list[np.ndarray]) -> Samples:
        th = np.array([s.theta for s in states]).reshape(-1, 5)
        dth = np.array([s.dtheta for s in states]).reshape(-1, 5)
        for d in self.disturbances:
            th, dth = d.corrupt(th, dth, self._rng)
        force = None
        if self.config.force_sensors:
            force = np.array([self._force_reading(s, u) for s, u in zip(states, us,
                                                                       strict=True)])
        return Samples(
            t=np.array([s.t for s in states]),
            theta=th,
            dtheta=dth,
            u=np.array(us).reshape(-1, 5),
            phase=np.array([int(s.phase) for s in states], dtype=int),
            steps=np.array([s.steps for s in states], dtype=int),
            force=None if force is None else force.reshape(-1, 5),
        )

    def _force_reading(self, s: PlantState, u: np.ndarray) -> np.ndarray:
        """The feet's sensors at ``s`` under the actuator torques u (N m): (Fx, Fy) of the
        base foot, (lam_x, lam_y) of the rear foot (0 in SSP), N, and the ankle torque tau1
        the base sole transmits, N m (:meth:`_sole`). Exact: no sensor noise."""
        _, lam, base_f, tau1 = self._sole(s, u)
        return np.concatenate((base_f, lam, [tau1]))

    def _sole(self, s: PlantState, u: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(theta'' (5,), the rear foot's lam (2,), the base foot's (Fx, Fy), N, and tau1, the
        ankle torque the base sole transmits: u1 plus the constant torque's and the
        friction's ankle shares, N m) of the true plant at ``s`` under the torques u (N m)."""
        x = np.concatenate((s.theta, s.dtheta))[:, None]
        acc, lam = self._accel(s, x, np.asarray(u, dtype=float))
        acc, lam = acc[0], lam[0]
        base_f = np.asarray(self.model.base_reaction(s.theta, s.dtheta, acc, self.p_true,
                                                     lam), dtype=float).ravel()
        tau1 = float(u[0]) + self.tau_ext[0] + (
            float(np.asarray(self._friction_ankle(x)).ravel()[0]) if self._has_friction
            else 0.0)
        return acc, lam, base_f, tau1

    def _measurement(self, samples: Samples) -> Measurement:
        s = self._state
        if not (len(samples) and samples.t[-1] == s.t and samples.steps[-1] == s.steps):
            # e.g. a fall between samples: read the sensors once more at the current state
            samples = self._make_samples([s], [self._u_held])
        return Measurement(s.t, samples.theta[-1].copy(), samples.dtheta[-1].copy(), s.phase,
                           s.base_x, s.rear_x, samples, s.steps)

    def true_disturbance(self, theta, dtheta, ddtheta, lam, u) -> np.ndarray:
        """T_dist = D_n theta'' + (H_n theta' + G_n) - R^T u - J^T lambda: the generalized force
        the nominal model does not explain, equal to (D_n - D) theta'' + (H_n - H) theta'
        + (G_n - G) + R^T tau_ext (friction and constant torques)."""
        m = self.model
        j = m.tip_jacobian(theta, self.p_true)
        return (m.D(theta, self.p_nom) @ ddtheta + m.bias(theta, dtheta, self.p_nom)
                - generalized_force(u) - j.T @ lam)

    def _record(self, u: np.ndarray) -> None:
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged run's last state
            self._record_row(u)

    def _record_row(self, u: np.ndarray) -> None:
        s = self._state
        m = self.model
        acc, lam, base_f, u1 = self._sole(s, u)
        pts = self._points(s.theta, self.p_true)[0]
        off = np.array([s.base_x, 0.0])
        fy = base_f[1]
        self._log.append(
            t=s.t,
            phase=int(s.phase),
            steps=s.steps,
            theta=s.theta.copy(),
            dtheta=s.dtheta.copy(),
            u=u.copy(),
            base_x=s.base_x,
            rear_x=math.nan if s.rear_x is None else s.rear_x,
            com=pts[:, _COM] + off,
            dcom=m.com_velocity(s.theta, s.dtheta, self.p_true),
            hip=pts[:, _HIP] + off,
            swing_tip=pts[:, _TIP] + off,
            reaction=np.concatenate((base_f, lam)),
            disturbance=self.true_disturbance(s.theta, s.dtheta, acc, lam, u),
            cop=-u1 / fy if fy > 0 else math.nan,
        )

    @staticmethod
    def _vec(name: str, value) -> np.ndarray:
        a = np.asarray(value, dtype=float)
        if a.shape != (5,):
            raise ValueError(f"{name} must have shape (5,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or infinity: {a.tolist()}")
        return a.copy()
