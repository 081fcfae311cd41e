"""Shared fixtures and helpers for the compiled-model tests.

Tolerances are norm-wise per sample: ``|a - b| <= atol + rtol |b|`` with ``atol = rtol * scale``,
where ``scale`` is the quantity's typical size (by default the RMS of ``|b|`` over the batch).
The worst normalised error of each named comparison is collected and printed at the end of the
run (``max errors`` section), so the achieved accuracy is visible, not just pass/fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from biped_codegen import default_params, load_model

#: Standing straight: stance leg and torso up, swing leg hanging down beside it.
STANDING = np.array([0.0, 0.0, 0.0, math.pi, math.pi])

#: The two parameter sets every comparison runs on (Table 1, and case 1 of the paper).
PARAM_SETS = {
    "nominal": default_params(),
    "perturbed": default_params().perturbed(1.5, 1.5, 1.5),
}

#: name -> (worst normalised error |a-b| / (scale + |b|), tolerance it was checked against)
MAX_ERRORS: dict[str, tuple[float, float]] = {}


def norms(a: np.ndarray, batch: bool = True) -> np.ndarray:
    """Per-sample 2-norm (Frobenius for matrices) over all but the leading axis."""
    a = np.asarray(a, dtype=float)
    if not batch:
        return np.array([np.linalg.norm(a.ravel())])
    return np.linalg.norm(a.reshape(a.shape[0], -1), axis=1)


def assert_close(name, actual, expected, rtol=1e-10, scale=None, batch=True):
    """Norm-wise per-sample check ``|a - b| <= rtol * (scale + |b|)``.

    ``scale`` (the quantity's typical size, in its units) defaults to the RMS of ``|b|`` over the
    batch. Records the worst normalised error under ``name``.
    """
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape, f"{name}: shape {actual.shape} != {expected.shape}"
    ref = norms(expected, batch)
    if scale is None:
        scale = float(np.sqrt(np.mean(ref**2)))
    assert scale > 0.0, f"{name}: zero scale"
    err = norms(actual - expected, batch) / (scale + ref)
    worst = int(np.argmax(err))
    prev = MAX_ERRORS.get(name, (0.0, rtol))[0]
    MAX_ERRORS[name] = (max(prev, float(err[worst])), rtol)
    assert err[worst] <= rtol, (
        f"{name}: normalised error {err[worst]:.3e} > rtol {rtol:.1e} at sample {worst} "
        f"(|a-b| = {norms(actual - expected, batch)[worst]:.3e}, |b| = {ref[worst]:.3e}, "
        f"scale = {scale:.3e})"
    )
    return float(err[worst])


def static_dsp_torque(plant, theta: np.ndarray) -> np.ndarray:
    """u (N m) holding ``plant``'s true robot still in DSP at ``theta`` with half its weight on
    each foot: G = R^T u + J^T lambda*, lambda* = (0, weight / 2)."""
    m, p = plant.model, plant.p_true
    weight = plant.true_params.total_mass * plant.true_params.gravity
    lam = np.array([0.0, weight / 2.0])
    r = np.eye(5) - np.eye(5, k=-1)
    return np.linalg.solve(r.T, m.G(theta, p) - m.tip_jacobian(theta, p).T @ lam)


def random_states(n: int, seed: int):
    """Random (theta, dtheta, ddtheta, u, lam) batches around the standing pose.

    Angles anywhere in +-pi of standing (the algebra holds everywhere, not only near walking
    poses), rates up to 4 rad/s, torques up to the 300 N m limit, tip forces up to 1 kN.
    """
    rng = np.random.default_rng(seed)
    theta = STANDING + rng.uniform(-math.pi, math.pi, (n, 5))
    dtheta = rng.uniform(-4.0, 4.0, (n, 5))
    ddtheta = rng.uniform(-20.0, 20.0, (n, 5))
    u = rng.uniform(-300.0, 300.0, (n, 5))
    lam = rng.uniform(-1000.0, 1000.0, (n, 2))
    return theta, dtheta, ddtheta, u, lam


@pytest.fixture(scope="session")
def model():
    return load_model()


@pytest.fixture(params=list(PARAM_SETS), scope="session")
def params(request):
    return PARAM_SETS[request.param]


def paper_start_pose(params=None):
    """The paper's start pose by two-link inverse kinematics, knees forward.

    Base foot at the origin, hip at (-0.05, 0.7), torso upright, swing tip at (x_e, y_e) =
    (-0.1, 0). Returns theta (absolute angles from the upward vertical, clockwise positive).
    """
    p = params or default_params()
    l1, l2, _, l4, l5 = p.length
    hip = np.array([-0.05, 0.7])
    tip = np.array([-0.1, 0.0])

    def knee(lower, upper, a, b):
        """Knee between ``lower`` (distance a) and ``upper`` (distance b), on the +x side."""
        v = upper - lower
        r = float(np.hypot(*v))
        along = (a * a - b * b + r * r) / (2 * r)
        off = math.sqrt(a * a - along * along)
        n = np.array([v[1], -v[0]]) / r  # v rotated clockwise: points toward +x for v upward
        return lower + along * v / r + off * n

    def angle(frm, to):
        d = to - frm
        return math.atan2(d[0], d[1])  # from the upward vertical, clockwise positive

    k1 = knee(np.zeros(2), hip, l1, l2)
    k2 = knee(tip, hip, l5, l4)
    th1 = angle(np.zeros(2), k1)
    th2 = angle(k1, hip)
    th3 = 0.0
    th4 = angle(hip, k2) % (2 * math.pi)
    th5 = angle(k2, tip) % (2 * math.pi)
    return np.array([th1, th2, th3, th4, th5]), hip, tip, k1, k2


def pytest_terminal_summary(terminalreporter):
    if not MAX_ERRORS:
        return
    terminalreporter.section("max errors (|a-b| / (scale + |b|), vs tolerance)")
    for name in sorted(MAX_ERRORS):
        err, tol = MAX_ERRORS[name]
        terminalreporter.write_line(f"{name:<44} {err:9.2e}   (tol {tol:.0e})")


def record_solves(name: str, t_max: float, overrides: tuple[str, ...] = ()) -> list[tuple]:
    """(solver key, U0, P) of every NMPC solve of a closed-loop run of the named scenario for
    ``t_max`` s, with dotted ``overrides`` (each solver's ``solve`` wrapped to record its
    arguments)."""
    import copy

    from biped_codegen.control.series import Controller
    from biped_codegen.overrides import apply_overrides, parse_overrides
    from biped_codegen.scenarios import SCENARIOS, run_scenario

    sc = apply_overrides(copy.deepcopy(SCENARIOS[name]), parse_overrides(list(overrides)))
    sc.update(name=name, t_max=t_max)
    calls: list[tuple] = []
    real = Controller.solve_series

    def recording(self, meas, theta, dtheta, dsp):
        for key, s in self.solvers.items():
            if not hasattr(s, "_recorded"):
                solve = s.solve

                def rec(U0, P, key=key, solve=solve):
                    calls.append((key, U0.copy(), P.copy()))
                    return solve(U0, P)

                s.solve, s._recorded = rec, True
        return real(self, meas, theta, dtheta, dsp)

    Controller.solve_series = recording
    try:
        run_scenario(sc)
    finally:
        Controller.solve_series = real
    return calls


def run_case1_draw(name: str, disturbances: list[dict], t_max: float | None = None,
                   controller: dict | None = None, observer_c: float = 1000.0) -> dict:
    """The summary of one Monte-Carlo draw of case 1 (``disturbances``) as `make
    cancel-from-start` runs it: `nominal-sensed` (strict; its t_max unless ``t_max``, s) with
    the observer reading the rear foot's force (gain ``observer_c``, 1/s), the load shared in
    DSP and the inner loop's cancellation from the control step on, plus the ``controller``
    tables given."""
    from biped_codegen.scenarios import SCENARIOS, merge, run_scenario

    base = {"contact": {"dsp_load_share": True}, "estimate": {"cancel_from_start": True}}
    over = {"name": name, "disturbances": disturbances,
            "observer": {"c": observer_c, "forces": True},
            "controller": merge(base, controller or {})}
    if t_max is not None:
        over["t_max"] = t_max
    return run_scenario(merge(SCENARIOS["nominal-sensed"], over)).summary
