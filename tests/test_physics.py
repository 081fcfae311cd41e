"""Physical properties of the compiled model: they hold whatever the derivation looks like."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import STANDING, assert_close, paper_start_pose, random_states

from biped_codegen import default_limits, default_params, relabel

R_REL = np.eye(5) - np.eye(5, k=-1)  # phi = R theta
REVERSE = np.eye(5)[::-1]  # the leg swap reverses the order of the links
PASSIVE = np.array([0.0, 0.0, 1.0, 0.0])  # fric = (K1, K2, v_smooth, literal): no friction


def _mv(M, v):
    return np.einsum("nij,nj->ni", M, v)


@pytest.fixture(scope="module")
def states():
    return random_states(1000, seed=4242)


def near_start_states(n, seed):
    """Double-support-like configurations: the paper's start pose +-0.3 rad, rates +-3 rad/s."""
    rng = np.random.default_rng(seed)
    theta0 = paper_start_pose()[0]
    theta = theta0 + rng.uniform(-0.3, 0.3, (n, 5))
    dtheta = rng.uniform(-3.0, 3.0, (n, 5))
    u = rng.uniform(-300.0, 300.0, (n, 5))
    return theta, dtheta, u


# -- inertia matrix and gravity ----------------------------------------------------------------
def test_inertia_matrix_symmetric_positive_definite(model, params, states):
    th = states[0]
    D = model.D(th, params)
    scale = float(np.max(np.linalg.norm(D, axis=(1, 2))))
    assert_close("physics D symmetric", D.transpose(0, 2, 1), D, 1e-10, scale=scale)
    assert np.all(np.linalg.eigvalsh(D)[:, 0] > 0.0)
    np.linalg.cholesky(D)  # raises if not positive definite
    # D = sum m_k J_k^T J_k + diag(I): D - diag(I) is positive semidefinite, so eig(D) >= min I
    low = np.linalg.eigvalsh(D - np.diag(params.inertia))[:, 0]
    assert np.all(low >= -1e-10 * scale), low.min()


def test_gravity_sum_is_com_moment(model, params, states):
    """Turning the whole body about the ankle: sum_i G_i = dV/d(delta) = -M g x_com."""
    th = states[0]
    G = model.G(th, params)
    x_com = model.points(th, params)["com"][:, 0]
    mg = params.total_mass * params.gravity
    assert_close("physics sum G = -M g x_com", G.sum(axis=1)[:, None], -mg * x_com[:, None],
                 1e-10, scale=mg)


def test_static_holding_torques_and_base_reaction(model, params):
    """u = R^-T G holds any pose still; the ankle torque is -M g x_com; the ground carries M g."""
    theta, *_ = paper_start_pose(params)
    zero = np.zeros(5)
    u = np.linalg.solve(R_REL.T, model.G(theta, params))
    ddth = model.forward_dynamics(theta, zero, u, params)
    assert np.linalg.norm(ddth) <= 1e-10 * params.gravity / 0.41
    mg = params.total_mass * params.gravity
    assert abs(u[0] + mg * model.points(theta, params)["com"][0]) <= 1e-10 * mg
    force = model.base_reaction(theta, zero, ddth, params)
    np.testing.assert_allclose(force, [0.0, mg], rtol=0, atol=1e-10 * mg)


# -- energy --------------------------------------------------------------------------------------
def _integrate(model, params, x0, u, fric, seconds=1.0, h=1e-4):
    """RK4 with the compiled ssp_steps (N_SUBSTEPS steps of h per call); all states (K, 10)."""
    n_sub = model.n_substeps
    remaining = round(seconds / h)
    steps = model.fn("ssp_steps")
    p = params.vector()
    out = [x0[None]]
    x = x0
    while remaining > 0:
        n = min(n_sub, remaining)
        hs = np.zeros((1, n_sub))
        hs[0, :n] = h  # zero step sizes pad the last call
        X = steps(x, u, p, fric, hs)[0][:, :n]
        out.append(X.T)
        x = X[:, -1].copy()
        remaining -= n
    return np.vstack(out)


