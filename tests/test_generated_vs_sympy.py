"""Every generated function against sympy's own evaluation of the derived expressions.

The reference is ``sp.lambdify(..., modules="numpy")`` of the matrices in
``biped_codegen.symbolic.derive.derive()``; where the generated code solves a linear system
(forward and DSP dynamics, impact) the reference solves it with numpy from the lambdified
D, H, G, J and Jdot*dtheta. Integrators and friction are checked against a numpy RK4 / the
documented friction law on top of the same reference. 500 random states, both parameter sets.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import sympy as sp
from conftest import assert_close, random_states

from biped_codegen.symbolic.derive import POINT_NAMES, derive

N = 500
RTOL = 1e-10


class SympyReference:
    """Numpy evaluation of the sympy model, batched over a leading axis."""

    def __init__(self) -> None:
        m = derive()
        self.R = np.array(sp.matrix2numpy(m.R, dtype=float))
        args = [*m.theta, *m.dtheta, *m.p]
        blocks = {
            "D": m.D,
            "H": m.H,
            "G": m.G,
            "J_tip": m.J_tip,
            "Jd_tip": m.Jdot_tip_dtheta,
            "J_com": m.J_com,
            "Jd_com": m.Jdot_com_dtheta,
            "com_velocity": m.com_velocity,
            "K": sp.Matrix([m.kinetic]),
            "V": sp.Matrix([m.potential]),
        }
        for name in POINT_NAMES:
            blocks["pt_" + name] = m.points[name]
        self._fns = {
            name: (sp.lambdify(args, list(mat), modules="numpy", cse=True), mat.shape)
            for name, mat in blocks.items()
        }

    def __call__(self, name, theta, dtheta, p):
        """(N, rows, cols) values (vectors as (N, rows)) of block ``name``."""
        f, (rows, cols) = self._fns[name]
        n = theta.shape[0]
        vals = f(*theta.T, *dtheta.T, *np.asarray(p, dtype=float))
        out = np.stack([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in vals], axis=1)
        return out.reshape(n, rows) if cols == 1 else out.reshape(n, rows, cols)

    # -- derived quantities, solved with numpy ----------------------------------------------
    def bias(self, th, dth, p):
        return np.einsum("nij,nj->ni", self("H", th, dth, p), dth) + self("G", th, dth, p)

    def forward_dynamics(self, th, dth, q, p):
        """theta'' for the generalized force q (already R^T u + friction)."""
        rhs = q - self.bias(th, dth, p)
        return np.linalg.solve(self("D", th, dth, p), rhs[..., None])[..., 0]

    def dsp(self, th, dth, q, p, rhs2=None):
        """(theta'', lambda) of [D -J^T; J 0] [dd; lam] = [q - bias; rhs2]."""
        n = th.shape[0]
        D, J = self("D", th, dth, p), self("J_tip", th, dth, p)
        if rhs2 is None:
            rhs2 = -self("Jd_tip", th, dth, p)
        kkt = np.zeros((n, 7, 7))
        kkt[:, :5, :5] = D
        kkt[:, :5, 5:] = -J.transpose(0, 2, 1)
        kkt[:, 5:, :5] = J
        rhs = np.concatenate([q - self.bias(th, dth, p), rhs2], axis=1)
        sol = np.linalg.solve(kkt, rhs[..., None])[..., 0]
        return sol[:, :5], sol[:, 5:]

    def impact(self, th, dth, p):
        D, J = self("D", th, dth, p), self("J_tip", th, dth, p)
        JT = J.transpose(0, 2, 1)
        dinv_jt = np.linalg.solve(D, JT)
        w = J @ dinv_jt
        impulse = -np.linalg.solve(w, np.einsum("nij,nj->ni", J, dth)[..., None])[..., 0]
        return dth + np.einsum("nij,nj->ni", dinv_jt, impulse), impulse

    def friction(self, dth, fric):
        """The documented law: -(K1 tanh(w/v) + K2 w) on the joint rates w = R dtheta, entering
        as R^T tau (literal = 0), or on the absolute rates theta' directly (literal = 1)."""
        k1, k2, v, literal = fric
        w = dth @ self.R.T
        tau_joint = -(k1 * np.tanh(w / v) + k2 * w)
        tau_abs = -(k1 * np.tanh(dth / v) + k2 * dth)
        return (1 - literal) * tau_joint @ self.R + literal * tau_abs


@pytest.fixture(scope="module")
def ref():
    return SympyReference()


@pytest.fixture(scope="module")
def states():
    return random_states(N, seed=20240611)


def _pv(params):
    return params.vector()


