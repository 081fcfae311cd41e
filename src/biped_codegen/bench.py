"""Benchmarks of the compiled model, the plant and the code generator (``make bench``).

Run as ``python -m biped_codegen.bench [--quick] [--sections model,plant] [--with-codegen]``.
Everything runs in one process, side by side; on a shared, noisy machine every figure is the
median and the 99th percentile over many timed rounds, the contenders of a section are
interleaved round by round (in rotating order), and the comparisons are given as ratios.

Sections (results merged into ``bench/results.json``; other top-level keys are kept):

* ``model``: forward dynamics, microseconds per call (per state when batched): our API one
  state at a time and over a batch in one call, sympy ``lambdify`` + ``numpy.linalg.solve``
  (single and vectorised), Pinocchio's ABA on the equivalent five-link tree, and the raw
  ``casadi.external`` of the same compiled function.
* ``plant``: simulated seconds of :class:`~biped_codegen.plant.Plant` (contacts and falls off)
  under a joint PD law, wall seconds and microseconds per RK4 sub-step.
* ``codegen``: wall time of ``python -m codegen --force`` and its per-stage lines; only with
  ``--with-codegen`` (or when named in ``--sections``) because it rewrites the library.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biped_codegen.compiled import CompiledModel, LibraryError, load_model
from biped_codegen.joints import R
from biped_codegen.manifest import ROOT
from biped_codegen.params import Params, default_params
from biped_codegen.progress import bar

DEFAULT_OUT = ROOT / "bench" / "results.json"
SECTIONS = ("model", "plant", "controller", "prediction", "codegen")

#: The targets printed beside the figures (us = microseconds).
TARGETS: dict[str, tuple[str, float]] = {
    "single_us": ("<=", 1.5),
    "batched_us_per_state": ("<=", 0.2),
    "pinocchio_over_ours_single": (">=", 1.0),
    "lambdify_over_ours_single": (">=", 20.0),
    "lambdify_vec_over_ours_batched": (">=", 3.0),
    "plant_sim_over_wall": (">=", 50.0),
    "plant_wall_s_per_5s": ("<=", 0.1),
    "controller_step_median_ms": ("<=", 1.0),
    "controller_step_p99_ms": ("<=", 3.0),
    "python_gn_over_default_step_median": (">=", 3.0),
    "walk_wall_s": ("<=", 0.5),
    "nlp_cold_build_s": ("<=", 30.0),
    # issue 14: the strict ground's control step against that of the version before the
    # issue (PRE_ISSUE14_COMMIT, rebuilt and timed in the same run)
    "capture_over_pre_issue14_step_median": ("<=", 1.3),
    "sensed_over_pre_issue14_step_median": ("<=", 1.3),
}

#: The version before issue 14 (the parent of its first change, 820a496, the contact rows):
#: issue 14's speed line compares the strict walks' control step with this commit's default
#: walk, whose tree ``bench_pre_issue`` takes from git, builds and times in the same run.
PRE_ISSUE14_COMMIT = "c6f3b78936b263981dc633b655f5aede372c4a12"

#: Relative coordinates of the Pinocchio tree (torso and swing thigh both hang off the hip):
#: q = S theta, q = (th1, th2 - th1, th3 - th2, th4 - th2, th5 - th4).
_S = np.array(
    [
        [1.0, 0, 0, 0, 0],
        [-1, 1, 0, 0, 0],
        [0, -1, 1, 0, 0],
        [0, -1, 0, 1, 0],
        [0, 0, 0, -1, 1],
    ]
)
_STANDING = np.array([0.0, 0.0, 0.0, math.pi, math.pi])


@dataclass(frozen=True)
class Settings:
    """Repetition counts of one run."""

    quick: bool
    single_rounds: int  # timed rounds of the single-state contenders
    calls_per_round: int  # calls per timed round (each on a different random state)
    pool: int  # random states cycled through by the single-state contenders
    batch_size: int  # states per batched call
    batch_rounds: int  # timed rounds of the batched contenders
    plant_seconds: float  # simulated time per plant run, s
    plant_reps: int  # plant runs


FULL = Settings(False, 10_000, 5, 2000, 10_000, 60, 5.0, 20)
QUICK = Settings(True, 300, 5, 500, 1_000, 8, 1.0, 2)


def _progress(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


# -- timing helpers ------------------------------------------------------------------------


def stats(us: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Median, 99th percentile, min and max of timings (same unit as given), and the count."""
    a = np.asarray(us, dtype=float)
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "min": float(a.min()),
        "max": float(a.max()),
        "n": int(a.size),
    }