def test_passive_motion_conserves_energy(model, params):
    """u = 0, base pinned, no ground, from the paper's start pose at rest: RK4, h = 1e-4, 1 s."""
    theta0 = paper_start_pose(params)[0]
    xs = _integrate(model, params, np.concatenate([theta0, np.zeros(5)]), np.zeros(5), PASSIVE)
    assert xs.shape == (10_001, 10)
    k, v = model.energy(xs[:, :5], xs[:, 5:], params)
    e = k + v
    drift = float(np.max(np.abs(e - e[0])))
    assert k.max() > 100.0  # it really falls: hundreds of joules change form
    assert drift <= 1e-8 * k.max(), f"|dE| = {drift:.3e} J, max K = {k.max():.1f} J"


def test_ssp_steps_equal_repeated_ssp_step(model, params):
    theta0 = paper_start_pose(params)[0]
    x = np.concatenate([theta0, np.linspace(-1.0, 1.0, 5)])
    u = np.array([10.0, -20.0, 5.0, 30.0, -15.0])
    fric = np.array([1.0, 0.3, 0.1, 0.0])
    h = 1e-3
    hs = np.full((1, model.n_substeps), h)
    X = model.fn("ssp_steps")(x, u, params.vector(), fric, hs)[0]
    step = model.fn("ssp_step")
    xk = x
    for k in range(model.n_substeps):
        xk = step(xk, u, params.vector(), fric, np.array([h]))[0]
        assert_close("physics ssp_steps vs ssp_step", X[:, k], xk, 1e-12, batch=False)


def test_constant_torque_work(model, params):
    """With constant u the energy gained is exactly the work u^T (phi(t) - phi(0))."""
    theta0 = paper_start_pose(params)[0]
    u = np.array([40.0, -60.0, 25.0, 80.0, -30.0])
    xs = _integrate(model, params, np.concatenate([theta0, np.zeros(5)]), u, PASSIVE,
                    seconds=0.5)
    k, v = model.energy(xs[:, :5], xs[:, 5:], params)
    work = (xs[:, :5] - theta0) @ R_REL.T @ u
    balance = k + v - (k[0] + v[0]) - work
    assert np.max(np.abs(balance)) <= 1e-8 * k.max()


def test_friction_dissipates(model, params):
    theta0 = paper_start_pose(params)[0]
    fric = np.array([2.0, 1.0, 0.05, 0.0])
    xs = _integrate(model, params, np.concatenate([theta0, np.zeros(5)]), np.zeros(5), fric,
                    seconds=0.5)
    k, v = model.energy(xs[:, :5], xs[:, 5:], params)
    e = k + v
    assert np.all(np.diff(e) <= 1e-9 * k.max())
    assert e[-1] < e[0] - 1.0
    # the friction force does negative work at every state
    q = model.fn("friction")(xs[:, :5], xs[:, 5:], fric)[0]
    assert np.all(np.einsum("ni,ni->n", q, xs[:, 5:]) <= 0.0)


# -- impact ----------------------------------------------------------------------------------------
def test_impact_map(model, params, states):
    th, dth, *_ = states
    plus, impulse = model.impact_impulse(th, dth, params)
    J, D = model.tip_jacobian(th, params), model.D(th, params)
    jn = np.linalg.norm(J, axis=(1, 2))
    # the swing tip stops: J dtheta+ = 0
    tip_v = np.linalg.norm(_mv(J, plus), axis=1)
    worst = float(np.max(tip_v / (jn * np.linalg.norm(dth, axis=1))))
    assert worst <= 1e-10, worst
    # the velocity jump is the impulse through J^T
    assert_close("physics impact D dq = J^T Lambda", _mv(D, plus - dth),
                 _mv(J.transpose(0, 2, 1), impulse), 1e-10)
    # kinetic energy never rises; it drops by the energy of the jump (plastic impact)
    k_minus, _ = model.energy(th, dth, params)
    k_plus, _ = model.energy(th, plus, params)
    assert np.all(k_plus <= k_minus * (1 + 1e-12))
    jump = 0.5 * np.einsum("ni,nij,nj->n", plus - dth, D, plus - dth)
    assert_close("physics impact energy loss", (k_minus - k_plus)[:, None], jump[:, None], 1e-10,
                 scale=float(np.sqrt(np.mean(k_minus**2))))
    # a second impact changes nothing
    again, impulse2 = model.impact_impulse(th, plus, params)
    assert_close("physics impact idempotent", again, plus, 1e-10,
                 scale=float(np.sqrt(np.mean(np.sum(dth**2, axis=1)))))