# -- kinematics ---------------------------------------------------------------------------------
def test_points(model, ref, params, states):
    th, dth, *_ = states
    p = _pv(params)
    pts = model.points(th, p)
    arr = model.points_array(th, p)
    assert arr.shape == (N, 2, 7)
    for i, name in enumerate(POINT_NAMES):
        expected = ref("pt_" + name, th, dth, p)
        assert_close("sympy points", pts[name], expected, RTOL, scale=1.0)
        assert_close("sympy points_array", arr[:, :, i], expected, RTOL, scale=1.0)


def test_com_velocity(model, ref, params, states):
    th, dth, *_ = states
    p = _pv(params)
    assert_close("sympy com_velocity", model.com_velocity(th, dth, p),
                 ref("com_velocity", th, dth, p), RTOL)


def test_tip_jacobian(model, ref, params, states):
    th, dth, *_ = states
    p = _pv(params)
    assert_close("sympy tip_jacobian", model.tip_jacobian(th, p), ref("J_tip", th, dth, p), RTOL)


def test_tip_bias(model, ref, params, states):
    th, dth, *_ = states
    p = _pv(params)
    assert_close("sympy tip_bias", model.tip_bias(th, dth, p), ref("Jd_tip", th, dth, p), RTOL)


# -- dynamics -----------------------------------------------------------------------------------
def test_D(model, ref, params, states):  # noqa: N802
    th, dth, *_ = states
    assert_close("sympy D", model.D(th, params), ref("D", th, dth, _pv(params)), RTOL)


def test_H(model, ref, params, states):  # noqa: N802
    th, dth, *_ = states
    assert_close("sympy H", model.H(th, dth, params), ref("H", th, dth, _pv(params)), RTOL)


def test_G(model, ref, params, states):  # noqa: N802
    th, dth, *_ = states
    assert_close("sympy G", model.G(th, params), ref("G", th, dth, _pv(params)), RTOL)


def test_bias(model, ref, params, states):
    th, dth, *_ = states
    assert_close("sympy bias", model.bias(th, dth, params), ref.bias(th, dth, _pv(params)), RTOL)


def test_energy(model, ref, params, states):
    th, dth, *_ = states
    p = _pv(params)
    k, v = model.energy(th, dth, p)
    assert k.shape == v.shape == (N,)
    k_ref, v_ref = ref("K", th, dth, p)[:, 0], ref("V", th, dth, p)[:, 0]
    # one typical energy scale for both: M g L (V itself passes through zero)
    scale = params.total_mass * params.gravity * sum(params.length[:2])
    assert_close("sympy energy K", k[:, None], k_ref[:, None], RTOL, scale=scale)
    assert_close("sympy energy V", v[:, None], v_ref[:, None], RTOL, scale=scale)


def test_forward_dynamics(model, ref, params, states):
    th, dth, _, u, _ = states
    p = _pv(params)
    expected = ref.forward_dynamics(th, dth, u @ ref.R, p)
    assert_close("sympy forward_dynamics", model.forward_dynamics(th, dth, u, p), expected, RTOL)


def test_dsp_dynamics(model, ref, params, states):
    th, dth, _, u, _ = states
    p = _pv(params)
    dd, lam = model.dsp_dynamics(th, dth, u, p)
    dd_ref, lam_ref = ref.dsp(th, dth, u @ ref.R, p)
    assert_close("sympy dsp_dynamics ddtheta", dd, dd_ref, RTOL)
    assert_close("sympy dsp_dynamics lam", lam, lam_ref, RTOL)


def test_dsp_dynamics_many_states(model, ref, params):
    """The same DSP check on 20,000 random states (still under a second).

    This reaches the rarer support geometries where the links are nearly collinear, so the KKT
    matrix [D -J^T; J 0] has a condition number around 1e5-1e6. numpy's pivoted LU still agrees
    with a 50-digit solution to ~1e-14 there; the generated solve does not meet rtol 1e-10.
    """
    th, dth, _, u, _ = random_states(20_000, seed=7)
    p = _pv(params)
    dd, lam = model.dsp_dynamics(th, dth, u, p)
    dd_ref, lam_ref = ref.dsp(th, dth, u @ ref.R, p)
    # The reference itself is sound where the two disagree most: 50-digit solve of its system.
    k = int(np.argmax(np.linalg.norm(lam - lam_ref, axis=1)))
    one = (th[k : k + 1], dth[k : k + 1])
    kkt = np.zeros((7, 7))
    kkt[:5, :5] = ref("D", *one, p)[0]
    kkt[:5, 5:] = -ref("J_tip", *one, p)[0].T
    kkt[5:, :5] = ref("J_tip", *one, p)[0]
    rhs = np.concatenate([u[k] @ ref.R - ref.bias(*one, p)[0], -ref("Jd_tip", *one, p)[0]])
    mpmath.mp.dps = 50
    exact = np.array(mpmath.lu_solve(mpmath.matrix(kkt.tolist()), mpmath.matrix(rhs.tolist())),
                     dtype=float).ravel()
    assert_close("numpy KKT solve vs 50 digits", np.concatenate([dd_ref[k], lam_ref[k]]), exact,
                 1e-12, batch=False)
    assert_close("sympy dsp_dynamics ddtheta (20k states)", dd, dd_ref, RTOL)
    assert_close("sympy dsp_dynamics lam (20k states)", lam, lam_ref, RTOL)


