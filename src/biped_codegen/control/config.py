"""Controller settings, in frozen groups: the paper's constants, the weights, the soft-constraint
numerics, the departures that make the robot walk, the estimate feedback, the solver, and
experiments kept for measurement.

Every field declares its type (``Literal`` for choices) and its range; a bad value raises
:class:`ConfigError` naming the full dotted key (``controller.departures.lift_reward``).
``ControllerConfig.literal()`` is the paper read literally. SI units, radians.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, ClassVar, Literal

from biped_codegen.params import Limits, default_limits


class ConfigError(ValueError):
    """A controller setting is invalid; the message names its dotted key."""


def opt(default: Any = MISSING, *, lo: float | None = None, hi: float | None = None,
        lo_open: bool = False, doc: str = "", factory: Any = MISSING,
        infinite: bool = False) -> Any:
    """A settings field with its range ``[lo, hi]`` (``lo_open``: lo excluded) and a
    one-line description; ``infinite`` admits ±inf (an "off" value)."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "doc": doc, "infinite": infinite}
    if factory is not MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def _number(key: str, value: Any, kind: type, meta: dict) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key}: expected {'an integer' if kind is int else 'a number'}, "
                          f"got {value!r}")
    if kind is int:
        if not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
    else:
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not meta.get("infinite")):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        raise ConfigError(f"{key}: must be {'>' if meta.get('lo_open') else '>='} {lo}, "
                          f"got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{key}: must be <= {hi}, got {value!r}")
    return value


def _check(key: str, value: Any, hint: Any, meta: dict) -> Any:
    """Validate and normalise one value against its type hint (lists become tuples)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _check(key, value, inner, meta)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{key}: expected one of {', '.join(map(repr, args))}, "
                              f"got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint in (int, float):
        return _number(key, value, hint, meta)
    if origin is tuple:
        if isinstance(value, str) or not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check(f"{key}[{i}]", v, args[0], meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_check(f"{key}[{i}]", v, a, meta)
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        return dict(value)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(value, dict):
        try:  # a nested table, e.g. [controller.paper.limits]
            value = hint(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
        except TypeError as exc:
            raise ConfigError(f"{key}: {exc}") from None
    if isinstance(hint, type) and not isinstance(value, hint):
        raise ConfigError(f"{key}: expected {hint.__name__}, got {value!r}")
    return value


@dataclass(frozen=True)
class Group:
    """Base of the settings groups: validates every field against its type and range."""

    KEY: ClassVar[str] = "controller"

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in fields(self):
            key = f"{self.KEY}.{f.name}"
            object.__setattr__(self, f.name, _check(key, getattr(self, f.name), hints[f.name],
                                                    dict(f.metadata)))
        self.validate()

    def validate(self) -> None:
        """Checks between fields (none by default)."""

    def updated(self, data: Any) -> Group:
        """A copy with the values of a table; a non-table or an unknown key is refused by
        its dotted name."""
        if not isinstance(data, dict):
            raise ConfigError(f"{self.KEY}: expected a table, got {data!r}")
        allowed = {f.name for f in fields(self)}
        for k in data:
            if k not in allowed:
                raise ConfigError(f"{self.KEY}.{k}: unknown key (allowed: "
                                  f"{', '.join(sorted(allowed))})")
        return replace(self, **data)


def _ordered_pair(key: str, pair: tuple[float, float] | None) -> None:
    if pair is not None and not 0 < pair[0] < pair[1]:
        raise ConfigError(f"{key}: expected (low, high) with 0 < low < high, got {pair!r}")


@dataclass(frozen=True)
class Paper(Group):
    """The paper's constants (section 5, eqs. 6-24)."""

    KEY: ClassVar[str] = "controller.paper"
    horizon: int = opt(3, lo=1, hi=50, doc="N_C = N_P of every NMPC")
    sigma: float = opt(0.02, lo=0, lo_open=True, doc="eq. 12, m")
    speed: float = opt(0.3, lo=0, lo_open=True, doc="desired CoM speed v_d, m/s")
    distance: float = opt(1.2, lo=0, lo_open=True,
                          doc="x_CoM^d, from the initial CoM, m")
    beta_min: float = opt(4.0, lo=0, doc="eq. 17")
    beta_max: float = opt(6.0, lo=0, doc="eq. 17")
    delta: float = opt(1.5, lo=0, doc="eq. 18")
    eta: float = opt(1.0, lo=0, doc="eq. 19 (unstated in the paper)")
    epsilon: float = opt(0.01, lo=0, lo_open=True, doc="eq. 19 (unstated in the paper), m")
    first_step_length: float = opt(0.1, lo=0, lo_open=True,
                                   doc="L of eq. 18 before any step (the initial feet distance), m")
    limits: Limits = opt(factory=default_limits, doc="Table 2")

    def validate(self) -> None:
        if self.beta_min > self.beta_max:
            raise ConfigError(f"{self.KEY}.beta_min: must be <= beta_max ({self.beta_max}), "
                              f"got {self.beta_min}")