def interleaved(
    contenders: dict[str, tuple[Callable[[int], None], int]], rounds: int
) -> dict[str, np.ndarray]:
    """Time ``rounds`` rounds; in each, every contender ``fn(round)`` runs once, in rotating
    order. ``contenders[name] = (fn, per)``: ``fn`` does ``per`` units of work (calls or
    states). Returns per-unit times in microseconds, one per round. GC is off while timing."""
    names = list(contenders)
    out = {name: np.empty(rounds) for name in names}
    clock = time.perf_counter_ns
    gc_on = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for fn, _ in contenders.values():  # warm-up
            fn(0)
        tick = max(rounds // 4, 1)
        for r in range(rounds):
            if r % tick == 0 and r:
                _progress("  " + bar(r, rounds, "rounds"))
            k = r % len(names)
            for name in names[k:] + names[:k]:
                fn, per = contenders[name]
                t0 = clock()
                fn(r)
                out[name][r] = (clock() - t0) / per / 1000.0
    finally:
        if gc_on:
            gc.enable()
    return out


def _ratio(num: np.ndarray, den: np.ndarray) -> dict[str, float]:
    """Ratio of medians, and the median of the round-by-round (paired) ratios."""
    return {
        "of_medians": float(np.median(num) / np.median(den)),
        "paired_median": float(np.median(num / den)),
    }


def _meets(key: str, value: float) -> bool:
    op, target = TARGETS[key]
    return value <= target if op == "<=" else value >= target


# -- model section ---------------------------------------------------------------------------


def random_states(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta rad, dtheta rad/s, u N m), each (n, 5): angles within +-pi of standing, rates
    up to 4 rad/s, torques up to 300 N m (as in the tests)."""
    rng = np.random.default_rng(seed)
    theta = _STANDING + rng.uniform(-math.pi, math.pi, (n, 5))
    dtheta = rng.uniform(-4.0, 4.0, (n, 5))
    u = rng.uniform(-300.0, 300.0, (n, 5))
    return theta, dtheta, u


class LambdifyModel:
    """Forward dynamics from sympy ``lambdify`` (numpy, CSE) of D and H dtheta + G of
    :func:`biped_codegen.symbolic.derive.derive`, solved with ``numpy.linalg.solve``."""

    def __init__(self, params: Params) -> None:
        import sympy as sp

        from biped_codegen.symbolic.derive import derive

        m = derive()
        args = [*m.theta, *m.dtheta, *m.p]
        bias = m.H * m.dtheta + m.G
        # Matrix form for one state (returns ndarrays), flat lists for arrays of states.
        self._D = sp.lambdify(args, m.D, modules="numpy", cse=True)
        self._bias = sp.lambdify(args, bias, modules="numpy", cse=True)
        self._D_flat = sp.lambdify(args, list(m.D), modules="numpy", cse=True)
        self._bias_flat = sp.lambdify(args, list(bias), modules="numpy", cse=True)
        self.p = [float(v) for v in params.vector()]
        self._RT = np.ascontiguousarray(R.T)

    def single(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray) -> np.ndarray:
        """theta'' (5,), rad/s^2, of one state (python floats into the lambdified code)."""
        a = (*theta.tolist(), *dtheta.tolist(), *self.p)
        return np.linalg.solve(self._D(*a), self._RT @ u - self._bias(*a)[:, 0])

    def batch(self, theta: np.ndarray, dtheta: np.ndarray, u: np.ndarray) -> np.ndarray:
        """theta'' (N, 5), rad/s^2, of N states: lambdified over arrays, batched solve."""
        n = theta.shape[0]
        a = (*theta.T, *dtheta.T, *self.p)
        D = np.empty((n, 25))
        for i, v in enumerate(self._D_flat(*a)):
            D[:, i] = v  # broadcasts constant entries
        b = np.empty((n, 5))
        for i, v in enumerate(self._bias_flat(*a)):
            b[:, i] = v
        return np.linalg.solve(D.reshape(n, 5, 5), (u @ R - b)[..., None])[..., 0]


def pinocchio_model(params: Params) -> Any:
    """The five-link tree as a ``pinocchio.Model`` of revolute-Z joints.

    Joints: ankle (at the origin) -> knee -> hip; the torso and the swing thigh are both
    children of the hip, the swing knee a child of the swing thigh. Each link points along
    its frame's +y; the CoM of link i sits d_i from its lower end (the far end for the swing
    thigh and shank). The plane is mirrored (pinocchio x = -x), so q = S theta with
    :data:`_S` and the torques are tau = S^-T R^T u. Gravity is -g along y.
    """
    import pinocchio as pin

    l, m, inertia, d = params.length, params.mass, params.inertia, params.com_distance
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0.0, -params.gravity, 0.0]), np.zeros(3))

    def link(parent: int, offset: float, i: int, com: float, name: str) -> int:
        jid = model.addJoint(
            parent, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([0.0, offset, 0.0])), name
        )
        body = pin.Inertia(m[i], np.array([0.0, com, 0.0]), np.diag([inertia[i]] * 3))
        model.appendBodyToJoint(jid, body, pin.SE3.Identity())
        return jid

    ankle = link(0, 0.0, 0, d[0], "ankle")
    knee = link(ankle, l[0], 1, d[1], "knee")
    link(knee, l[1], 2, d[2], "hip_torso")
    swing_hip = link(knee, l[1], 3, l[3] - d[3], "hip_swing")
    link(swing_hip, l[3], 4, l[4] - d[4], "knee_swing")
    return model


def _max_rel(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max |b| over all elements (dimensionless)."""
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def bench_model(model: CompiledModel, cfg: Settings) -> dict[str, Any]:
    """Forward-dynamics timings (us per call, or per state when batched) and their ratios."""
    params = default_params()
    p = params.vector()
    fd = model.forward_dynamics
    calls = cfg.calls_per_round
    th, dth, u = random_states(cfg.pool, seed=1)
    states = [(th[i].copy(), dth[i].copy(), u[i].copy()) for i in range(cfg.pool)]
    span = cfg.pool - calls

    def window(r: int) -> list:
        s = (r * calls) % span
        return states[s : s + calls]

    _progress("model: deriving the sympy model and lambdifying D, H dtheta + G ...")
    t0 = time.perf_counter()
    lam = LambdifyModel(params)
    lambdify_s = time.perf_counter() - t0

    def run_ours(r: int) -> None:
        for a, b, c in window(r):
            fd(a, b, c, p)

    def run_lambdify(r: int) -> None:
        single = lam.single
        for a, b, c in window(r):
            single(a, b, c)

    ext = model.external("forward_dynamics")

    def run_external(r: int) -> None:
        for a, b, c in window(r):
            ext(a, b, c, p)

    from biped_codegen.compiled import CFunction

    ctypes_fd = CFunction(model._lib, "forward_dynamics",
                          model.manifest["functions"]["forward_dynamics"])  # no extension

    def run_ctypes(r: int) -> None:
        for a, b, c in window(r):
            ctypes_fd(a, b, c, p)

    contenders: dict[str, tuple[Callable[[int], None], int]] = {
        "ours": (run_ours, calls),
        "ours_ctypes": (run_ctypes, calls),
        "lambdify": (run_lambdify, calls),
        "casadi_external": (run_external, calls),
    }
    module = model.extension
    if module is not None:
        raw = module.forward_dynamics

        def run_ext_checked(r: int) -> None:
            for a, b, c in window(r):
                raw(a, b, c, p)

        def run_ext_unchecked(r: int) -> None:
            module.set_check(False)
            for a, b, c in window(r):
                raw(a, b, c, p)
            module.set_check(True)

        contenders["extension_raw"] = (run_ext_checked, calls)
        contenders["extension_raw_no_check"] = (run_ext_unchecked, calls)
    result: dict[str, Any] = {"library": str(model.library_path),
                              "library_created": model.manifest.get("created")}
    checks: dict[str, float] = {}
    try:
        import pinocchio as pin

        pmodel = pinocchio_model(params)
        pdata = pmodel.createData()
        s_inv_t = np.linalg.inv(_S).T
        pin_states = [(_S @ a, _S @ b, s_inv_t @ (R.T @ c)) for a, b, c in states]
        aba = pin.aba

        def pin_window(r: int) -> list:
            s = (r * calls) % span
            return pin_states[s : s + calls]

        def run_pin(r: int) -> None:
            for q, v, tau in pin_window(r):
                aba(pmodel, pdata, q, v, tau)

        contenders["pinocchio_aba"] = (run_pin, calls)
        ours = np.array([fd(a, b, c, p) for a, b, c in states[:200]])
        theirs = np.array([np.linalg.solve(_S, aba(pmodel, pdata, *s)) for s in pin_states[:200]])
        checks["pinocchio_max_rel_diff"] = _max_rel(theirs, ours)
        result["pinocchio_version"] = pin.__version__
    except ImportError:
        result["pinocchio_aba"] = {"skipped": "pinocchio is not installed"}

    _progress(f"model: single state, {cfg.single_rounds} rounds x {calls} calls x "
              f"{len(contenders)} contenders, interleaved ...")
    single = interleaved(contenders, cfg.single_rounds)

    n = cfg.batch_size
    TH, DTH, U = random_states(n, seed=2)
    contenders_b: dict[str, tuple[Callable[[int], None], int]] = {
        "ours": (lambda r: fd(TH, DTH, U, p), n),
        "lambdify_vectorised": (lambda r: lam.batch(TH, DTH, U), n),
    }
    _progress(f"model: batches of {n} states, {cfg.batch_rounds} rounds x 2 contenders ...")
    batched = interleaved(contenders_b, cfg.batch_rounds)

    ours_b = fd(TH, DTH, U, p)
    checks["lambdify_max_rel_diff"] = _max_rel(lam.batch(TH, DTH, U), ours_b)
    checks["lambdify_single_max_rel_diff"] = _max_rel(
        np.array([lam.single(a, b, c) for a, b, c in states[:200]]),
        np.array([fd(a, b, c, p) for a, b, c in states[:200]]),
    )
    checks["ours_single_vs_batched_max_rel_diff"] = _max_rel(
        np.array([fd(TH[i], DTH[i], U[i], p) for i in range(200)]), ours_b[:200]
    )

    result.update(
        {
            "unit": "us per call (single); us per state (batched)",
            "calls_per_round": calls,
            "random_states": cfg.pool,
            "batch_size": n,
            "sympy_setup_s": lambdify_s,
            "single": {name: stats(v) for name, v in single.items()},
            "batched": {name: stats(v) for name, v in batched.items()},
        }
    )
    ratios = {
        "ctypes_over_ours_single": _ratio(single["ours_ctypes"], single["ours"]),
        "lambdify_over_ours_single": _ratio(single["lambdify"], single["ours"]),
        "lambdify_vec_over_ours_batched": _ratio(batched["lambdify_vectorised"],
                                                 batched["ours"]),
        "external_over_ours_single": _ratio(single["casadi_external"], single["ours"]),
    }
    if "pinocchio_aba" in single:
        ratios["pinocchio_over_ours_single"] = _ratio(single["pinocchio_aba"], single["ours"])
    result["ratios"] = ratios
    result["extension"] = module is not None
    if module is not None:  # the price of the NaN/inf check, and of the Python method layer
        result["validation_us"] = (result["single"]["extension_raw"]["median"]
                                   - result["single"]["extension_raw_no_check"]["median"])
        result["method_layer_us"] = (result["single"]["ours"]["median"]
                                     - result["single"]["extension_raw"]["median"])
    checks["ctypes_vs_ours_max_rel_diff"] = _max_rel(
        np.array([ctypes_fd(a, b, c, p)[0] for a, b, c in states[:200]]),
        np.array([fd(a, b, c, p) for a, b, c in states[:200]]))
    result["checks"] = checks
    result["targets"] = {
        "single_us": TARGETS["single_us"],
        "pinocchio_over_ours_single": TARGETS["pinocchio_over_ours_single"],
        "batched_us_per_state": TARGETS["batched_us_per_state"],
        "lambdify_over_ours_single": TARGETS["lambdify_over_ours_single"],
        "lambdify_vec_over_ours_batched": TARGETS["lambdify_vec_over_ours_batched"],
    }
    result["meets"] = {
        "single_us": _meets("single_us", result["single"]["ours"]["median"]),
        "pinocchio_over_ours_single": ("pinocchio_over_ours_single" in ratios and _meets(
            "pinocchio_over_ours_single", ratios["pinocchio_over_ours_single"]["of_medians"])),
        "batched_us_per_state": _meets("batched_us_per_state",
                                       result["batched"]["ours"]["median"]),
        "lambdify_over_ours_single": _meets(
            "lambdify_over_ours_single", ratios["lambdify_over_ours_single"]["of_medians"]),
        "lambdify_vec_over_ours_batched": _meets(
            "lambdify_vec_over_ours_batched",
            ratios["lambdify_vec_over_ours_batched"]["of_medians"]),
    }
    return result


# -- plant section ---------------------------------------------------------------------------

#: PD gains of the plant benchmark (N m/rad, N m s/rad) and the torque clip (N m).
PD_KP, PD_KD, PD_CLIP = 300.0, 30.0, 300.0