def test_impact(model, ref, params, states):
    th, dth, *_ = states
    p = _pv(params)
    plus_ref, imp_ref = ref.impact(th, dth, p)
    assert_close("sympy impact", model.impact(th, dth, p), plus_ref, RTOL)
    plus, imp = model.impact_impulse(th, dth, p)
    assert_close("sympy impact_impulse dtheta+", plus, plus_ref, RTOL)
    assert_close("sympy impact_impulse Lambda", imp, imp_ref, RTOL)


def test_base_reaction(model, ref, params, states):
    th, dth, ddth, _, lam = states
    p = _pv(params)
    a_com = np.einsum("nij,nj->ni", ref("J_com", th, dth, p), ddth) + ref("Jd_com", th, dth, p)
    ssp = params.total_mass * (a_com + np.array([0.0, params.gravity]))
    scale = params.total_mass * params.gravity
    assert_close("sympy base_reaction", model.base_reaction(th, dth, ddth, p), ssp, RTOL,
                 scale=scale)
    assert_close("sympy base_reaction lam", model.base_reaction(th, dth, ddth, p, lam=lam),
                 ssp - lam, RTOL, scale=scale)


# -- plant functions: friction, total accelerations, integrators --------------------------------
FRICTIONS = {
    "joint": np.array([2.0, 0.5, 0.05, 0.0]),
    "literal": np.array([2.0, 0.5, 0.05, 1.0]),
}


@pytest.mark.parametrize("fric_name", list(FRICTIONS))
def test_friction(model, ref, states, fric_name):
    th, dth, *_ = states
    fric = FRICTIONS[fric_name]
    assert_close("sympy friction", model.fn("friction")(th, dth, fric)[0],
                 ref.friction(dth, fric), RTOL)


@pytest.mark.parametrize("fric_name", list(FRICTIONS))
def test_ssp_accel_total(model, ref, params, states, fric_name):
    th, dth, _, u, _ = states
    p, fric = _pv(params), FRICTIONS[fric_name]
    expected = ref.forward_dynamics(th, dth, u @ ref.R + ref.friction(dth, fric), p)
    got = model.fn("ssp_accel_total")(th, dth, u, p, fric)[0]
    assert_close("sympy ssp_accel_total", got, expected, RTOL)


def _tip_rhs(ref, th, dth, p, contact, stab):
    """Baumgarte right-hand side of J theta'' (documented in functions.py)."""
    jd = ref("Jd_tip", th, dth, p)
    jv = np.einsum("nij,nj->ni", ref("J_tip", th, dth, p), dth)
    err = ref("pt_swing_tip", th, dth, p) - contact
    return -jd - 2 * stab * jv - stab**2 * err


@pytest.mark.parametrize("fric_name", list(FRICTIONS))
def test_dsp_accel_total(model, ref, params, states, fric_name):
    th, dth, _, u, _ = states
    p, fric = _pv(params), FRICTIONS[fric_name]
    contact, stab = np.array([-0.1, 0.01]), np.array([20.0])
    q = u @ ref.R + ref.friction(dth, fric)
    dd_ref, lam_ref = ref.dsp(th, dth, q, p, _tip_rhs(ref, th, dth, p, contact, stab))
    dd, lam = model.fn("dsp_accel_total")(th, dth, u, p, fric, contact, stab)
    assert_close("sympy dsp_accel_total ddtheta", dd, dd_ref, RTOL)
    assert_close("sympy dsp_accel_total lam", lam, lam_ref, RTOL)


def _rk4(f, x, h):
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _ssp_ode(ref, u, p, fric):
    def f(x):
        th, dth = x[:, :5], x[:, 5:]
        return np.hstack([dth, ref.forward_dynamics(th, dth, u @ ref.R + ref.friction(dth, fric),
                                                    p)])
    return f