@dataclass(frozen=True)
class Weights(Group):
    """The cost weights of eqs. 6, 13, 20, 21 (the paper gives none)."""

    KEY: ClassVar[str] = "controller.weights"
    w_stance_energy: float = opt(1e-4, lo=0, doc="w1^St, per (N m)^2")
    w_stance_speed: float = opt(500.0, lo=0, doc="w2^St, per (m/s)^2")
    w_swing_energy: float = opt(1e-4, lo=0, doc="w1^Sw, per (N m)^2")
    w_torso_energy: float = opt(1e-4, lo=0, doc="eq. 21, per (N m)^2")


@dataclass(frozen=True)
class Soft(Group):
    """Soft constraints: penalty rho * (violation / scale)^2, and the smoothing of switches."""

    KEY: ClassVar[str] = "controller.soft"
    rho: float = opt(1e3, lo=0, lo_open=True, doc="penalty weight")
    scale_angle: float = opt(math.radians(1.0), lo=0, lo_open=True, doc="joint ranges, rad")
    scale_torso: float = opt(math.radians(0.1), lo=0, lo_open=True, doc="torso band, rad")
    scale_height: float = opt(1e-3, lo=0, lo_open=True, doc="hip and swing-tip heights, m")
    scale_com: float = opt(1e-2, lo=0, lo_open=True, doc="support band, m")
    scale_speed: float = opt(0.2, lo=0, lo_open=True, doc="speed constraints, m/s")
    scale_force: float = opt(10.0, lo=0, lo_open=True, doc="contact forces, N")
    gate_width: float = opt(0.005, lo=0, lo_open=True,
                            doc="sigmoid / tanh width of the x_e - x_b switches, m")


@dataclass(frozen=True)
class Departures(Group):
    """Departures from the literal paper that make the robot walk (README, "Departures").
    :meth:`paper` gives the literal values."""

    KEY: ClassVar[str] = "controller.departures"
    liftoff_rule: Literal["com-past-ankle", "reaction"] = opt(
        "com-past-ankle", doc="DSP ends when the CoM passes the front ankle (paper: 'reaction')")
    lift_reward: float = opt(400.0, lo=0, doc="-this (2 alpha - 1) y_e behind the stance foot")
    set_down_weight: float = opt(100.0, lo=0,
                                 doc="+this min(1 - 2 alpha, 1) y_e behind, stopping")
    stay_stopped: bool = opt(True, doc="once stopping (alpha < 1/2) no lift-off is asked "
                             "again: the walk has ended")
    past_step_weight: float = opt(300.0, lo=0, doc="+this y_e past past_step_fraction L")
    past_step_fraction: float = opt(0.85, lo=0, lo_open=True, hi=2.0, doc="of L")
    capture_point_landing: bool = opt(True, doc="past-step weight not before the capture point")
    swing_speed_cap: float = opt(0.4, lo=0, lo_open=True, infinite=True,
                                 doc="CoM speed cap in eqs. 17-18, m/s (inf: the paper)")
    landing_depth: float = opt(0.01, lo=0, hi=0.1, doc="plan the tip down to -this ahead, m")
    land_when_stopping: bool = opt(True, doc="the landing depth behind too once stopping")
    min_normal_force: float = opt(50.0, hi=1e4, infinite=True,
                                  doc="soft minimum base-foot reaction, N (-inf: off)")
    hip_band: tuple[float, float] | None = opt(
        (0.69, 0.72), lo=0, lo_open=True, doc="hip-height band of eq. 9, m (None: Table 2)")
    w_torso_angle: float = opt(1200.0, lo=0, doc="+this theta3^2 in the torso NMPC, per rad^2")
    w_torso_rate: float = opt(150.0, lo=0, doc="+this dtheta3^2, per (rad/s)^2")
    w_torque_rate: float = opt(3e-4, lo=0, doc="on (u_k - u_{k-1})^2 of own torques, per (N m)^2")

    def validate(self) -> None:
        _ordered_pair(f"{self.KEY}.hip_band", self.hip_band)

    @classmethod
    def paper(cls) -> Departures:
        """The paper read literally: every departure off."""
        return cls(liftoff_rule="reaction", lift_reward=0.0, set_down_weight=0.0,
                   stay_stopped=False,
                   past_step_weight=0.0, swing_speed_cap=math.inf, landing_depth=0.0,
                   min_normal_force=-math.inf, hip_band=None, w_torso_angle=0.0,
                   w_torso_rate=0.0, w_torque_rate=0.0)


