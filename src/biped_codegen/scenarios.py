"""Named scenarios (as data) and the closed-loop runner: plant + controller (+ observer).

A scenario is a plain dict (the same keys as a TOML file's tables): ``description``,
``params`` (Table 1 overrides), ``disturbances`` (a list of tables with ``type``),
``controller`` (ControllerConfig fields), ``plant`` (PlantConfig fields), ``seed``,
``t_max``, and the optional ``start`` (:class:`StartSettings`: a settled start, off when
absent). See :data:`SCENARIOS`.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from biped_codegen import disturbances as dist
from biped_codegen.compiled import CompiledModel, load_model
from biped_codegen.control import Controller, ControllerConfig
from biped_codegen.control.config import ConfigError
from biped_codegen.params import Params, read_toml
from biped_codegen.plant import Plant, PlantConfig
from biped_codegen.poses import start_pose
from biped_codegen.results import Result, summarize
from biped_codegen.types import Phase

#: eq. 19's switch width (m) of the scenarios with an exact NLP solver (IPOPT, sqpmethod): the
#: default 5 mm is shorter than the 10-20 mm the swing foot moves in one control interval, so
#: the exactly solved cost is nearly a step function of the plan (README, "The settling line
#: and the solvers").
EXACT_SOLVER_GATE_WIDTH = 0.02

_CASE1 = [
    {"type": "ParameterMismatch", "mass_scale": 1.5, "inertia_scale": 1.5, "com_scale": 1.5},
    {"type": "JointFriction", "k1": 50.0, "k2": 6.0},
    {"type": "ConstantTorque", "torque": 30.0},
]

SCENARIOS: dict[str, dict[str, Any]] = {
    "nominal": {
        "description": "start from standing, walk at 0.3 m/s, stop after 1.2 m (no disturbance)",
    },
    "nominal-literal": {
        "description": "the paper read literally (ControllerConfig.literal(): every "
        "departure off); shows the stall",
        "controller": {"preset": "literal"},
        "t_max": 6.0,
    },
    "nominal-delay": {
        "description": "nominal walk with a 5 ms computation delay: each NMPC torque applies "
        "5 ms after its measurement (the previous torques held until then)",
        "plant": {"delay_s": 0.005},
    },
    "nominal-monolithic": {
        "description": "nominal walk with one NMPC over all five torques (baseline)",
        "controller": {"architecture": "monolithic"},
    },
    "nominal-contact": {
        "description": "issue 14's best attempt so far (work in progress; it falls): the "
        "nominal on the strict ground with the contact rows, unilateral impacts, event "
        "samples and the settings of docs/experiments.md, session 6",
        "plant": {"contact_check": "strict", "impact": "unilateral", "event_samples": True},
        "controller": {
            "paper": {"beta_min": 1.0},
            "contact": {"enabled": True, "liftoff_unload": True, "speed_accel_max": 0.6,
                        "dsp_push_off": True, "ground_aware_swing": True,
                        "touchdown_resolve": True, "unload_rate": 3000.0,
                        "speed_reachable": True},
        },
        "t_max": 6.0,
    },
    "slow-disturbance": {
        "description": "case 1: +50 % mass and inertia, CoM displaced 50 %, Coulomb + viscous "
        "friction and 30 N m on every joint; NDO on",
        "disturbances": _CASE1,
        "observer": {"c": 1000.0},
    },
    "slow-disturbance-generalized": {
        "description": "case 1 read as printed: the constant 30 N m and the friction act on "
        "every absolute angle theta_i (eq. 1's generalized torques; joint torques 150, 120, "
        "90, 60, 30 N m) instead of on every joint",
        "disturbances": [
            _CASE1[0],
            {**_CASE1[1], "space": "generalized"},
            {**_CASE1[2], "space": "generalized"},
        ],
        "observer": {"c": 1000.0},
    },
    "push": {
        "description": "case 2: case 1 plus a push at t = 2 s (+5 deg and +1 rad/s on theta3)",
        "disturbances": [*_CASE1, {"type": "Push", "t": 2.0, "dtheta3_deg": 5.0,
                                   "ddtheta3": 1.0}],
        "observer": {"c": 1000.0},
    },
    "noise": {
        "description": "case 3: case 1 plus Gaussian noise on the measured theta3 (variance "
        "0.01) and its rate (variance 0.1), per sensor sample; the controller filters the "
        "torso sensor",
        "disturbances": [*_CASE1, {"type": "MeasurementNoise", "theta3_var": 0.01,
                                   "dtheta3_var": 0.1}],
        "observer": {"c": 1000.0},
        "controller": {"estimate": {"measurement_filter": [0.05, 0.01]}},
        "seed": 1,
    },
    **{
        f"noise-scaled-{k}": {
            "description": f"case 3 with the noise's standard deviations scaled by {k} "
            f"(variances {0.01 * k * k:g} and {0.1 * k * k:g}); the controller filters the "
            "torso sensor",
            "disturbances": [*_CASE1, {"type": "MeasurementNoise", "theta3_var": 0.01 * k * k,
                                       "dtheta3_var": 0.1 * k * k}],
            "observer": {"c": 1000.0},
            "controller": {"estimate": {"measurement_filter": [0.05, 0.01]}},
            "seed": 1,
        }
        for k in (0.25, 0.5)
    },
    "no-ndo": {
        "description": "case 1 with the observer off (the paper's Fig. 12: it falls)",
        "disturbances": _CASE1,
    },
    "nominal-ipopt": {
        "description": "nominal walk with IPOPT (nlpsol: the least-squares objective, bounds as "
        "bounds, Gauss-Newton Hessian, warm start) in every NMPC; eq. 19's switch "
        f"{EXACT_SOLVER_GATE_WIDTH * 1e3:g} mm wide (an exactly solved cost needs it smooth "
        "over one interval's foot travel: README)",
        "controller": {"solver": {"method": "ipopt"},
                       "soft": {"gate_width": EXACT_SOLVER_GATE_WIDTH}},
    },
    "nominal-sqp": {
        "description": "nominal walk with CasADi's sqpmethod (qpOASES QPs, Gauss-Newton Hessian, "
        "line search) in every NMPC; eq. 19's switch as in nominal-ipopt",
        "controller": {"solver": {"method": "sqpmethod"},
                       "soft": {"gate_width": EXACT_SOLVER_GATE_WIDTH}},
    },
}

_DISTURBANCE_TYPES = {
    "ParameterMismatch": dist.ParameterMismatch,
    "JointFriction": dist.JointFriction,
    "ConstantTorque": dist.ConstantTorque,
    "Push": dist.Push,
    "MeasurementNoise": dist.MeasurementNoise,
}
_TOP_KEYS = {"name", "description", "params", "disturbances", "controller", "plant", "seed",
             "t_max", "observer", "start"}


class ScenarioError(ValueError):
    """A scenario name or configuration is invalid; the message names the key."""


#: Keys that moved out of a table, with their new place.
_MOVED = {"plant.foot_front": "params.toe (the foot belongs to the plant's parameters)",
          "plant.foot_back": "params.heel (the foot belongs to the plant's parameters)",
          "on_absolute": "space = \"generalized\" (or \"joint\", the default)"}


def _dataclass_from(cls, base, table: Mapping[str, Any], where: str):
    allowed = {f.name for f in fields(cls)}
    for key in table:
        moved = _MOVED.get(f"{where}.{key}") or _MOVED.get(key)
        if moved:
            raise ScenarioError(f"{where}.{key}: replaced by {moved}")
        if key not in allowed:
            names = ", ".join(sorted(allowed))
            raise ScenarioError(f"{where}.{key}: unknown key (allowed: {names})")
    try:
        return replace(base, **dict(table))
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class StartSettings:
    """How a run starts (the ``[start]`` table; absent: placed in the start pose and walking
    at once, every disturbance on from t = 0).

    ``settle_s`` (s): for the first ``settle_s`` seconds the robot stands in DSP: the
    controller's goal is put at the CoM it was placed with (eq. 12's alpha = 0 there, the
    controller's own stopping mode: the stance NMPC servoes the CoM speed to
    alpha v_d, no lift-off is wanted) and no lift-off request reaches the plant, while the
    observer converges. Then the goal goes back to ``controller.paper.distance`` ahead of
    that CoM and the walk starts. The plant's contact checks stay armed throughout, and the
    plant still ends DSP by itself if the rear foot's reaction reaches zero.

    ``ramp_s`` (s): the disturbances' constant joint torque (case 1's 30 N m) rises linearly
    from 0 at t = 0 to its full value at ``ramp_s``, updated at every sensor sample (1 kHz)
    when the controller has an inner loop, else at every control interval (both plants read
    ``plant.tau_ext``). Friction, the parameter mismatch, pushes and noise are not ramped;
    disturbance times (a push's ``t``) stay on the plant's clock.
    """

    settle_s: float = 0.0
    ramp_s: float = 0.0

    @classmethod
    def from_table(cls, table: Any, t_max: float) -> StartSettings | None:
        """The ``[start]`` table checked (None when absent); errors name ``start.<key>``."""
        if table is None:
            return None
        if not isinstance(table, Mapping):
            raise ScenarioError(f"start: expected a table (settle_s, ramp_s), got {table!r}")
        allowed = ("ramp_s", "settle_s")
        for key in table:
            if key not in allowed:
                raise ScenarioError(f"start.{key}: unknown key (allowed: {', '.join(allowed)})")
        what = {"settle_s": "the time standing in DSP before walking, s",
                "ramp_s": "the time the constant torque takes to reach its value, s"}
        values = {}
        for key in allowed:
            v = _number(table.get(key, 0.0), f"start.{key}", what[key])
            if not (math.isfinite(v) and v >= 0.0):
                raise ScenarioError(f"start.{key}: must be a finite number of seconds >= 0 "
                                    f"({what[key]}), got {v}")
            values[key] = v
        if values["settle_s"] >= t_max:
            raise ScenarioError(f"start.settle_s: must be shorter than t_max = {t_max} s, got "
                                f"{values['settle_s']}")
        return cls(**values)

    def ramp(self, t: float) -> float:
        """The constant torque's fraction at time ``t`` (s): t / ramp_s, within [0, 1]."""
        if self.ramp_s <= 0.0:
            return 1.0
        return min(max(t / self.ramp_s, 0.0), 1.0)


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario: everything a run needs."""

    name: str
    description: str
    params: Params
    disturbances: tuple
    controller: ControllerConfig
    plant: PlantConfig
    seed: int
    t_max: float
    observer: dict | None
    raw: dict
    start: StartSettings | None = None

    @classmethod
    def from_dict(cls, name: str, data: Mapping[str, Any]) -> Scenario:
        unknown = set(data) - _TOP_KEYS
        if unknown:
            key = sorted(unknown)[0]
            raise ScenarioError(f"{key}: unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
        try:
            params = Params.from_dict(data.get("params", {}), partial=True)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
        ds = []
        for i, d in enumerate(data.get("disturbances", [])):
            d = dict(d)
            kind = d.pop("type", None)
            if kind not in _DISTURBANCE_TYPES:
                raise ScenarioError(
                    f"disturbances[{i}].type: expected one of {sorted(_DISTURBANCE_TYPES)}, "
                    f"got {kind!r}"
                )
            ds.append(_dataclass_from(_DISTURBANCE_TYPES[kind], _DISTURBANCE_TYPES[kind](), d,
                                      f"disturbances[{i}]"))
        try:
            ctrl = ControllerConfig.from_dict(dict(data.get("controller", {})))
        except ConfigError as exc:
            raise ScenarioError(str(exc)) from None
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"controller: {exc}") from None
        plant = _dataclass_from(PlantConfig, PlantConfig(), data.get("plant", {}), "plant")
        t_max = _number(data.get("t_max", 20.0), "t_max", "the simulated time limit (s)")
        if not (t_max > 0 and math.isfinite(t_max)):
            raise ScenarioError(f"t_max: must be a finite number of seconds > 0, got {t_max}")
        seed = data.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"seed: expected an integer >= 0 (the noise seed), got {seed!r}")
        observer = _observer_table(data.get("observer"))
        start = StartSettings.from_table(data.get("start"), t_max)
        return cls(name, str(data.get("description", "")), params, tuple(ds), ctrl, plant,
                   seed, t_max, observer, copy.deepcopy(dict(data)), start)


def _number(value: Any, key: str, what: str) -> float:
    """A float from a TOML/JSON number; anything else raises ScenarioError naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{key}: expected a number ({what}), got {value!r}")
    return float(value)


OBSERVER_KINDS = ("ndo", "kalman")
_NDO_KEYS = ("on", "kind", "c", "forces", "impulse_rate")


def _observer_table(table: Any) -> dict | None:
    """The ``[observer]`` table checked: ``on`` (bool), ``kind`` ("ndo", the paper's, or
    "kalman": kalman_observer.py), ``forces`` (bool: read the rear foot's measured force in
    DSP); for the NDO ``c`` (the gain, 1/s, > 0) and ``impulse_rate`` (rad/s, > 0, inf for
    off: a rate jump the model does not explain held as an impact); for the Kalman filter
    the keys of ``kalman_observer.KEYS``."""
    if table is None:
        return None
    if not isinstance(table, Mapping):
        raise ScenarioError(f"observer: expected a table, got {table!r}")
    kind = table.get("kind", "ndo")
    if kind not in OBSERVER_KINDS:
        raise ScenarioError(f"observer.kind: expected one of {', '.join(OBSERVER_KINDS)}, "
                            f"got {kind!r}")
    if kind == "kalman":
        from biped_codegen.kalman_observer import KEYS, check_table

        allowed = ("on", "kind", "forces", *KEYS)
        try:
            check_table({k: v for k, v in table.items() if k in allowed})
        except ValueError as e:
            raise ScenarioError(str(e)) from None
    else:
        allowed = _NDO_KEYS
    for key in table:
        if key not in allowed:
            raise ScenarioError(f"observer.{key}: unknown key for observer.kind = {kind!r} "
                                f"(allowed: {', '.join(sorted(allowed))})")
    for key in ("on", "forces"):
        if key in table and not isinstance(table[key], bool):
            raise ScenarioError(f"observer.{key}: expected true or false, got {table[key]!r}")
    if "c" in table:
        c = _number(table["c"], "observer.c", "the observer gain, 1/s")
        if not (math.isfinite(c) and c > 0):
            raise ScenarioError(f"observer.c: must be a finite number > 0 (the gain, 1/s), "
                                f"got {c}")
    if "impulse_rate" in table:
        r = _number(table["impulse_rate"], "observer.impulse_rate",
                    "the rate jump held as an impact, rad/s")
        if not r > 0:
            raise ScenarioError(f"observer.impulse_rate: must be > 0 (rad/s; inf turns it "
                                f"off), got {r}")
    return dict(table)


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``, table by table (nested tables merge, the rest replaces)."""
    out = copy.deepcopy(dict(base))
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


SCENARIOS["nominal-contact-projected"] = merge(SCENARIOS["nominal-contact"], {
    "description": "nominal-contact with the contact rows enforced at every sensor sample "
    "(controller.contact.inner_projection): the ground is not asked for more than it gives, "
    "and the robot falls instead (issue 14, work in progress)",
    "controller": {"contact": {"inner_projection": True}},
})

SCENARIOS["nominal-capture"] = merge(SCENARIOS["nominal-contact-projected"], {
    "description": "nominal-contact-projected with the swing foot placed by the capture point "
    "(controller.contact.capture_stepping), landed inside the friction cone (landing_cone), "
    "and the NMPCs started from the static torques at each touchdown (touchdown_static): the "
    "nominal walk on the strict ground (issue 14)",
    "controller": {"contact": {"capture_stepping": True, "landing_cone": True,
                               "touchdown_static": "both"}},
    "t_max": 8.0,
})

SCENARIOS["nominal-sensed"] = merge(SCENARIOS["nominal-capture"], {
    "description": "nominal-capture with the feet's force/torque sensors "
    "(plant.force_sensors) read by every contact row (controller.contact.force_feedback): "
    "the rows hold on the forces the ground gives, not on the nominal model's (issue 14)",
    "plant": {"force_sensors": True},
    "controller": {"contact": {"force_feedback": True}},
})


def get_scenario(name_or_config: str | Mapping[str, Any] | Scenario | Path) -> Scenario:
    """A Scenario from a name in SCENARIOS, a dict, or a TOML file path."""
    if isinstance(name_or_config, Scenario):
        return name_or_config
    if isinstance(name_or_config, Mapping):
        data = dict(name_or_config)
        return Scenario.from_dict(str(data.pop("name", "custom")), data)
    text = str(name_or_config)
    if text in SCENARIOS:
        return Scenario.from_dict(text, SCENARIOS[text])
    path = Path(text)
    if path.suffix == ".toml" or path.exists():
        data = read_toml(path, ScenarioError, "scenario file")
        base = data.pop("base", None)
        if base is not None:
            if base not in SCENARIOS:
                raise ScenarioError(f"base: unknown scenario {base!r}")
            data = merge(SCENARIOS[base], data)
        return Scenario.from_dict(str(data.pop("name", path.stem)), data)
    raise ScenarioError(
        f"unknown scenario {text!r}; known: {', '.join(SCENARIOS)} (or a .toml file)"
    )


def _progress_line(meas, ctrl: Controller, wall: float) -> str:
    return (f"  t = {meas.t:5.2f} s  steps {meas.steps:2d}  "
            f"{ctrl.stats['solves'] / max(wall, 1e-9):6.0f} solves/s")


def make_plant(sc: Scenario, model: CompiledModel | None = None):
    """The plant of scenario ``sc``, the one ``sc.plant.engine`` names (the MuJoCo one needs
    the ``mujoco`` extra)."""
    if sc.plant.engine == "hybrid":
        return Plant(sc.params, sc.disturbances, seed=sc.seed, config=sc.plant, model=model)
    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise ScenarioError("plant.engine: 'mujoco' needs the mujoco package; install it with "
                            "pip install '.[mujoco]'") from None
    from biped_codegen.mujoco_plant import make_plant

    return make_plant(sc.params, sc.disturbances, seed=sc.seed, config=sc.plant, model=model)


class _SettledStart:
    """The runner's side of :class:`StartSettings`: the controller's goal held at the start
    CoM during the settle, lift-off requests held back, the constant torque ramped."""

    def __init__(self, start: StartSettings, plant, ctrl: Controller) -> None:
        """Before ``plant.reset``: the plant's constant torque at its t = 0 value (so the
        reset's log row shows it too)."""
        self.start = start
        self.plant = plant
        self.ctrl = ctrl
        self.full = np.array(plant.tau_ext, dtype=float)  # the full constant torque, N m
        self.settling = start.settle_s > 0.0
        if start.ramp_s > 0.0:
            plant.tau_ext = self.full * start.ramp(0.0)
        inner = ctrl.inner
        self.inner = None if inner is None or start.ramp_s <= 0.0 else self._ramped(inner)

    def begin(self, meas, theta0: np.ndarray) -> None:
        """After the resets: with a settle, the controller holds the robot at its start (it
        latches the start CoM at the first measurement: done here)."""
        if self.settling:
            self.ctrl.on_touchdown(meas, theta0, Phase.DSP)
            self.ctrl.hold(True)

    def _ramped(self, inner: Callable[[Any], np.ndarray]) -> Callable[[Any], np.ndarray]:
        def f(sample) -> np.ndarray:
            self.plant.tau_ext = self.full * self.start.ramp(float(sample.t[-1]))
            return inner(sample)
        return f

    def before_step(self, t: float) -> None:
        """At an interval's start (t, s): end the settle once t >= settle_s; the ramp's value
        for an interval without an inner loop."""
        if self.settling and t >= self.start.settle_s - 1e-9:
            self.settling = False
            self.ctrl.hold(False)
            self.plant.log.event(t, "settled", settle_s=self.start.settle_s)
        if self.start.ramp_s > 0.0 and self.inner is None:
            self.plant.tau_ext = self.full * self.start.ramp(t)


def make_observer(sc: Scenario, model: CompiledModel | None = None):
    """The scenario's observer (``[observer]``: the NDO, or the Kalman filter with
    ``kind = "kalman"``), or None when it has none or it is off."""
    if not sc.observer or not sc.observer.get("on", True):
        return None
    args = {k: v for k, v in sc.observer.items() if k not in ("on", "kind")}
    if sc.observer.get("kind", "ndo") == "kalman":
        from biped_codegen.kalman_observer import KalmanObserver

        try:
            return KalmanObserver(sc.params, model=model, **args)
        except ValueError as e:
            raise ScenarioError(str(e)) from None
    from biped_codegen.observer import Observer

    return Observer(sc.params, model=model, **args)


def run_scenario(
    name_or_config: str | Mapping[str, Any] | Scenario | Path,
    progress: Callable[[str], None] | None = None,
) -> Result:
    """Run a scenario in closed loop until rest (+1 s), a fall, or t_max."""
    sc = get_scenario(name_or_config)
    wall0 = time.perf_counter()
    model = load_model()
    plant = make_plant(sc, model)
    observer = make_observer(sc, model)
    ctrl = Controller(sc.params, sc.controller, model=model, observer=observer,
                      dt=sc.plant.dt)
    settle = None if sc.start is None else _SettledStart(sc.start, plant, ctrl)
    theta0 = start_pose(sc.params)
    meas = plant.reset(theta0, np.zeros(5), Phase.DSP)
    ctrl.reset(start=(theta0, np.zeros(5)))  # placed at rest in the start pose
    if settle is not None:
        settle.begin(meas, theta0)
    rest_since: float | None = None
    end_reason = "t_max"
    n_steps = int(round(sc.t_max / sc.plant.dt))
    last_print = time.perf_counter()  # progress lines about once a second of wall time
    estimates = []
    for _ in range(n_steps):
        if settle is not None:
            settle.before_step(meas.t)
        u = ctrl.step(meas)
        estimates.append(observer.estimate if observer is not None else np.full(5, np.nan))
        settling = settle is not None and settle.settling
        meas = plant.step(u, lift_off=ctrl.lift_off and not settling,
                          inner=(settle is not None and settle.inner) or ctrl.inner)
        if plant.fall is not None:
            end_reason = "fall"
            break
        v = float(plant.log.last("dcom")[0])
        stopping = ctrl.alpha(meas) < 0.95
        if settling:  # standing on purpose is not the rest
            rest_since = None
        elif stopping and meas.phase is Phase.DSP and abs(v) <= 0.02:
            rest_since = meas.t if rest_since is None else rest_since
            if meas.t - rest_since >= 1.0:
                end_reason = "rest"
                break
        else:
            rest_since = None
        if progress is not None and time.perf_counter() - last_print > 1.0:
            last_print = time.perf_counter()  # progress lines about once a second of wall time
            progress(_progress_line(meas, ctrl, last_print - wall0))
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(_progress_line(meas, ctrl, wall) + f"  [{end_reason}]")
    if observer is not None:  # the estimate in use at each logged control instant
        rows = len(plant.log)
        est = np.array(estimates + [estimates[-1]] * (rows - len(estimates)))[:rows]
        plant.log.set_extra("estimate", est)
    summary = summarize(sc, plant, ctrl, end_reason, rest_since, wall)
    if sc.start is not None:
        summary["start"] = {"settle_s": sc.start.settle_s, "ramp_s": sc.start.ramp_s}
    return Result(sc, summary, plant.log)