def test_impact_at_heel_strike(model, params):
    """At the start pose a swing tip moving down and forward is stopped; the impulse pushes up."""
    theta = paper_start_pose(params)[0]
    J = model.tip_jacobian(theta, params)
    # pre-impact rates that move the tip at (0.3, -0.4) m/s (least-norm), stance leg still-ish
    dth = np.linalg.lstsq(J, np.array([0.3, -0.4]), rcond=None)[0]
    plus, impulse = model.impact_impulse(theta, dth, params)
    assert np.linalg.norm(J @ plus) <= 1e-12
    assert impulse[1] > 0.0  # the ground pushes the foot up
    k_minus, _ = model.energy(theta, dth, params)
    k_plus, _ = model.energy(theta, plus, params)
    assert k_plus < k_minus


# -- double support -------------------------------------------------------------------------------
def test_dsp_keeps_tip_fixed_and_satisfies_eq3(model, params, states):
    th, dth, _, u, _ = states
    dd, lam = model.dsp_dynamics(th, dth, u, params)
    J = model.tip_jacobian(th, params)
    jd = model.tip_bias(th, dth, params)
    tip_acc = np.linalg.norm(_mv(J, dd) + jd, axis=1)
    bound = 1e-9 * (1.0 + np.linalg.norm(jd, axis=1))
    worst = int(np.argmax(tip_acc / bound))
    assert tip_acc[worst] <= bound[worst], (worst, tip_acc[worst], bound[worst])
    lhs = _mv(model.D(th, params), dd) + model.bias(th, dth, params)
    rhs = u @ R_REL + _mv(J.transpose(0, 2, 1), lam)
    assert_close("physics DSP eq. 3", lhs, rhs, 1e-10)


def test_dsp_static_foot_forces(model, params):
    """Standing still in the start pose with the rear foot carrying 40 % of the weight: the
    holding torques u = R^-T (G - J^T lam) give theta'' = 0 and exactly that tip force, and
    the two foot forces add up to the weight."""
    theta = paper_start_pose(params)[0]
    zero = np.zeros(5)
    mg = params.total_mass * params.gravity
    lam_set = np.array([15.0, 0.4 * mg])
    J = model.tip_jacobian(theta, params)
    u = np.linalg.solve(R_REL.T, model.G(theta, params) - J.T @ lam_set)
    dd, lam = model.dsp_dynamics(theta, zero, u, params)
    assert np.linalg.norm(dd) <= 1e-10 * params.gravity / 0.41
    np.testing.assert_allclose(lam, lam_set, rtol=0, atol=1e-10 * mg)
    base = model.base_reaction(theta, zero, dd, params, lam=lam)
    np.testing.assert_allclose(base, [-15.0, 0.6 * mg], rtol=0, atol=1e-10 * mg)


def test_dsp_accel_total_baumgarte(model, params):
    """Without friction and with the tip at the contact point the stabilised DSP is eq. 3."""
    th, dth, u = near_start_states(200, seed=5)
    p = params.vector()
    tips = model.points(th, params)["swing_tip"]
    dd0, lam0 = model.dsp_dynamics(th, dth, u, params)
    dd, lam = model.fn("dsp_accel_total")(th, dth, u, p, PASSIVE, tips, np.array([0.0]))
    assert_close("physics dsp_accel_total (stab 0)", dd, dd0, 1e-10)
    # with stab = a, the tip error obeys e'' = -2 a e' - a^2 e
    a = 15.0
    contact = tips[0] + np.array([0.01, -0.02])
    dd, _ = model.fn("dsp_accel_total")(th, dth, u, p, PASSIVE, contact, np.array([a]))
    J = model.tip_jacobian(th, params)
    e = tips - contact
    e_dot = _mv(J, dth)
    e_ddot = _mv(J, dd) + model.tip_bias(th, dth, params)
    assert_close("physics Baumgarte", e_ddot, -2 * a * e_dot - a * a * e, 1e-9)