@dataclass(frozen=True)
class Estimate(Group):
    """How the disturbance estimate and the measurements reach the NMPCs (Fig. 3)."""

    KEY: ClassVar[str] = "controller.estimate"
    observer_loop: Literal["sample", "control"] = opt(
        "sample", doc="the NDO in a 1 kHz inner loop that cancels the estimate's change "
        "('sample'), or once per control step ('control')")
    filter_s: float = opt(0.15, lo=0, doc="time constant of the estimate the NMPCs plan with, "
                          "s (0: unfiltered, the paper)")
    filter_joints: tuple[int, ...] = opt((0, 1, 2, 3, 4), lo=0, hi=4, doc="0-based")
    measurement_filter: tuple[float, float] | None = opt(
        None, lo=0, lo_open=True, doc="(tau_angle, tau_rate) of the sensor filter, s")
    measurement_filter_joints: tuple[int, ...] = opt((2,), lo=0, hi=4, doc="0-based")
    cancel_from_start: bool = opt(False, doc="with observer_loop 'sample': the interval's "
                                  "first torques carry the inner loop's cancellation already "
                                  "(u_plan - (tau_j - tau_hat), tau_j the last sample's "
                                  "estimate), not from the first sample on, and the force "
                                  "sensors' bias pairs the torques read with tau_j, not "
                                  "tau_hat: every torque the plant gets is the plan's total")
    measurement_filter_model: bool = opt(False, doc="the sensor filter's rate predicted by "
                                         "the nominal model (its accelerations under the "
                                         "applied torques and the estimate) before each "
                                         "sample pulls it: lag-free without the model error")

    observer_rates: bool = opt(False, doc="with observer_loop 'sample': the controller reads "
                               "the rates the observer estimates (observer.kind = 'kalman': "
                               "the model's motion pulled to each reading by its noise) "
                               "instead of the sensor filter's")
    filter_observer_rates: bool = opt(False, doc="with observer_rates and "
                                      "measurement_filter: the sensor filter's angles "
                                      "integrate the observer's rates (the last sample's) "
                                      "instead of its own filtered ones")

    def validate(self) -> None:
        if self.filter_observer_rates and not (self.observer_rates
                                               and self.measurement_filter is not None):
            raise ConfigError(f"{self.KEY}.filter_observer_rates: the sensor filter's angles "
                              "integrate the observer's rates; it needs observer_rates = true "
                              "and a measurement_filter (got observer_rates = "
                              f"{self.observer_rates}, measurement_filter = "
                              f"{self.measurement_filter}): set them or set "
                              "filter_observer_rates = false")
        if self.observer_rates and self.observer_loop != "sample":
            raise ConfigError(f"{self.KEY}.observer_rates: needs observer_loop = 'sample' (the "
                              "observer's rates at every sensor sample); got observer_loop = "
                              f"{self.observer_loop!r}: set one of them")
        if self.cancel_from_start and self.observer_loop != "sample":
            raise ConfigError(f"{self.KEY}.cancel_from_start: needs observer_loop = 'sample' "
                              "(the inner loop's cancellation it starts at the control step); "
                              f"got observer_loop = {self.observer_loop!r}: set one of them")