def bench_plant(model: CompiledModel, cfg: Settings) -> dict[str, Any]:
    """Wall time of ``cfg.plant_seconds`` simulated seconds of the plant alone (contacts and
    falls off) from the start pose in SSP under u = clip(-Kp (phi - phi0) - Kd phi')."""
    from biped_codegen.plant import Plant, PlantConfig
    from biped_codegen.poses import start_pose

    config = PlantConfig(contacts=False, falls=False)
    plant = Plant(config=config, model=model)
    theta0 = start_pose()
    phi0 = R @ theta0
    n_steps = round(cfg.plant_seconds / config.dt)
    walls, per_sub, deviation = [], [], 0.0
    substeps = 0
    clip = np.clip
    for rep in range(cfg.plant_reps):
        meas = plant.reset(theta0, np.zeros(5), phase="SSP")
        dev = 0.0
        gc.collect()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            e = R @ meas.theta - phi0
            u = clip(-PD_KP * e - PD_KD * (R @ meas.dtheta), -PD_CLIP, PD_CLIP)
            meas = plant.step(u)
        wall = time.perf_counter() - t0
        dev = float(np.max(np.abs(R @ meas.theta - phi0)))
        deviation = max(deviation, dev)
        substeps = plant.substeps_taken
        walls.append(wall)
        per_sub.append(wall / substeps * 1e6)
        _progress("plant: " + bar(rep + 1, cfg.plant_reps,
                                   f"{cfg.plant_seconds:g} s simulated in {wall:.3f} s wall"))

    # The compiled floor: one ssp_steps call integrates one control interval.
    steps_fn = model.fn("ssp_steps")
    n_sub = model.n_substeps
    x0 = np.concatenate((theta0, np.zeros(5)))
    hs = np.full((1, n_sub), config.h)
    u0 = np.zeros(5)
    p = plant.p_true

    def run_steps(r: int) -> None:
        for _ in range(10):
            steps_fn(x0, u0, p, plant.fric, hs)

    floor = interleaved({"ssp_steps": (run_steps, 10)}, 200 if cfg.quick else 1000)
    floor_us = stats(floor["ssp_steps"] / n_sub)

    wall = stats(walls)
    sim_over_wall = cfg.plant_seconds / wall["median"]
    wall_per_5s = wall["median"] * 5.0 / cfg.plant_seconds
    _progress("plant: MuJoCo alone under the same PD ...")
    mujoco_result = bench_mujoco(model, cfg)
    _progress("plant: the nominal walk replayed, contact_check ideal and strict ...")
    checks = bench_contact_checks(model, cfg)
    return {
        "mujoco": mujoco_result,
        "contact_checks": checks,
        "sim_seconds": cfg.plant_seconds,
        "runs": cfg.plant_reps,
        "control_interval_s": config.dt,
        "substep_s": config.h,
        "substeps_per_run": substeps,
        "gains": {"kp": PD_KP, "kd": PD_KD, "clip_nm": PD_CLIP},
        "wall_s": wall,
        "sim_over_wall": {
            "median": sim_over_wall,
            "p99": cfg.plant_seconds / wall["p99"],  # the slow tail, as a ratio
        },
        "wall_s_per_5s_simulated": wall_per_5s,
        "us_per_substep": stats(per_sub),
        "compiled_us_per_substep": floor_us,
        "python_share": 1.0 - floor_us["median"] / stats(per_sub)["median"],
        "max_joint_deviation_deg": math.degrees(deviation),
        "targets": {
            "plant_sim_over_wall": TARGETS["plant_sim_over_wall"],
            "plant_wall_s_per_5s": TARGETS["plant_wall_s_per_5s"],
        },
        "meets": {
            "plant_sim_over_wall": _meets("plant_sim_over_wall", sim_over_wall),
            "plant_wall_s_per_5s": _meets("plant_wall_s_per_5s", wall_per_5s),
        },
    }


# -- prediction section ----------------------------------------------------------------------

#: The prediction's variants (controller.solver.options; {} = today's default).
PREDICTION_VARIANTS: dict[str, dict[str, Any]] = {
    "rk4x2_external_auto": {},
    "rk4x1_external_auto": {"prediction_substeps": 1},
    "rk4x2_external_forward": {"prediction_jacobian": "forward"},
    "rk4x2_external_reverse": {"prediction_jacobian": "reverse"},
    "rk4x2_inline_auto": {"prediction_dynamics": "inline"},
}
#: The walks the problems and horizons are recorded from, and their length (s).
PREDICTION_RECORD = (("nominal", 6.0), ("slow-disturbance", 6.0))
#: Reference integration of one interval: RK4 sub-steps (the plant's).
_TRUTH_SUBSTEPS = 60
#: The integrators' friction vector without friction (disturbances.combined_friction).
_NO_FRICTION = np.array([0.0, 0.0, 1.0, 0.0])


@dataclass
class _Recorded:
    """What one control step of a recorded walk leaves: the plant's state before it, the
    packed data of the prediction (the full plan after the three solves), each NMPC's
    (key, U0, P), and the disturbance estimate (N m)."""

    scenario: str
    state: Any
    dsp: bool
    P: np.ndarray
    tau_hat: np.ndarray
    solves: list[tuple[tuple[str, bool], np.ndarray, np.ndarray]]


def _controller_config(base: Any, options: dict[str, Any]) -> Any:
    """``base`` (a ControllerConfig) with ``options`` merged into solver.options."""
    from dataclasses import replace

    return replace(base, solver=replace(base.solver, options={**base.solver.options,
                                                              **options}))


def record_walk(name: str, t_max: float, model: CompiledModel) -> tuple[list[_Recorded], Any]:
    """Run scenario ``name`` (default controller) for ``t_max`` s and record every control
    step; returns (the records, the plant)."""
    from biped_codegen.control.series import Controller
    from biped_codegen.poses import start_pose
    from biped_codegen.scenarios import SCENARIOS, get_scenario, make_observer, make_plant
    from biped_codegen.types import Phase

    sc = get_scenario(dict(SCENARIOS[name], name=name, t_max=t_max))
    plant = make_plant(sc, model)
    observer = make_observer(sc, model)
    ctrl = Controller(sc.params, sc.controller, model=model, observer=observer, dt=sc.plant.dt)
    step_solves: list = []
    for key, solver in ctrl.solvers.items():
        def wrapped(U0, P, _solve=solver.solve, _key=key):
            step_solves.append((_key, np.array(U0, dtype=float), np.array(P, dtype=float)))
            return _solve(U0, P)
        solver.solve = wrapped  # type: ignore[method-assign]
    theta0 = start_pose(sc.params)
    meas = plant.reset(theta0, np.zeros(5), Phase.DSP)
    ctrl.reset(start=(theta0, np.zeros(5)))
    plan_at = ctrl.layout.fields
    i_plan = list(plan_at).index("plan")
    off = sum(list(plan_at.values())[:i_plan])
    out: list[_Recorded] = []
    for _ in range(int(round(t_max / sc.plant.dt))):
        state = plant.state
        step_solves.clear()
        u = ctrl.step(meas)
        plan = np.column_stack((u, ctrl.plan[:, :-1]))  # before the shift of ctrl.step
        P = step_solves[-1][2].copy()
        P[off : off + plan.size] = plan.ravel(order="F")
        out.append(_Recorded(name, state, Phase.parse(meas.phase) is Phase.DSP, P,
                             ctrl.tau_hat.copy(), list(step_solves)))
        meas = plant.step(u, lift_off=ctrl.lift_off, inner=ctrl.inner)
        if plant.fall is not None:
            break
    return out, plant


def _integrate(model: CompiledModel, state: Any, dsp: bool, torques: np.ndarray,
               p: np.ndarray, fric: np.ndarray, stab: float, dt: float) -> np.ndarray:
    """theta (5, N) at the end of each interval: RK4 at the plant's sub-step, torques held
    per interval (N m, (5, N)), without events; DSP with the rear foot where it is."""
    steps = model.fn("dsp_steps" if dsp else "ssp_steps")
    n_sub = model.n_substeps
    hs = np.full((1, n_sub), dt / _TRUTH_SUBSTEPS)
    hs[0, _TRUTH_SUBSTEPS:] = 0.0
    x = np.concatenate((state.theta, state.dtheta))
    contact = np.array([(state.rear_x or 0.0) - state.base_x, 0.0])
    out = []
    for k in range(torques.shape[1]):
        if dsp:
            X = steps(x, torques[:, k], p, fric, contact, [stab], hs)[0]
        else:
            X = steps(x, torques[:, k], p, fric, hs)[0]
        x = X[:, _TRUTH_SUBSTEPS - 1]
        out.append(x[:5])
    return np.column_stack(out)