def test_dsp_step_keeps_tip_fixed(model, params):
    th, dth, u = near_start_states(50, seed=6)
    J = model.tip_jacobian(th, params)
    # project the rates onto the constraint so that the tip starts at rest
    dth = np.array([v - np.linalg.pinv(j) @ (j @ v) for j, v in zip(J, dth, strict=True)])
    tips = model.points(th, params)["swing_tip"]
    x = np.hstack([th, dth])
    X = model.fn("dsp_steps")(x, u, params.vector(), PASSIVE, tips, np.array([0.0]),
                              np.full((1, model.n_substeps), 2.5e-4))[0]
    end = X[:, :, -1]
    moved = np.linalg.norm(model.points(end[:, :5], params)["swing_tip"] - tips, axis=1)
    assert np.max(moved) <= 1e-9, np.max(moved)  # 10 ms with the tip held: RK4 drift only


# -- relabelling ----------------------------------------------------------------------------------
POINT_MAP = {
    "ankle": "swing_tip",
    "knee1": "knee2",
    "hip": "hip",
    "torso_top": "torso_top",
    "knee2": "knee1",
    "swing_tip": "ankle",
    "com": "com",
}


def test_relabel_preserves_world_points(model, params, states):
    th = states[0]
    new = relabel(th)
    old_pts = model.points(th, params)
    new_pts = model.points(new.theta, params)
    shift = old_pts["swing_tip"]  # the new base foot sits at the old swing tip
    for name, old_name in POINT_MAP.items():
        assert_close("physics relabel points", new_pts[name] + shift, old_pts[old_name], 1e-10,
                     scale=1.0)


def test_relabel_preserves_energy_and_power(model, params, states):
    """At touchdown both feet are at rest (the impact stopped the swing tip, the base is
    pinned); then the kinetic energy does not depend on which foot is called the base."""
    th, dth_minus, _, u, _ = states
    dth = model.impact(th, dth_minus, params)
    new = relabel(th, dth, u)
    k, v = model.energy(th, dth, params)
    k2, v2 = model.energy(new.theta, new.dtheta, params)
    scale = params.total_mass * params.gravity * sum(params.length[:2])
    assert_close("physics relabel K", k2[:, None], k[:, None], 1e-10, scale=scale)
    # V is measured from the base foot's height: the new base is at the old tip's height
    tip_y = model.points(th, params)["swing_tip"][:, 1]
    mg = params.total_mass * params.gravity
    assert_close("physics relabel V", v2[:, None], (v - mg * tip_y)[:, None], 1e-10, scale=scale)
    power = np.einsum("ni,ni->n", u, dth @ R_REL.T)
    power2 = np.einsum("ni,ni->n", new.u, new.dtheta @ R_REL.T)
    assert_close("physics relabel power", power2[:, None], power[:, None], 1e-10,
                 scale=300.0 * 4.0)
    # generalized forces are reversed, so their power is preserved too
    force = u @ R_REL
    new_f = relabel(th, dth, u, force=force)
    np.testing.assert_allclose(new_f.force @ REVERSE, force, rtol=0, atol=0)
    np.testing.assert_allclose(new_f.force, new.u @ R_REL, rtol=1e-12, atol=1e-9)


def test_relabel_with_tip_on_ground_keeps_V(model, params):
    theta = paper_start_pose(params)[0]
    new = relabel(theta, np.zeros(5))
    _, v = model.energy(theta, np.zeros(5), params)
    _, v2 = model.energy(new.theta, np.zeros(5), params)
    assert abs(v2 - v) <= 1e-10 * abs(v)