@dataclass(frozen=True)
class Solver(Group):
    """The NLP solver of every NMPC (control/solvers.py)."""

    KEY: ClassVar[str] = "controller.solver"
    method: Literal["gauss-newton", "gauss-newton-python", "ipopt", "sqpmethod"] = opt(
        "gauss-newton", doc="box-constrained Gauss-Newton (the whole solve in C; "
        "'gauss-newton-python': the Python loop, the reference), or CasADi nlpsol")
    max_iter: int = opt(12, lo=1, hi=1000)
    tol: float = opt(1e-3, lo=0, lo_open=True, doc="step size at which Gauss-Newton stops, N m")
    compile_nlp: bool = opt(True, doc="Gauss-Newton evaluates compiled C (cached)")
    dsp_passes: int = opt(1, lo=1, hi=10, doc="in DSP the series is solved this many times "
                          "per control step, each NMPC again from the others' latest torques "
                          "(Gauss-Seidel passes; 1: once, as in SSP; series only)")
    options: dict = opt(factory=dict, doc="nlpsol options; Gauss-Newton: loop = 'c' | "
                        "'python'")


@dataclass(frozen=True)
class Experimental(Group):
    """Options kept because their measurements say something (README); off by default."""

    KEY: ClassVar[str] = "controller.experimental"
    eq18_past_step: Literal["paper", "hold", "descend"] = opt(
        "paper", doc="what eq. 18 asks past x_e = L")
    step_length_memory: int = opt(1, lo=1, hi=20, doc="L of eq. 18 = mean of this many steps")