def _dsp_ode(ref, u, p, fric, contact, stab):
    def f(x):
        th, dth = x[:, :5], x[:, 5:]
        q = u @ ref.R + ref.friction(dth, fric)
        dd, _ = ref.dsp(th, dth, q, p, _tip_rhs(ref, th, dth, p, contact, stab))
        return np.hstack([dth, dd])
    return f


H_STEP = 1e-3
N_INT = 100  # states for the integrator checks (each reference step is 4 solves)


def test_ssp_step(model, ref, params, states):
    th, dth, _, u, _ = states
    x, u, p = np.hstack([th, dth])[:N_INT], u[:N_INT], _pv(params)
    fric = FRICTIONS["joint"]
    expected = _rk4(_ssp_ode(ref, u, p, fric), x, H_STEP)
    got = model.fn("ssp_step")(x, u, p, fric, np.array([H_STEP]))[0]
    assert_close("sympy ssp_step", got, expected, RTOL)


def test_dsp_step(model, ref, params, states):
    th, dth, _, u, _ = states
    x, u, p = np.hstack([th, dth])[:N_INT], u[:N_INT], _pv(params)
    fric, contact, stab = FRICTIONS["joint"], np.array([-0.1, 0.0]), np.array([20.0])
    expected = _rk4(_dsp_ode(ref, u, p, fric, contact, stab), x, H_STEP)
    got = model.fn("dsp_step")(x, u, p, fric, contact, stab, np.array([H_STEP]))[0]
    assert_close("sympy dsp_step", got, expected, RTOL)


def _step_sizes(model, n_used):
    """A row of N_SUBSTEPS step sizes: n_used steps of H_STEP / 4, then zero padding."""
    hs = np.zeros((1, model.n_substeps))
    hs[0, :n_used] = H_STEP / 4
    return hs


def test_ssp_steps(model, ref, params, states):
    th, dth, _, u, _ = states
    n = 20
    x, u, p = np.hstack([th, dth])[:n], u[:n], _pv(params)
    fric = FRICTIONS["joint"]
    hs = _step_sizes(model, 30)
    X = model.fn("ssp_steps")(x, u, p, fric, hs)[0]
    assert X.shape == (n, 10, model.n_substeps)
    f = _ssp_ode(ref, u, p, fric)
    xk = x
    for k in range(model.n_substeps):
        xk = _rk4(f, xk, hs[0, k])
        assert_close("sympy ssp_steps", X[:, :, k], xk, RTOL)
    # zero step sizes pad: the state is held
    np.testing.assert_array_equal(X[:, :, -1], X[:, :, 29])


def test_dsp_steps(model, ref, params, states):
    th, dth, _, u, _ = states
    n = 20
    x, u, p = np.hstack([th, dth])[:n], u[:n], _pv(params)
    fric, contact, stab = FRICTIONS["joint"], np.array([-0.1, 0.0]), np.array([20.0])
    hs = _step_sizes(model, 30)
    X = model.fn("dsp_steps")(x, u, p, fric, contact, stab, hs)[0]
    assert X.shape == (n, 10, model.n_substeps)
    f = _dsp_ode(ref, u, p, fric, contact, stab)
    xk = x
    for k in range(model.n_substeps):
        xk = _rk4(f, xk, hs[0, k])
        assert_close("sympy dsp_steps", X[:, :, k], xk, RTOL)
    np.testing.assert_array_equal(X[:, :, -1], X[:, :, 29])


def test_single_state_matches_batch(model, params, states):
    """The single-state fast path and the batched path give the same numbers."""
    th, dth, ddth, u, lam = states
    p = _pv(params)
    for i in range(5):
        np.testing.assert_array_equal(model.D(th[i], p), model.D(th, p)[i])
        np.testing.assert_array_equal(model.H(th[i], dth[i], p), model.H(th, dth, p)[i])
        np.testing.assert_array_equal(model.forward_dynamics(th[i], dth[i], u[i], p),
                                      model.forward_dynamics(th, dth, u, p)[i])
        np.testing.assert_array_equal(model.tip_jacobian(th[i], p), model.tip_jacobian(th, p)[i])
        np.testing.assert_array_equal(model.points_array(th[i], p), model.points_array(th, p)[i])
        k, v = model.energy(th[i], dth[i], p)
        assert isinstance(k, float) and isinstance(v, float)
        kb, vb = model.energy(th, dth, p)
        assert (k, v) == (kb[i], vb[i])
        # plain lists and a Params object are accepted too
        np.testing.assert_array_equal(model.G(list(th[i]), params), model.G(th[i], p))