def bench_prediction(model: CompiledModel, cfg: Settings) -> dict[str, Any]:
    """The prediction's cost against its accuracy, per variant (PREDICTION_VARIANTS): us per
    compiled residual+Jacobian evaluation and per C Gauss-Newton solve on problems recorded
    from a nominal and a slow-disturbance walk; max |dtheta| (rad) over the horizon between
    the prediction and the true plant under the same torques (the plan of that step, held,
    plus the plant's disturbances; no events), and between the prediction and its own model
    integrated finely (the integration error alone); with the full run, the nominal walk's
    distance and steps with each variant."""
    from biped_codegen.control import jit
    from biped_codegen.control.config import ControllerConfig
    from biped_codegen.control.nlp import Problem
    from biped_codegen.control.series import SERIES, Controller
    from biped_codegen.scenarios import SCENARIOS, run_scenario

    variants = dict(PREDICTION_VARIANTS)
    costed = list(variants) if not cfg.quick else ["rk4x2_external_auto"]
    if cfg.quick:
        variants = {k: variants[k] for k in ("rk4x2_external_auto", "rk4x1_external_auto")}
    records: list[_Recorded] = []
    plants: dict[str, Any] = {}
    for name, t_max in PREDICTION_RECORD:
        t_max = 1.0 if cfg.quick else t_max
        _progress(f"prediction: recording {name} ({t_max:g} s) ...")
        recs, plants[name] = record_walk(name, t_max, model)
        records += recs
    horizon = ControllerConfig().paper.horizon
    # Horizons inside one phase and one stance (no event within the next N intervals).
    usable = []
    by_walk: dict[str, list[int]] = {}
    for i, r in enumerate(records):
        by_walk.setdefault(r.scenario, []).append(i)
    for idx in by_walk.values():
        for j, i in enumerate(idx[: len(idx) - horizon]):
            s0 = records[i].state
            if all(records[idx[j + k]].state.phase == s0.phase
                   and records[idx[j + k]].state.steps == s0.steps for k in range(1, horizon + 1)):
                usable.append(i)
    stride = max(len(usable) // (40 if cfg.quick else 400), 1)
    sample = usable[::stride]
    dt = 0.02
    truths, refs = [], []
    for i in sample:
        r = records[i]
        plant = plants[r.scenario]
        plan = r.P[10 : 10 + 5 * horizon].reshape(5, horizon, order="F")
        truths.append(_integrate(model, r.state, r.dsp, plan + plant.tau_ext[:, None],
                                 plant.p_true, plant.fric, plant.config.baumgarte, dt))
        refs.append(_integrate(model, r.state, r.dsp, plan + r.tau_hat[:, None], plant.p_nom,
                               _NO_FRICTION, 0.0, dt))
    result: dict[str, Any] = {"horizon": horizon, "samples": len(sample),
                              "usable_horizons": len(usable), "recorded_steps": len(records),
                              "variants": {}}
    controllers: dict[str, Any] = {}
    for key, options in variants.items():
        ccfg = _controller_config(ControllerConfig(), options)
        t0 = time.perf_counter()
        if key in costed:
            _progress(f"prediction: {key}: the six NMPCs (compiled when not cached) ...")
            ctrl = Controller(model=model, config=ccfg)
            controllers[key] = ctrl
            build = {"seconds": time.perf_counter() - t0, "built": list(jit.LAST_BUILD["built"])}
            problems = ctrl.problems
        else:  # accuracy only: the problems, not compiled
            params = default_params()
            problems = {(n, dsp): Problem(f"{n}_{'dsp' if dsp else 'ssp'}", j, dsp, f, ccfg,
                                          model, dt, (params.heel, params.toe))
                        for n, j, f in SERIES for dsp in (False, True)}
            build = None
        err_plant, err_model, lens = [], [], []
        for i, truth, ref in zip(sample, truths, refs, strict=True):
            r = records[i]
            prob = problems[("stance", r.dsp)]
            U = r.P[10 : 10 + 5 * horizon].reshape(5, horizon, order="F")[list(prob.own), :]
            _, th = prob.predict(U.ravel(order="F"), r.P)
            th = np.asarray(th)
            err_plant.append(float(np.max(np.abs(th - truth))))
            err_model.append(float(np.max(np.abs(th - ref))))
            lens.append(r.scenario)
        ep, em = np.array(err_plant), np.array(err_model)
        nominal = np.array([s == "nominal" for s in lens])
        entry: dict[str, Any] = {
            "options": options,
            "max_dtheta_vs_plant_rad": {
                "nominal": float(ep[nominal].max()) if nominal.any() else None,
                "slow-disturbance": float(ep[~nominal].max()) if (~nominal).any() else None,
                "median_nominal": float(np.median(ep[nominal])) if nominal.any() else None},
            "max_dtheta_vs_model_rad": float(em.max()),
            "median_dtheta_vs_model_rad": float(np.median(em)),
            "build": build,
        }
        if key in controllers:
            entry["instructions"] = {
                f"{n}_{'dsp' if d else 'ssp'}": _compiled_resjac(controllers[key].problems[(n, d)])
                .n_instructions() for n, d in controllers[key].problems}
        result["variants"][key] = entry
    # Costs, interleaved round by round over recorded problems.
    solves = [s for i in range(0, len(records), max(len(records) // 300, 1))
              for s in records[i].solves]
    rounds = 200 if cfg.quick else 3000
    contenders: dict[str, tuple[Callable[[int], None], int]] = {}
    fns: dict[str, Any] = {}
    for key in costed:
        ctrl = controllers[key]
        nlps = {k: s.nlp for k, s in ctrl.solvers.items()}

        def run_resjac(r: int, nlps=nlps, ctrl=ctrl) -> None:
            k, U0, P = solves[r % len(solves)]
            prob = ctrl.problems[k]
            nlps[k].functions[prob.resjac.name()](U0, P, check=False)

        def run_solve(r: int, ctrl=ctrl) -> None:
            k, U0, P = solves[r % len(solves)]
            ctrl.solvers[k].solve(U0, P)

        contenders[f"{key}/resjac"] = (run_resjac, 1)
        contenders[f"{key}/solve"] = (run_solve, 1)
        fns[key] = ctrl
    _progress(f"prediction: costs, {rounds} rounds x {len(contenders)} contenders over "
              f"{len(solves)} recorded problems ...")
    timing = interleaved(contenders, rounds)
    ref_key = "rk4x2_external_auto"
    ref_sol = [controllers[ref_key].solvers[k].solve(U0, P) for k, U0, P in solves]
    for key in costed:
        entry = result["variants"][key]
        entry["resjac_us"] = stats(timing[f"{key}/resjac"])
        entry["solve_us"] = stats(timing[f"{key}/solve"])
        sol = [controllers[key].solvers[k].solve(U0, P) for k, U0, P in solves]
        du = [float(np.max(np.abs(a[0] - b[0]))) for a, b in zip(sol, ref_sol, strict=True)]
        same_it = [a[1].iterations == b[1].iterations for a, b in zip(sol, ref_sol, strict=True)]
        entry["vs_default"] = {"max_abs_dU_nm": max(du), "same_iterations": float(np.mean(same_it)),
                               "mean_iterations": float(np.mean([s[1].iterations for s in sol]))}
        if key != ref_key:
            entry["resjac_over_default"] = (entry["resjac_us"]["median"]
                                            / result["variants"][ref_key]["resjac_us"]["median"])
            entry["solve_over_default"] = (entry["solve_us"]["median"]
                                           / result["variants"][ref_key]["solve_us"]["median"])
    result["problems_timed"] = len(solves)
    if not cfg.quick:  # behaviour: the nominal walk with each variant
        for key in costed:
            options = variants[key]
            _progress(f"prediction: nominal walk with {key} ...")
            sc = dict(SCENARIOS["nominal"], name="nominal")
            if options:
                sc["controller"] = {"solver": {"options": options}}
            s = run_scenario(sc).summary
            result["variants"][key]["nominal_walk"] = {
                "distance_m": s["distance_m"], "steps": s["steps"], "fell": s["fell"],
                "step_lengths_m": s.get("step_lengths_m"),
                "control_step_ms": s["control_step_ms"]}
        d0 = result["variants"][ref_key]["nominal_walk"]
        for key in costed:
            w = result["variants"][key]["nominal_walk"]
            w["identical_to_default"] = (w["distance_m"] == d0["distance_m"]
                                         and w["steps"] == d0["steps"])
    return result


def _pd_run(plant: Any, seconds: float, theta0: np.ndarray, dt: float) -> tuple[float, float]:
    """(wall s, max joint deviation rad) of ``seconds`` of ``plant`` alone from ``theta0`` in
    SSP under the bench's joint PD law."""
    phi0 = R @ theta0
    meas = plant.reset(theta0, np.zeros(5), phase="SSP")
    clip = np.clip
    gc.collect()
    t0 = time.perf_counter()
    for _ in range(round(seconds / dt)):
        e = R @ meas.theta - phi0
        meas = plant.step(clip(-PD_KP * e - PD_KD * (R @ meas.dtheta), -PD_CLIP, PD_CLIP))
    wall = time.perf_counter() - t0
    return wall, float(np.max(np.abs(R @ meas.theta - phi0)))


def bench_mujoco(model: CompiledModel, cfg: Settings) -> dict[str, Any]:
    """Real-time factor of the MuJoCo plant alone (``mujoco_plant.MujocoPlant``) under the
    hybrid plant's PD bench (contact always on, falls off); skipped without mujoco."""
    try:
        import mujoco
    except ImportError:
        return {"skipped": "mujoco is not installed (pip install '.[mujoco]')"}
    from biped_codegen.mujoco_plant import make_plant
    from biped_codegen.plant import PlantConfig
    from biped_codegen.poses import start_pose

    config = PlantConfig(engine="mujoco", falls=False)
    plant = make_plant(config=config, model=model)
    reps = max(cfg.plant_reps // 4, 1)
    walls, dev = [], 0.0
    for rep in range(reps):
        wall, d = _pd_run(plant, cfg.plant_seconds, start_pose(), config.dt)
        walls.append(wall)
        dev = max(dev, d)
        _progress("plant: mujoco " + bar(rep + 1, reps, f"{cfg.plant_seconds:g} s simulated "
                                         f"in {wall:.3f} s wall"))
    wall_s = stats(walls)
    return {"mujoco_version": mujoco.__version__, "timestep_s": config.mujoco_timestep,
            "sim_seconds": cfg.plant_seconds, "runs": reps, "wall_s": wall_s,
            "sim_over_wall": {"median": cfg.plant_seconds / wall_s["median"],
                              "p99": cfg.plant_seconds / wall_s["p99"]},
            "max_joint_deviation_deg": math.degrees(dev)}


#: The permissive ground of the strict-check timing: the checks run at every sub-step and pass.
STRICT_BENCH_MU, STRICT_BENCH_FOOT_M = 1000.0, 1.0


def bench_contact_checks(model: CompiledModel, cfg: Settings) -> dict[str, Any]:
    """Real-time factor of the hybrid plant replaying the nominal walk's torques and lift-off
    requests (recorded once in closed loop), contacts and falls on, with contact_check
    "ideal" and "strict". Strict's first violation ends a run (the nominal's first sub-step
    slips), so the strict run stands on a permissive ground (mu STRICT_BENCH_MU, a foot
    STRICT_BENCH_FOOT_M each way): the same checks, evaluated and passed."""
    from dataclasses import replace

    from biped_codegen.control.series import Controller
    from biped_codegen.plant import Plant, PlantConfig
    from biped_codegen.poses import start_pose
    from biped_codegen.types import Phase

    params = default_params()
    theta0 = start_pose(params)
    plant = Plant(params, config=PlantConfig(), model=model)
    ctrl = Controller(params, model=model)
    meas = plant.reset(theta0, np.zeros(5), Phase.DSP)
    ctrl.reset(start=(theta0, np.zeros(5)))
    seconds = 1.0 if cfg.quick else 5.0
    commands = []
    for _ in range(round(seconds / plant.config.dt)):
        u = ctrl.step(meas)
        commands.append((u, ctrl.lift_off))
        meas = plant.step(u, lift_off=ctrl.lift_off)
        if plant.fall is not None:
            break
    runs = {"ideal": (params, PlantConfig(contact_check="ideal")),
            "strict": (replace(params, heel=STRICT_BENCH_FOOT_M, toe=STRICT_BENCH_FOOT_M),
                       PlantConfig(contact_check="strict", mu=STRICT_BENCH_MU))}
    reps = 3 if cfg.quick else 10
    out: dict[str, Any] = {"replayed_s": len(commands) * plant.config.dt, "runs": reps,
                           "strict_ground": {"mu": STRICT_BENCH_MU,
                                             "heel_toe_m": STRICT_BENCH_FOOT_M}}
    walls: dict[str, list[float]] = {k: [] for k in runs}
    ended: dict[str, Any] = {}
    for rep in range(reps):
        for mode in (list(runs) if rep % 2 == 0 else list(runs)[::-1]):
            prm, pcfg = runs[mode]
            pl = Plant(prm, config=pcfg, model=model)
            pl.reset(theta0, np.zeros(5), Phase.DSP)
            gc.collect()
            t0 = time.perf_counter()
            for u, lift in commands:
                pl.step(u, lift_off=lift)
                if pl.fall is not None:
                    break
            walls[mode].append(time.perf_counter() - t0)
            ended[mode] = {"simulated_s": pl.state.t,
                           "fall": None if pl.fall is None else pl.fall.reason,
                           "contact_violations": dict(pl.validity.contact_violations)}
    for mode in runs:
        w = stats(walls[mode])
        sim = ended[mode]["simulated_s"]
        out[mode] = {**ended[mode], "wall_s": w,
                     "sim_over_wall": {"median": sim / w["median"], "p99": sim / w["p99"]}}
    out["strict_over_ideal_wall"] = (out["strict"]["wall_s"]["median"]
                                     / out["ideal"]["wall_s"]["median"])
    out["meets"] = {"plant_sim_over_wall_strict": _meets(
        "plant_sim_over_wall", out["strict"]["sim_over_wall"]["median"])}
    return out


# -- codegen section -------------------------------------------------------------------------

_STAGE = re.compile(r"^codegen: (.+?)\s+([0-9.]+) s$")
_COMPILED = re.compile(r"^\s+compiled (\S+)\s+([0-9.]+) s$")


def bench_codegen() -> dict[str, Any]:
    """Wall seconds of ``python -m codegen --force`` from the repository root, with the
    per-stage lines it prints."""
    cmd = [sys.executable, "-m", "codegen", "--force"]
    _progress(f"codegen: running {' '.join(cmd[1:])} in {ROOT} (rewrites the library) ...")
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    lines = res.stdout.splitlines()
    stages: dict[str, float] = {}
    compiled: dict[str, float] = {}
    for line in lines:
        if m := _STAGE.match(line):
            stages[m.group(1)] = float(m.group(2))
        elif m := _COMPILED.match(line):
            compiled[m.group(1)] = float(m.group(2))
    out: dict[str, Any] = {
        "command": "python -m codegen --force",
        "wall_s": wall,
        "returncode": res.returncode,
        "stages_s": stages,
        "compiled_s": compiled,
        "lines": lines,
    }
    if res.returncode != 0:
        out["stderr_tail"] = res.stderr.splitlines()[-20:]
    return out


#: Run in the old tree by :func:`bench_pre_issue`: a warm-up walk (its NMPC libraries are
#: built then), then the timed ``nominal`` walk; one JSON line on stdout. Only the API both
#: versions share (``SCENARIOS``, ``run_scenario``, the summary's keys).
_PRE_ISSUE_SCRIPT = """
import copy, json
import biped_codegen
from biped_codegen.scenarios import SCENARIOS, run_scenario
sc = dict(copy.deepcopy(SCENARIOS["nominal"]), name="nominal")
run_scenario(dict(sc, t_max=0.2))
s = run_scenario(sc).summary
print(json.dumps({"package": biped_codegen.__file__, "control_step_ms": s["control_step_ms"],
                  "distance_m": s["distance_m"], "steps": s["steps"], "solves": s["solves"],
                  "solver_failures": s["solver_failures"], "fell": s["fell"]}))
"""


def bench_pre_issue(commit: str = PRE_ISSUE14_COMMIT, repo: Path = ROOT) -> dict[str, Any]:
    """The default control step (ms) of the repository at ``commit``, timed in this run: its
    tree from ``git archive`` in a temporary folder, its ``python -m codegen`` there, then its
    ``nominal`` walk in a subprocess with that tree first on the path (this interpreter, so
    the same libraries). ``{"commit", "error"}`` when git, the commit or a stage fails."""
    import tempfile

    out: dict[str, Any] = {"commit": commit}
    with tempfile.TemporaryDirectory(prefix="biped-pre-issue-") as tmp:
        tree = Path(tmp)
        try:
            archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar",
                                      commit], capture_output=True, check=False)
        except OSError as exc:
            return {**out, "error": f"git is not available ({exc})"}
        if archive.returncode != 0:
            return {**out, "error": f"git archive {commit[:12]} failed in {repo} (a shallow "
                    f"clone? fetch the history): "
                    f"{archive.stderr.decode(errors='replace').strip()[-300:]}"}
        import io
        import tarfile

        with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:  # git's own tree only
            tar.extractall(tree, **({"filter": "data"} if hasattr(tarfile, "data_filter")
                                    else {}))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join((str(tree / "src"), str(tree))))
        stages = (("codegen", [sys.executable, "-m", "codegen"]),
                  ("walk", [sys.executable, "-c", _PRE_ISSUE_SCRIPT]))
        for stage, cmd in stages:
            t0 = time.perf_counter()
            res = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
            out[f"{stage}_wall_s"] = time.perf_counter() - t0
            if res.returncode != 0:
                return {**out, "error": f"{stage} at {commit[:12]} failed: "
                        f"{res.stderr.strip()[-500:]}"}
        try:
            walk = json.loads(res.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            return {**out, "error": f"the walk at {commit[:12]} printed no result: "
                    f"{res.stdout.strip()[-300:]!r}"}
        if not Path(walk.pop("package")).resolve().is_relative_to(tree.resolve()):
            return {**out, "error": "the old walk imported this checkout's package, not the "
                    "old tree's"}
    return {**out, **walk}


# -- machine, results file, table ------------------------------------------------------------


#: The controller section's walks: key -> (scenario, solver override or None).
CONTROLLER_RUNS: dict[str, tuple[str, dict | None]] = {
    "default": ("nominal", None),
    "python_gn": ("nominal", {"solver": {"options": {"loop": "python"}}}),
    "ipopt": ("nominal-ipopt", None),
    "sqp": ("nominal-sqp", None),
    "monolithic": ("nominal-monolithic", None),
    "capture": ("nominal-capture", None),
    "sensed": ("nominal-sensed", None),
}
#: The runs on the strict ground, held to issue 14's speed line against the default.
STRICT_RUNS = ("capture", "sensed")


def _compiled_resjac(prob: Any) -> Any:
    """The residual/Jacobian function as jit compiles it (expanded for the inlined
    prediction)."""
    f = prob.jit_functions()[1]
    return f.expand(f.name(), {"cse": True}) if prob.jit_expand else f


def nlp_cold_build(model: CompiledModel) -> dict[str, Any]:
    """Wall seconds of building the six NMPC libraries (functions and C solvers) of the
    default controller from nothing, in a temporary cache."""
    import tempfile

    from biped_codegen.control import jit
    from biped_codegen.control.series import Controller

    with tempfile.TemporaryDirectory() as tmp:
        ctrl = Controller(model=model)  # the problems (the cache is warm here)
        probs = list(ctrl.problems.values())
        groups = {p.name: p.jit_functions() for p in probs}
        t0 = time.perf_counter()
        jit.compile_groups(model, groups, solvers=True, cache=Path(tmp),
                           expand=probs[0].jit_expand)
        wall = time.perf_counter() - t0
    return {"seconds": wall, "problems": len(groups),
            "cflags": list(jit.cflags(probs[0].jit_expand)),
            "jobs": os.cpu_count()}


def bench_controller(quick: bool, model: CompiledModel | None = None) -> dict[str, Any]:
    """Control-step times (ms) over closed-loop nominal walks, all in this run: the default
    (the C Gauss-Newton, series), the Python Gauss-Newton loop, IPOPT, sqpmethod and the
    monolithic NMPC, with their ratios to the default; the default walk's wall time after
    warm-up and the NMPCs' cold build time."""
    from biped_codegen.control.series import Controller
    from biped_codegen.robustness import nominal_lines
    from biped_codegen.scenarios import SCENARIOS, get_scenario, run_scenario

    out: dict[str, Any] = {}
    t_max = 1.0 if quick else None
    runs = dict(CONTROLLER_RUNS)
    if quick:
        runs = {k: runs[k] for k in ("default", "python_gn")}
    warm = dict(SCENARIOS["nominal"], name="nominal", t_max=0.2)
    run_scenario(warm)  # warm-up: the NMPC cache, imports, the first allocations
    for key, (name, override) in runs.items():
        _progress(f"controller: {key} ({name})" + (f", first {t_max:g} s" if t_max else ""))
        sc = dict(SCENARIOS[name])
        if override:
            sc["controller"] = {**sc.get("controller", {}), **override}
        if t_max:
            sc["t_max"] = t_max
        sc["name"] = name
        t0 = time.perf_counter()
        Controller(get_scenario(sc).params, get_scenario(sc).controller,
                   dt=get_scenario(sc).plant.dt)
        setup = time.perf_counter() - t0  # the controller's construction (cache warm)
        s = run_scenario(sc, progress=lambda m, n=key: _progress(f"controller: {n} {m.strip()}")
                         ).summary
        out[key] = {
            "scenario": name,
            "t_max_s": t_max,
            "solver": override or SCENARIOS[name].get("controller", {}).get("solver", {}),
            "control_step_ms": s["control_step_ms"],
            "nmpc_ms": s["nmpc_ms"],
            "solves": s["solves"],
            "solver_failures": s["solver_failures"],
            "solver_max_iter": s["solver_max_iter"],
            "fell": s["fell"],
            "distance_m": s["distance_m"],
            "steps": s["steps"],
            "duration_s": s["duration_s"],
            "wall_s": s["wall_s"],
            "controller_setup_s": setup,
            "walk_wall_s": s["wall_s"] - setup,
            "nominal_lines": nominal_lines(s) if not t_max else None,
        }
    d = out["default"]["control_step_ms"]
    ratios: dict[str, float] = {}
    for key in out:
        if key != "default":
            ratios[f"{key}_over_default_step_median"] = (
                out[key]["control_step_ms"]["median"] / d["median"])
    ratios["realtime_factor_default_median"] = 20.0 / d["median"]
    out["ratios"] = ratios
    if not quick:
        _progress(f"controller: the version before issue 14 ({PRE_ISSUE14_COMMIT[:7]}): its "
                  "tree from git, its codegen and its nominal walk ...")
        out["pre_issue14"] = pre = bench_pre_issue()
        if "error" in pre:
            _progress(f"controller: the version before issue 14 not timed: {pre['error']}")
        else:
            base = pre["control_step_ms"]["median"]
            for key in ("default", *STRICT_RUNS):
                if key in out:
                    ratios[f"{key}_over_pre_issue14_step_median"] = (
                        out[key]["control_step_ms"]["median"] / base)
    if model is not None and not quick:
        _progress("controller: cold build of the six NMPC libraries in a temporary cache ...")
        out["nlp_cold_build"] = nlp_cold_build(model)
        out["nlp_cold_build_s"] = out["nlp_cold_build"]["seconds"]
    meets = {"controller_step_median_ms": _meets("controller_step_median_ms", d["median"]),
             "controller_step_p99_ms": _meets("controller_step_p99_ms", d["p99"]),
             "python_gn_over_default_step_median": _meets(
                 "python_gn_over_default_step_median",
                 ratios["python_gn_over_default_step_median"])}
    for key in STRICT_RUNS:
        name = f"{key}_over_pre_issue14_step_median"
        if name in ratios:
            meets[name] = _meets(name, ratios[name])
    if not quick:
        meets["walk_wall_s"] = _meets("walk_wall_s", out["default"]["walk_wall_s"])
        if "nlp_cold_build_s" in out:
            meets["nlp_cold_build_s"] = _meets("nlp_cold_build_s", out["nlp_cold_build_s"])
    out["meets"] = meets
    return out


def machine_info() -> dict[str, Any]:
    """CPU model, core counts, load average and the versions of the numeric stack."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name, module in (("numpy", "numpy"), ("casadi", "casadi"), ("sympy", "sympy"),
                         ("pinocchio", "pinocchio")):
        try:
            versions[name] = __import__(module).__version__
        except ImportError:
            versions[name] = None
    try:
        affinity: int | None = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    try:
        load: list[float] | None = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": affinity,
        "loadavg_1_5_15": load,
        "platform": platform.platform(),
        **versions,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def merge_write(path: Path, updates: dict[str, Any]) -> None:
    """Merge ``updates`` into the JSON object at ``path`` (other top-level keys are kept) and
    write it atomically."""
    data: dict[str, Any] = {}
    if path.exists():
        try:
            loaded = json.loads(path.read_text())
            if isinstance(loaded, dict):
                data = loaded
            else:
                _progress(f"{path} does not hold a JSON object; starting a new one")
        except json.JSONDecodeError as exc:
            _progress(f"{path} is not valid JSON ({exc}); starting a new one")
    data.update(updates)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def _target_text(key: str) -> str:
    op, value = TARGETS[key]
    return f"{op} {value:g}"


def _ok(flag: bool | None) -> str:
    return "" if flag is None else ("ok" if flag else "MISSED")


def format_table(results: dict[str, Any]) -> str:
    """One table of every figure: median, p99, unit, target and whether it is met."""
    rows: list[tuple[str, str, str, str, str, str]] = []

    def fig(sec: str, name: str, s: dict[str, float], unit: str, key: str | None = None,
            ok: bool | None = None, fmt: str = "{:.3g}") -> None:
        rows.append((sec, name, fmt.format(s["median"]), fmt.format(s["p99"]), unit,
                     (_target_text(key) if key else "") + (f"  {_ok(ok)}" if key else "")))

    def ratio(sec: str, name: str, r: dict[str, float], key: str | None = None,
              ok: bool | None = None) -> None:
        rows.append((sec, name, f"{r['of_medians']:.3g}x", f"({r['paired_median']:.3g}x)",
                     "ratio", (_target_text(key) + "x  " + _ok(ok)) if key else ""))

    m = results.get("model")
    if m and "single" in m:
        n = m["batch_size"]
        single, batched, meets = m["single"], m["batched"], m["meets"]
        fig("model", "forward_dynamics, ours, 1 state/call", single["ours"], "us/call",
            "single_us", meets["single_us"])
        fig("model", f"forward_dynamics, ours, batch of {n}", batched["ours"], "us/state",
            "batched_us_per_state", meets["batched_us_per_state"])
        fig("model", "forward_dynamics, ctypes path, 1 state/call", single["ours_ctypes"],
            "us/call")
        if "extension_raw" in single:
            fig("model", "  extension called directly", single["extension_raw"], "us/call")
            fig("model", "  ... without the NaN/inf check", single["extension_raw_no_check"],
                "us/call")
        fig("model", "sympy lambdify + np.linalg.solve, 1 state", single["lambdify"], "us/call")
        fig("model", f"sympy lambdify vectorised, batch of {n}",
            batched["lambdify_vectorised"], "us/state")
        if "pinocchio_aba" in single:
            fig("model", "pinocchio.aba, 1 state/call", single["pinocchio_aba"], "us/call")
        fig("model", "casadi.external (DM out), 1 state", single["casadi_external"], "us/call")
        r = m["ratios"]
        ratio("model", "lambdify / ours, single", r["lambdify_over_ours_single"],
              "lambdify_over_ours_single", meets["lambdify_over_ours_single"])
        ratio("model", "lambdify vectorised / ours batched", r["lambdify_vec_over_ours_batched"],
              "lambdify_vec_over_ours_batched", meets["lambdify_vec_over_ours_batched"])
        if "pinocchio_over_ours_single" in r:
            ratio("model", "pinocchio / ours, single (>1: ours faster)",
                  r["pinocchio_over_ours_single"], "pinocchio_over_ours_single",
                  meets.get("pinocchio_over_ours_single"))
        ratio("model", "ctypes path / ours, single", r["ctypes_over_ours_single"])
        ratio("model", "casadi.external / ours, single", r["external_over_ours_single"])
    elif m:
        rows.append(("model", f"error: {m.get('error')}", "", "", "", ""))
    pl = results.get("plant")
    if pl and "wall_s" in pl:
        sim = pl["sim_seconds"]
        fig("plant", f"{sim:g} s simulated (PD, no contacts), wall", pl["wall_s"], "s",
            fmt="{:.4f}")
        fig("plant", "simulated / wall", pl["sim_over_wall"], "x", "plant_sim_over_wall",
            pl["meets"]["plant_sim_over_wall"], fmt="{:.1f}")
        rows.append(("plant", "wall per 5 s simulated (median)",
                     f"{pl['wall_s_per_5s_simulated']:.4f}", "", "s",
                     f"{_target_text('plant_wall_s_per_5s')}  "
                     f"{_ok(pl['meets']['plant_wall_s_per_5s'])}"))
        fig("plant", "per RK4 sub-step, whole plant", pl["us_per_substep"], "us")
        fig("plant", "per sub-step, compiled ssp_steps alone", pl["compiled_us_per_substep"],
            "us")
        mj = pl.get("mujoco", {})
        if "sim_over_wall" in mj:
            fig("plant", f"MuJoCo {mj['mujoco_version']} alone, same PD, simulated / wall",
                mj["sim_over_wall"], "x", fmt="{:.1f}")
        elif mj:
            rows.append(("plant", f"MuJoCo: {mj.get('skipped')}", "", "", "", ""))
        cc = pl.get("contact_checks", {})
        for mode in ("ideal", "strict"):
            if mode in cc:
                r = cc[mode]
                what = f"ends {r['simulated_s']:.2f} s" if r["fall"] else "whole walk"
                key = "plant_sim_over_wall" if mode == "strict" else None
                fig("plant", f"nominal replayed, contact_check {mode} ({what}), sim / wall",
                    r["sim_over_wall"], "x", key, cc["meets"]["plant_sim_over_wall_strict"]
                    if key else None, fmt="{:.1f}")
    elif pl:
        rows.append(("plant", f"error: {pl.get('error')}", "", "", "", ""))
    ct = results.get("controller")
    if ct and "default" in ct:
        for key in CONTROLLER_RUNS:
            if key not in ct:
                continue
            r = ct[key]
            first = f", first {r['t_max_s']:g} s" if r["t_max_s"] else ""
            label = f"{key} ({r['scenario']}{first})"
            step = r["control_step_ms"]
            target = ""
            if key == "default" and "meets" in ct:
                target = (f"<= 1 / p99 <= 3  {_ok(ct['meets']['controller_step_median_ms'])}"
                          f"/{_ok(ct['meets']['controller_step_p99_ms'])}")
            elif key in STRICT_RUNS and f"{key}_over_default_step_median" in ct["ratios"]:
                target = f"{ct['ratios'][f'{key}_over_default_step_median']:.2f}x the default"
                name = f"{key}_over_pre_issue14_step_median"
                if name in ct.get("meets", {}):
                    target += (f"; {ct['ratios'][name]:.2f}x before issue 14, "
                               f"{_target_text(name)}  {_ok(ct['meets'][name])}")
            rows.append(("controller", f"{label}: control step", f"{step['median']:.3g}",
                         f"{step['p99']:.3g}", "ms", target))
            for nmpc, t in r["nmpc_ms"].items():
                rows.append(("controller", f"  {nmpc}", f"{t['median']:.3g}", f"{t['p99']:.3g}",
                             "ms", ""))
            rows.append(("controller", f"  fell {r['fell']}, {r['distance_m']:.3f} m, "
                         f"failed {r['solver_failures']} of {r['solves']} solves, max_iter "
                         f"{r.get('solver_max_iter')}", "", "", "", ""))
        pre = ct.get("pre_issue14")
        if pre and "error" in pre:
            rows.append(("controller", f"before issue 14 ({pre['commit'][:7]}): not timed: "
                         f"{pre['error'][:120]}", "", "", "", ""))
        elif pre:
            step = pre["control_step_ms"]
            rows.append(("controller", f"before issue 14 ({pre['commit'][:7]}, nominal): "
                         "control step", f"{step['median']:.3g}", f"{step['p99']:.3g}", "ms",
                         f"today's default "
                         f"{ct['ratios']['default_over_pre_issue14_step_median']:.2f}x it"))
            rows.append(("controller", f"  fell {pre['fell']}, {pre['distance_m']:.3f} m, "
                         f"failed {pre['solver_failures']} of {pre['solves']} solves", "", "",
                         "", ""))
        dw = ct["default"].get("walk_wall_s")
        if dw is not None and not ct["default"]["t_max_s"]:
            rows.append(("controller", "default: whole nominal walk after warm-up (wall)",
                         f"{dw:.3g}", "", "s",
                         f"{_target_text('walk_wall_s')}  {_ok(ct['meets'].get('walk_wall_s'))}"))
        if "nlp_cold_build_s" in ct:
            rows.append(("controller", "NMPC libraries, cold build (6 problems)",
                         f"{ct['nlp_cold_build_s']:.3g}", "", "s",
                         f"{_target_text('nlp_cold_build_s')}  "
                         f"{_ok(ct['meets'].get('nlp_cold_build_s'))}"))
        for name, value in ct["ratios"].items():
            target = ""
            if name in TARGETS:
                target = f"{_target_text(name)}x  {_ok(_meets(name, value))}"
            rows.append(("controller", name, f"{value:.3g}x", "", "ratio", target))
    cg = results.get("codegen")
    if cg and "wall_s" in cg:
        rows.append(("codegen", f"python -m codegen --force (rc {cg['returncode']})",
                     f"{cg['wall_s']:.2f}", "", "s", ""))
        for name, t in cg["stages_s"].items():
            rows.append(("codegen", f"  {name}", f"{t:.2f}", "", "s", ""))
    elif cg:
        rows.append(("codegen", str(cg.get("skipped", cg.get("error", ""))), "", "", "", ""))

    head = ("section", "figure", "median", "p99", "unit", "target")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(6)]
    aligns = "<<>><"
    fmt_row = "  ".join([*(f"{{:{a}{w}}}" for a, w in zip(aligns, widths, strict=False)), "{}"])
    mach = results.get("machine", {})
    lines = [
        f"biped_codegen bench: {mach.get('cpu')}, {mach.get('cores')} cores, load "
        f"{mach.get('loadavg_1_5_15')}, python {mach.get('python')}, {mach.get('date')}",
        "(ratios: ratio of medians, in brackets the median of round-by-round ratios)",
        fmt_row.format(*head),
        "  ".join("-" * w for w in widths),
    ]
    lines += [fmt_row.format(*r).rstrip() for r in rows]
    if m and "checks" in m:
        lines.append("model checks (max |diff| / max |ours|): " + ", ".join(
            f"{k.removesuffix('_max_rel_diff')} {v:.1e}" for k, v in m["checks"].items()))
    if pl and "max_joint_deviation_deg" in pl:
        lines.append(
            f"plant: PD kp {pl['gains']['kp']:g}, kd {pl['gains']['kd']:g}, max joint deviation "
            f"{pl['max_joint_deviation_deg']:.0f} deg; python share of the plant time "
            f"{100 * pl['python_share']:.0f} %")
    if cg and cg.get("returncode") and cg.get("stderr_tail"):
        lines.append(f"codegen failed: {cg['stderr_tail'][-1]}")
    if results.get("prediction", {}).get("variants"):
        lines += ["", *prediction_table(results["prediction"])]
    return "\n".join(lines)


def prediction_table(pr: dict[str, Any]) -> list[str]:
    """The prediction's cost against its accuracy, one row per variant."""
    head = ("variant", "resjac us", "p99", "solve us", "p99", "|dth| plant nom", "slow-dist",
            "vs model", "nominal walk", "build s")
    rows = []
    for key, v in pr["variants"].items():
        def med(name: str, v=v) -> tuple[str, str]:
            s = v.get(name)
            return (f"{s['median']:.1f}", f"{s['p99']:.0f}") if s else ("-", "-")
        walk = v.get("nominal_walk")
        walk_text = "-" if not walk else (
            f"{walk['distance_m']:.6f} m, {walk['steps']} steps"
            + (" (same)" if walk.get("identical_to_default") else " (differs)"))
        build = v.get("build")
        acc = v["max_dtheta_vs_plant_rad"]
        rows.append((key, *med("resjac_us"), *med("solve_us"),
                     f"{acc['nominal']:.2e}" if acc["nominal"] is not None else "-",
                     f"{acc['slow-disturbance']:.3g}" if acc["slow-disturbance"] is not None
                     else "-", f"{v['max_dtheta_vs_model_rad']:.2e}", walk_text,
                     f"{build['seconds']:.1f}" if build else "-"))
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    fmt = "  ".join(f"{{:{'<' if i in (0, 8) else '>'}{w}}}" for i, w in enumerate(widths))
    return [f"prediction: cost against accuracy (max |dtheta| over the {pr['horizon']}-interval "
            f"horizon, rad; {pr['samples']} horizons; {pr['problems_timed']} problems timed)",
            fmt.format(*head), "  ".join("-" * w for w in widths),
            *(fmt.format(*r).rstrip() for r in rows)]


#: What the README's rows call each controller run.
_RUN_NAMES = {
    "default": "control step, default (C Gauss–Newton, series)",
    "python_gn": "control step, the Python Gauss–Newton loop (the reference)",
    "ipopt": "control step, IPOPT",
    "sqp": "control step, sqpmethod",
    "monolithic": "control step, monolithic NMPC (its own nominal walk)",
    "capture": "control step, the strict ground's walk (contact rows, capture stepping)",
    "sensed": "control step, the same reading the feet's force sensors",
}

#: The prediction variants of the README's second table, in order.
_PREDICTIONS = {
    "rk4x2_external_auto": "RK4 × 2 sub-steps, `casadi.external`, forward Jacobian (default)",
    "rk4x1_external_auto": "RK4 × 1 sub-step",
    "rk4x2_inline_auto": "dynamics inlined in the NMPC graph (CSE)",
    "rk4x2_external_reverse": "reverse-mode Jacobian",
}


def readme_table(results: dict[str, Any]) -> str:
    """The README's benchmark tables (markdown), every figure from ``results`` (one run): the
    README holds exactly this text between its bench-table markers (tests/test_readme.py)."""
    m, ct, pl = (results.get(k, {}) for k in ("model", "controller", "plant"))
    rows = ["| figure | median | p99 | ratio, same run |", "|---|---|---|---|"]

    def row(name: str, med: str, p99: str = "", ratio: str = "") -> None:
        rows.append(f"| {name} | {med} | {p99} | {ratio} |")

    def us(x: dict) -> tuple[str, str]:
        return f"{x['median']:.2f} µs", f"{x['p99']:.2f} µs"

    if "single" in m:
        s, r = m["single"], m["ratios"]
        row("forward dynamics, one state from Python (CPython extension)", *us(s["ours"]),
            f"Pinocchio `aba` {r['pinocchio_over_ours_single']['of_medians']:.1f}× slower"
            if "pinocchio_aba" in s else "")
        row("... through ctypes (the fallback and the batch path)", *us(s["ours_ctypes"]),
            f"{r['ctypes_over_ours_single']['of_medians']:.1f}× the extension")
        if "pinocchio_aba" in s:
            row("Pinocchio `aba` from Python, one state", *us(s["pinocchio_aba"]))
        row("sympy lambdify (floats, CSE), one state", *us(s["lambdify"]),
            f"{r['lambdify_over_ours_single']['of_medians']:.0f}× the extension")
        row("`casadi.external` with numpy arguments, one state", *us(s["casadi_external"]),
            f"{r['external_over_ours_single']['of_medians']:.0f}× the extension")
        row(f"forward dynamics, batch of {m['batch_size']:,}",
            f"{m['batched']['ours']['median']:.3f} µs/state", "",
            f"lambdify vectorised {r['lambdify_vec_over_ours_batched']['of_medians']:.1f}× "
            "slower")
    pre = ct.get("pre_issue14", {})
    for key, name in _RUN_NAMES.items():
        if key not in ct:
            continue
        r = ct[key]
        ratio = ct["ratios"].get(f"{key}_over_default_step_median")
        rt = ct["ratios"].get("realtime_factor_default_median")
        before = ct["ratios"].get(f"{key}_over_pre_issue14_step_median")
        text = (f"{ratio:.2f}× the default" if ratio else
                f"{rt:.0f}× real time" if rt else "")
        if before and key in STRICT_RUNS:
            target = TARGETS[f"{key}_over_pre_issue14_step_median"][1]
            text += f"; {before:.2f}× the version before issue 14 (≤ {target:g}×)"
        row(f"{name} (`{r['scenario']}`: {r['solver_failures']} of {r['solves']} solves "
            f"failed; {'falls after' if r['fell'] else 'walks'} {r['distance_m']:.2f} m)",
            f"{r['control_step_ms']['median']:.3g} ms", f"{r['control_step_ms']['p99']:.3g} ms",
            text)
        if key == "default" and "control_step_ms" in pre:
            row(f"control step, the version before issue 14 (`{pre['commit'][:7]}`, rebuilt "
                f"from git; `nominal`: {pre['solver_failures']} of {pre['solves']} solves "
                f"failed; {'falls after' if pre['fell'] else 'walks'} "
                f"{pre['distance_m']:.2f} m)", f"{pre['control_step_ms']['median']:.3g} ms",
                f"{pre['control_step_ms']['p99']:.3g} ms",
                f"{1 / ct['ratios']['default_over_pre_issue14_step_median']:.2f}× the default")
    if "default" in ct and "walk_wall_s" in ct["default"]:
        row("whole nominal walk after warm-up", f"{ct['default']['walk_wall_s']:.2f} s")
    if "nlp_cold_build_s" in ct:
        row("NMPC libraries, cold build (six problems)", f"{ct['nlp_cold_build_s']:.1f} s")
    if "sim_over_wall" in pl:
        row("hybrid plant alone, 5 s simulated (PD, contacts off)",
            f"{pl['sim_over_wall']['median']:.1f}× real time")
    cc = pl.get("contact_checks", {})
    if "ideal" in cc and "strict" in cc:
        row("hybrid plant replaying the nominal walk's torques, checks on (`ideal` / `strict`)",
            f"{cc['ideal']['sim_over_wall']['median']:.1f}× / "
            f"{cc['strict']['sim_over_wall']['median']:.1f}× real time")
    if "sim_over_wall" in pl.get("mujoco", {}):
        row("MuJoCo plant alone, 5 s simulated (the same PD, 0.5 ms steps)",
            f"{pl['mujoco']['sim_over_wall']['median']:.1f}× real time")
    out = "\n".join(rows)
    variants = results.get("prediction", {}).get("variants", {})
    if variants:
        pr = ["", "| prediction | residual + Jacobian | whole solve | max \\|Δθ\\| over the "
              "horizon, vs the nominal model / the case-1 plant | nominal walk |",
              "|---|---|---|---|---|"]
        for key, name in _PREDICTIONS.items():
            v = variants.get(key)
            if not v or "resjac_us" not in v:
                continue
            walk = v.get("nominal_walk", {})
            same = walk.get("identical_to_default")
            pr.append(f"| {name} | {v['resjac_us']['median']:.0f} µs | "
                      f"{v['solve_us']['median']:.0f} µs | "
                      f"{v['max_dtheta_vs_model_rad']:.1e} / "
                      f"{v['max_dtheta_vs_plant_rad']['slow-disturbance']:.3f} rad | "
                      + ("identical" if same else f"{walk.get('distance_m', math.nan):.4f} m, "
                         f"{walk.get('steps')} steps" if walk else "—") + " |")
        out += "\n\n" + "\n".join(pr[1:])
    return out


# -- entry point -----------------------------------------------------------------------------


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m biped_codegen.bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="few repetitions (1000-state batch, 1 s of plant), for smoke tests")
    ap.add_argument("--sections", default="model,plant,controller,prediction",
                    help="comma-separated subset of model,plant,controller,prediction,codegen "
                    "(default model,plant,controller,prediction)")
    ap.add_argument("--with-codegen", action="store_true",
                    help="also time `python -m codegen --force` (rewrites the library)")
    ap.add_argument("--readme-table", action="store_true",
                    help="print the README's table from --out and exit (runs nothing)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help=f"results JSON, merged into (default {DEFAULT_OUT})")
    args = ap.parse_args(argv)
    chosen = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = [s for s in chosen if s not in SECTIONS]
    if bad or not chosen:
        ap.error(f"--sections: unknown {', '.join(bad) or '(empty)'}; "
                 f"choose from {', '.join(SECTIONS)}")
    if args.with_codegen and "codegen" not in chosen:
        chosen.append("codegen")
    args.sections = chosen
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the selected sections, print the table, merge the results into ``--out``.
    Returns 0, or 1 when a section could not run (e.g. the library is missing or stale)."""
    args = _parse(argv)
    if args.readme_table:
        print(readme_table(json.loads(args.out.read_text())))
        return 0
    cfg = QUICK if args.quick else FULL
    t_start = time.perf_counter()
    results: dict[str, Any] = {"machine": machine_info()}
    status = 0
    model: CompiledModel | None = None
    if {"model", "plant", "controller", "prediction"} & set(args.sections):
        try:
            model = load_model()
        except LibraryError as exc:
            _progress(f"cannot load the compiled model: {exc}")
            for sec in ("model", "plant", "controller", "prediction"):
                if sec in args.sections:
                    results[sec] = {"error": str(exc)}
            status = 1
    if model is not None:
        for sec, fn in (("model", bench_model), ("plant", bench_plant)):
            if sec in args.sections:
                t0 = time.perf_counter()
                results[sec] = fn(model, cfg)
                results[sec]["quick"] = cfg.quick
                results[sec]["section_wall_s"] = time.perf_counter() - t0
    if "controller" in args.sections and model is not None:
        t0 = time.perf_counter()
        results["controller"] = bench_controller(cfg.quick, model)
        results["controller"]["section_wall_s"] = time.perf_counter() - t0
    if "prediction" in args.sections and model is not None:
        t0 = time.perf_counter()
        results["prediction"] = bench_prediction(model, cfg)
        results["prediction"]["quick"] = cfg.quick
        results["prediction"]["section_wall_s"] = time.perf_counter() - t0
    if "codegen" in args.sections:
        results["codegen"] = bench_codegen()
        if results["codegen"]["returncode"] != 0:
            status = 1
    else:
        existing: dict[str, Any] = {}
        if args.out.exists():
            try:
                existing = json.loads(args.out.read_text())
            except (json.JSONDecodeError, OSError):
                existing = {}
        if not isinstance(existing, dict) or "codegen" not in existing:
            results["codegen"] = {"skipped": "not run (pass --with-codegen)"}
    results["machine"]["bench_wall_s"] = time.perf_counter() - t_start
    merge_write(args.out, results)
    print(format_table(results))
    print(f"results merged into {args.out} ({time.perf_counter() - t_start:.1f} s)")
    return status


if __name__ == "__main__":
    sys.exit(main())