@dataclass(frozen=True)
class Contact(Group):
    """Contact a real ground can give, as soft constraints in every NMPC over the horizon
    (issue 14; off by default). The base foot: Fy >= normal_margin, |Fx| <= mu_plan Fy,
    -(toe - cop_margin) Fy <= tau1 <= (heel - cop_margin) Fy with tau1 = u1 + the estimate's
    ankle share; in DSP the rear foot: lam_y >= normal_margin, |lam_x| <= mu_plan lam_y."""

    KEY: ClassVar[str] = "controller.contact"
    enabled: bool = opt(False, doc="the contact constraints in the NMPCs")
    mu_plan: float = opt(0.6, lo=0, lo_open=True, hi=10.0,
                         doc="friction coefficient the NMPCs plan with (below the ground's)")
    normal_margin: float = opt(20.0, lo=0, doc="minimum normal force of a loaded foot, N")
    cop_margin: float = opt(0.01, lo=0, hi=0.1, doc="CoP at least this inside the sole, m")
    scale_torque: float = opt(1.0, lo=0, lo_open=True, doc="soft scale of the CoP rows, N m")
    interval_ends: bool = opt(True, doc="also at the end of each interval (else its start only)")
    touchdown_resolve: bool = opt(False, doc="re-solve at the first sensor sample after a "
                                  "touchdown inside an interval (event-triggered step)")
    touchdown_static: Literal["off", "rate", "warm", "both"] = opt(
        "off", doc="at a touchdown, the torque-rate term's reference (rate), the NMPCs' warm "
        "start (warm) or both are the static torques R^-T G(theta) minus the estimate at the "
        "touchdown state, not the relabelled ones of the legs' old roles (with enabled)")
    touchdown_share: bool = opt(False, doc="with touchdown_static and dsp_load_share: a "
                                "touchdown into DSP takes the static torques with the load "
                                "shared (load_share), not R^-T G with the rear foot unloaded")
    liftoff_unload: bool = opt(False, doc="unload the rear foot before asking lift-off")
    liftoff_max_load: float = opt(0.5, lo=0, doc="ask lift-off only below this predicted "
                                  "rear load, N (with liftoff_unload)")
    unload_target: float = opt(0.0, lo=-100.0, hi=100.0,
                               doc="the rear load the NMPCs aim at while unloading, N; "
                               "negative: a pull, torques the ground cannot hold, so the "
                               "foot leaves as they apply; the foot is then held (at least "
                               "normal_margin, in the cone) or pulled (no cone; its floor "
                               "lam_y >= 0 stays beside the pull's row), with enabled and "
                               "liftoff_unload")
    unload_com_ahead: float = opt(0.0, lo=-0.5, hi=0.5, doc="with liftoff_unload: unload "
                                  "once the CoM is this far past the front ankle, m")
    start_speed: float = opt(0.0, lo=0, hi=1.0, doc="the walk's first lift-off (before "
                             "any touchdown) waits until the measured CoM speed reaches this, "
                             "m/s (0: off)")
    max_normal_factor: float = opt(math.inf, lo=1.0, infinite=True, doc="the feet's total "
                                   "normal force at most this times the weight (inf: off)")
    dsp_load_share: bool = opt(False, doc="in DSP the swing NMPC's energy term weighs the "
                               "rear leg's torques against its share of the static load (the "
                               "five torques holding the pose with the least sum of squares, "
                               "the rear foot's force in the mu_plan cone; shrunk along the "
                               "unload ramp), and the NMPCs start from it")
    dsp_push_off: bool = opt(False, doc="the swing NMPC tracks the CoM speed in DSP too "
                             "(the rear leg pushes)")
    unload_scale: float = opt(10.0, lo=0, lo_open=True, doc="soft scale of the rear "
                              "foot's rows while unloading, N")
    unload_rate: float = opt(math.inf, lo=0, lo_open=True, infinite=True, doc="the rear "
                             "load's target falls from its measured value at this rate while "
                             "unloading, N/s (inf: at once)")
    unload_band: float = opt(math.inf, lo=0, infinite=True, doc="with a finite "
                             "unload_rate: while unloading the rear load also stays at least "
                             "the ramp's target less this, N (inf: no floor; the load may "
                             "fall faster than the ramp)")
    refusal_step: float = opt(0.0, lo=0, hi=100.0, doc="with liftoff_unload: each refused "
                              "lift-off (still in DSP after the request) lowers the rear load "
                              "the unloading plans for by this much, N (0: off)")
    refusal_max: float = opt(50.0, lo=0, hi=500.0, doc="the largest such offset, N")
    unload_friction_scale: float = opt(0.1, lo=0, lo_open=True, doc="soft scale of the rear "
                                       "foot's friction rows while unloading, N")
    speed_accel_max: float = opt(math.inf, lo=0, lo_open=True, infinite=True,
                                 doc="eq. 6's speed target approached from the measured CoM "
                                 "speed at most this fast over the horizon, m/s^2 (inf: the "
                                 "paper's step target)")
    speed_reachable: bool = opt(False, doc="eq. 6's speed target approached from the measured "
                                "CoM speed only as fast as the inverted pendulum over the "
                                "sole allows")
    ground_aware_swing: bool = opt(False, doc="eq. 17's speed bounds 0 below the ground "
                                   "(not backward): the swing foot lands instead of hovering")
    inner_ankle_clip: bool = opt(False, doc="clip the 1 kHz inner loop's ankle torque u1 so "
                                 "that -(toe - cop_margin) Fy <= u1 + tau_hat_1 <= (heel - "
                                 "cop_margin) Fy at the nominal model's base load Fy (with "
                                 "enabled)")
    landing_cone: bool = opt(False, doc="the swing NMPC lands the foot with |xdot_e| <= "
                             "mu_plan (-ydot_e) within landing_height of the ground (the "
                             "touchdown impulse in the cone; with enabled)")
    landing_height: float = opt(0.01, lo=0, lo_open=True, hi=0.1,
                                doc="height below which landing_cone applies, m")
    capture_gate: bool = opt(False, doc="eq. 19's set-down weight only once the swing foot "
                             "is far enough ahead for its sole to hold the capture point, x_e "
                             ">= x_cap - (toe - cop_margin) (with enabled)")
    capture_stepping: bool = opt(False, doc="the swing NMPC places the foot capture_offset "
                                 "behind the capture point instead of eqs. 17-19 (with "
                                 "enabled)")
    capture_offset: float = opt(0.055, lo=-0.2, hi=0.3, doc="with capture_stepping: the foot "
                                "lands this far behind the capture point x_CoM + xdot/omega "
                                ", m")
    min_step: float = opt(0.05, lo=0, hi=0.5, doc="with capture_stepping: the foot lands "
                          "at least this far ahead of the stance ankle, m")
    max_step: float = opt(math.inf, lo=0, lo_open=True, infinite=True, doc="with "
                          "capture_stepping: the foot lands at most this far ahead of the "
                          "stance ankle, m")
    stop_offset: float = opt(0.08, lo=-0.2, hi=0.3, doc="with capture_stepping: the last "
                             "foot lands this far behind the capture point (braking then "
                             "stops the CoM over its sole), m")
    rest_pull: float = opt(0.0, lo=0, doc="with capture_stepping: once the last step has "
                           "landed, the stance NMPC's CoM speed target pulls the CoM toward "
                           "rest_x ahead of the base ankle, -rest_pull (x_CoM - rest_x), "
                           "and eq. 8 (moving forward) is off; 1/s (0: the target is 0)")
    rest_x: float = opt(0.0, lo=-0.3, hi=0.3, doc="with rest_pull: where the CoM comes to "
                        "rest, ahead of the base ankle, m")
    rest_accel_max: float = opt(0.0, lo=0, doc="with capture_stepping and a finite "
                                "speed_accel_max: the stance NMPC's CoM speed target "
                                "reached at most this fast once the last step has landed, "
                                "m/s^2 (0: speed_accel_max)")
    swing_clearance: float = opt(0.045, lo=0, lo_open=True, hi=0.2, doc="with "
                                 "capture_stepping: the swing foot's height on its way, m")
    swing_gain: float = opt(7.5, lo=0, lo_open=True, doc="with capture_stepping: the "
                            "swing foot's speed target per m of distance to its target, 1/s")
    swing_speed_max: float = opt(1.8, lo=0, lo_open=True, doc="with capture_stepping: the "
                                 "largest horizontal speed target of the swing foot, m/s")
    swing_accel_max: float = opt(20.0, lo=0, lo_open=True, infinite=True, doc="with "
                                 "capture_stepping: the swing foot's speed target reached "
                                 "from its measured speed at most this fast, m/s^2")
    landing_speed: float = opt(0.6, lo=0, doc="with capture_stepping: the downward speed "
                               "target at the landing point, m/s")
    capture_weight: float = opt(400.0, lo=0, doc="with capture_stepping: weight of the swing "
                                "foot's speed targets, per (m/s)^2")
    inner_projection: bool = opt(False, doc="at every sensor sample, the inner loop's torques "
                                 "projected onto the contact rows (normal force, friction "
                                 "cone, CoP, rear foot) at the measured state: a small QP "
                                 "(control/projection.py; with enabled)")
    inner_rear_hold: bool = opt(False, doc="with inner_projection and a pull "
                                "(unload_target < 0): between control steps the projection "
                                "keeps the rear foot's cone even where the torques would pull "
                                "it: no lift-off is asked there, so the foot leaves only once the "
                                "ground's load reaches zero, and a pull by the model within its "
                                "error leaves it on the ground with a few newtons")
    force_feedback: bool = opt(False, doc="the contact rows read the feet's force/torque "
                               "sensors (Samples.force, plant.force_sensors): each force and "
                               "the ankle torque is the last reading plus the nominal model's "
                               "change from it, in the NMPCs, the projection and the lift-off "
                               "decision (with enabled)")
    change_margin: float = opt(0.0, lo=0, hi=1.0, doc="with force_feedback: each force "
                               "row also keeps this fraction of the planned force's change "
                               "from the last reading as margin (the reading is exact, the "
                               "model's change from it is not: the robot is not the model); "
                               "the rear foot's rows not while it is unloaded (0: off)")

    def validate(self) -> None:
        if self.touchdown_share and not (self.enabled and self.dsp_load_share
                                         and self.touchdown_static != "off"):
            raise ConfigError(f"{self.KEY}.touchdown_share: needs the touchdown statics and "
                              "the shared load (controller.contact.enabled, dsp_load_share and "
                              "touchdown_static other than 'off'); got enabled = "
                              f"{self.enabled}, dsp_load_share = {self.dsp_load_share}, "
                              f"touchdown_static = {self.touchdown_static!r}: turn them on or "
                              "set touchdown_share = false")
        if self.inner_rear_hold and not (self.enabled and self.inner_projection
                                         and self.unload_target < 0):
            raise ConfigError(f"{self.KEY}.inner_rear_hold: holds the rear foot's cone where "
                              "the inner loop's projection would let a pull lift it; it needs "
                              "controller.contact.enabled, inner_projection and a pull "
                              f"(unload_target < 0); got enabled = {self.enabled}, "
                              f"inner_projection = {self.inner_projection}, unload_target = "
                              f"{self.unload_target}: turn them on or set inner_rear_hold = "
                              "false")
        if self.unload_target < 0 and not (self.enabled and self.liftoff_unload):
            raise ConfigError(f"{self.KEY}.unload_target: a pull ({self.unload_target} N) is "
                              "the unloading's target, and nothing unloads: it needs "
                              "controller.contact.enabled and liftoff_unload; got enabled = "
                              f"{self.enabled}, liftoff_unload = {self.liftoff_unload}: turn "
                              "them on or set unload_target >= 0")
        if self.rest_pull > 0 and not (self.enabled and self.capture_stepping):
            raise ConfigError(f"{self.KEY}.rest_pull: pulls the CoM to its rest point once "
                              "the last step has landed, a stage of capture stepping: it "
                              "needs controller.contact.enabled and capture_stepping; got "
                              f"enabled = {self.enabled}, capture_stepping = "
                              f"{self.capture_stepping}: turn them on or set rest_pull = 0")
        if self.rest_accel_max > 0 and not (self.enabled and self.capture_stepping
                                            and math.isfinite(self.speed_accel_max)):
            raise ConfigError(f"{self.KEY}.rest_accel_max: replaces speed_accel_max once "
                              "the last step has landed, a stage of capture stepping: it "
                              "needs controller.contact.enabled, capture_stepping and a "
                              f"finite speed_accel_max; got enabled = {self.enabled}, "
                              f"capture_stepping = {self.capture_stepping}, speed_accel_max "
                              f"= {self.speed_accel_max}: set them or rest_accel_max = 0")
        if self.change_margin > 0 and not (self.enabled and self.force_feedback):
            raise ConfigError(f"{self.KEY}.change_margin: needs the feet's readings "
                              "(controller.contact.enabled and force_feedback); got "
                              f"enabled = {self.enabled}, force_feedback = "
                              f"{self.force_feedback}: turn them on or set change_margin = 0")