def test_relabel_twice_is_identity(states):
    th, dth, _, u, _ = states
    force = np.arange(5.0)
    once = relabel(th, dth, u, force=force, base_x=1.25, tip_x=-0.1)
    twice = relabel(once.theta, once.dtheta, once.u, force=once.force)
    wrapped = (twice.theta - th + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(wrapped)) <= 1e-14
    np.testing.assert_array_equal(twice.dtheta, dth)
    np.testing.assert_allclose(twice.u, u, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(twice.force, force)
    assert once.base_x == pytest.approx(1.15) and once.rear_x == 1.25
    assert relabel(th).dtheta is None and relabel(th).u is None and relabel(th).base_x is None
    # standing straight maps to itself (mod 2 pi)
    wrapped = (relabel(STANDING).theta - STANDING + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(wrapped)) <= 1e-15


def test_relabel_rejects_bad_input():
    with pytest.raises(ValueError, match="theta"):
        relabel(np.zeros(4))
    with pytest.raises(ValueError, match="tip_x"):
        relabel(STANDING, base_x=0.0)


def test_relabel_dsp_is_equivariant(model, params):
    """Both feet held: swapping the labels swaps the roles of the two foot forces and nothing
    else (the links are symmetric in both parameter sets), so theta'' maps by the reversal."""
    assert params.mass == params.mass[::-1] and params.com_distance == params.com_distance[::-1]
    th, dth, u = near_start_states(300, seed=9)
    dd, lam = model.dsp_dynamics(th, dth, u, params)
    base = model.base_reaction(th, dth, dd, params, lam=lam)
    new = relabel(th, dth, u)
    dd2, lam2 = model.dsp_dynamics(new.theta, new.dtheta, new.u, params)
    base2 = model.base_reaction(new.theta, new.dtheta, dd2, params, lam=lam2)
    assert_close("physics relabel DSP ddtheta", dd2, dd @ REVERSE, 1e-10)
    assert_close("physics relabel DSP forces", np.hstack([lam2, base2]), np.hstack([base, lam]),
                 1e-10)
    # D itself depends on which foot is pinned; on the rates that keep both feet still
    # (the null space of J) the two labellings give the same kinetic energy.
    D, D2 = model.D(th, params), model.D(new.theta, params)
    J = model.tip_jacobian(th, params)
    null = np.array([np.linalg.svd(j)[2][2:].T for j in J])  # (n, 5, 3)
    reduced = null.transpose(0, 2, 1) @ D @ null
    reduced2 = null.transpose(0, 2, 1) @ (REVERSE @ D2 @ REVERSE) @ null
    assert_close("physics relabel D on null(J)", reduced2, reduced, 1e-10)


# -- the paper's start pose ------------------------------------------------------------------------
def test_paper_start_pose(model):
    params = default_params()
    theta, hip, tip, k1, k2 = paper_start_pose(params)
    deg = np.degrees(theta)
    np.testing.assert_allclose(deg, [27.1, -35.2, 0.0, 152.9, 215.2], atol=0.05)
    q = np.array([
        math.pi / 2 - theta[0],
        math.pi + theta[0] - theta[1],
        math.pi + theta[1] - theta[2],
        theta[3] - theta[2],
        math.pi + theta[4] - theta[3],
    ])
    np.testing.assert_allclose(np.degrees(q), [62.9, 242.3, 144.8, 152.9, 242.3], atol=0.05)
    assert abs(q[1] - q[4]) <= 1e-12  # congruent leg triangles: equal knee angles
    pts = model.points(theta, params)
    for name, where in [("hip", hip), ("swing_tip", tip), ("knee1", k1), ("knee2", k2)]:
        np.testing.assert_allclose(pts[name], where, rtol=0, atol=1e-12)
    assert pts["knee1"][0] > hip[0] and pts["knee2"][0] > hip[0]  # knees forward
    np.testing.assert_allclose(pts["torso_top"], hip + [0.0, params.length[2]], atol=1e-12)
    # inside Table 2
    lim = default_limits()
    for qi, (lo, hi) in zip(q, [lim.q1, lim.q2, lim.q3, lim.q4, lim.q5], strict=True):
        assert lo <= qi <= hi
    assert lim.hip_height[0] <= pts["hip"][1] <= lim.hip_height[1]


def test_relabel_held_drops_the_passive_ankle_and_keeps_the_power():
    """Held torques across a touchdown: the new ankle torque is 0, the others act where they
    did (u^T phi' unchanged once the old ankle torque is dropped)."""
    from biped_codegen.relabel import relabel, relabel_held

    rng = np.random.default_rng(3)
    R = np.eye(5) - np.eye(5, k=-1)
    for _ in range(20):
        theta, dtheta, u = rng.normal(size=5), rng.normal(size=5), rng.normal(size=5) * 50
        held = relabel_held(u)
        assert held[0] == 0.0
        sw = relabel(theta, dtheta)
        u0 = u.copy()
        u0[0] = 0.0
        assert held @ (R @ sw.dtheta) == pytest.approx(u0 @ (R @ dtheta), rel=1e-12, abs=1e-9)
    batch = rng.normal(size=(4, 5))
    np.testing.assert_array_equal(relabel_held(batch), np.array([relabel_held(b) for b in batch]))