GROUPS: dict[str, type[Group]] = {
    "paper": Paper, "weights": Weights, "soft": Soft, "departures": Departures,
    "estimate": Estimate, "solver": Solver, "experimental": Experimental,
    "contact": Contact,
}

#: Where each key of the flat configuration of earlier versions went (None: removed).
FLAT_KEYS: dict[str, str | None] = {
    **{k: f"paper.{k}" for k in ("horizon", "sigma", "speed", "distance", "beta_min",
                                 "beta_max", "delta", "eta", "epsilon", "first_step_length",
                                 "limits")},
    **{k: f"weights.{k}" for k in ("w_stance_energy", "w_stance_speed", "w_swing_energy",
                                   "w_torso_energy")},
    **{k: f"soft.{k}" for k in ("rho", "scale_angle", "scale_torso", "scale_height",
                                "scale_com", "scale_speed", "scale_force", "gate_width")},
    **{k: f"departures.{k}" for k in ("liftoff_rule", "lift_reward", "set_down_weight",
                                      "past_step_weight", "past_step_fraction",
                                      "capture_point_landing", "swing_speed_cap",
                                      "landing_depth", "land_when_stopping",
                                      "min_normal_force", "hip_band", "w_torso_angle",
                                      "w_torso_rate", "w_torque_rate")},
    "observer_loop": "estimate.observer_loop", "estimate_filter_s": "estimate.filter_s",
    "estimate_filter_joints": "estimate.filter_joints",
    "measurement_filter": "estimate.measurement_filter",
    "measurement_filter_joints": "estimate.measurement_filter_joints",
    "solver": "solver.method", "max_iter": "solver.max_iter", "tol": "solver.tol",
    "compile_nlp": "solver.compile_nlp", "solver_options": "solver.options",
    "eq18_past_step": "experimental.eq18_past_step",
    "step_length_memory": "experimental.step_length_memory",
    "dt": None, "foot_length": None, "liftoff_margin": None, "ssp_back": None,
    "dsp_back": None, "front_margin": None, "energy_of": None,
    "capture_overshoot_weight": None, "capture_overshoot_margin": None,
}

_REMOVED_WHY = {
    "dt": "the runner passes the plant's dt to the Controller",
    "foot_length": "the foot is Params.heel / Params.toe (the [params] table)",
}


@dataclass(frozen=True)
class ControllerConfig:
    """NMPC settings: ``architecture`` and one frozen group each (see the group classes)."""

    architecture: Literal["series", "monolithic"] = "series"
    paper: Paper = field(default_factory=Paper)
    weights: Weights = field(default_factory=Weights)
    soft: Soft = field(default_factory=Soft)
    departures: Departures = field(default_factory=Departures)
    estimate: Estimate = field(default_factory=Estimate)
    solver: Solver = field(default_factory=Solver)
    experimental: Experimental = field(default_factory=Experimental)
    contact: Contact = field(default_factory=Contact)

    def __post_init__(self) -> None:
        _check("controller.architecture", self.architecture,
               typing.get_type_hints(ControllerConfig)["architecture"], {})
        for name, cls in GROUPS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"controller.{name}: expected a {cls.__name__}, got "
                                  f"{getattr(self, name)!r}")

    @classmethod
    def literal(cls) -> ControllerConfig:
        """The paper read literally: every departure off (:meth:`Departures.paper`) and the
        estimate unfiltered; the rest as the defaults."""
        return cls(departures=Departures.paper(), estimate=Estimate(filter_s=0.0))

    def with_(self, **changes: Any) -> ControllerConfig:
        """A copy with dotted-key changes, e.g. ``with_(**{"departures.lift_reward": 0})``."""
        return ControllerConfig.from_dict(changes, base=self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: ControllerConfig | None = None
                  ) -> ControllerConfig:
        """Settings from nested tables (``{"departures": {"lift_reward": 0}}``) or dotted keys,
        on top of ``base`` (the defaults; ``preset = "literal"`` starts from :meth:`literal`).
        An old flat key is refused with its new place."""
        if not isinstance(data, dict):
            raise ConfigError(f"controller: expected a table, got {data!r}")
        nested: dict[str, Any] = {}
        for key, value in data.items():
            head, _, rest = key.partition(".")
            if rest:
                nested.setdefault(head, {})
                if not isinstance(nested[head], dict):
                    raise ConfigError(f"controller.{head}: given both as a value and a table")
                nested[head][rest] = value
            elif isinstance(value, dict) and head in GROUPS:
                nested.setdefault(head, {}).update(value)
            else:
                nested[head] = value
        preset = nested.pop("preset", None)
        if preset not in (None, "literal", "default"):
            raise ConfigError(f"controller.preset: expected 'literal' or 'default', got "
                              f"{preset!r}")
        cfg = base or (cls.literal() if preset == "literal" else cls())
        changes: dict[str, Any] = {}
        for key, value in nested.items():
            if key in GROUPS:
                changes[key] = getattr(cfg, key).updated(value)
            elif key == "architecture":
                changes[key] = value
            elif key in FLAT_KEYS:
                new = FLAT_KEYS[key]
                if new is None:
                    why = _REMOVED_WHY.get(key, "an experiment toggle no default used and no "
                                           "measurement supported (docs/experiments.md)")
                    raise ConfigError(f"controller.{key}: removed ({why})")
                raise ConfigError(f"controller.{key}: this key moved to controller.{new} "
                                  f"(write it in a [controller.{new.split('.')[0]}] table)")
            else:
                raise ConfigError(f"controller.{key}: unknown key (allowed: architecture, "
                                  f"preset, {', '.join(GROUPS)})")
        return replace(cfg, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain data (tuples as lists), as in a scenario's ``[controller]`` tables."""
        def plain(x: Any) -> Any:
            if isinstance(x, tuple):
                return [plain(v) for v in x]
            if isinstance(x, Limits):
                return {f.name: plain(getattr(x, f.name)) for f in fields(x)}
            return x
        out: dict[str, Any] = {"architecture": self.architecture}
        for name in GROUPS:
            g = getattr(self, name)
            out[name] = {f.name: plain(getattr(g, f.name)) for f in fields(g)}
        return out


def describe() -> list[tuple[str, str, Any, str]]:
    """(dotted key, type, default, description) of every setting, for documentation."""
    rows = []
    for name, cls in GROUPS.items():
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            default = f.default if f.default is not MISSING else f.default_factory()
            rows.append((f"controller.{name}.{f.name}", str(hints[f.name]), default,
                         f.metadata.get("doc", "")))
    return rows
