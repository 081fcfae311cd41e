"""The unilateral impact (``plant.impact = "unilateral"``, biped_codegen.impact) and its plant.

Impulses are the ground's on a foot, (tangential x, normal y), N s; velocities m/s, rad/s.
The floating-base model q = (p_b, theta): D_e = [[M I, M J_com], [M J_com^T, D]]; case A
("held") keeps both feet, case B ("released") only the landing one. The independent check is a
Pinocchio model of the same chain on a planar root (two prismatic joints at the base ankle):
its ``crba`` and frame Jacobians assemble the impact's KKT system by themselves.

Conventions: theta absolute link angles from the upward vertical, clockwise positive; the base
foot at the origin; relabel swaps the legs at a touchdown.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from biped_codegen import default_params, load_model
from biped_codegen.impact import (
    IMPACT_MODELS,
    ImpactResult,
    base_impulse_row,
    com_jacobian,
    floating_mass_matrix,
    hold_margin,
    pinned_impact,
    released_impact,
    total_mass,
    unilateral_impact,
)
from biped_codegen.plant import Plant, PlantConfig, impact_flags
from biped_codegen.poses import start_pose
from biped_codegen.relabel import relabel
from biped_codegen.types import Phase

ZERO = np.zeros(5)
MU = 0.8
#: The swing tip on the ground 25 cm ahead, the hip 10 cm ahead of the base foot.
POSE = start_pose(hip=(0.1, 0.68), rear_foot=(0.25, 0.0))
#: A foot that the CoP check cannot fault and a ground that cannot slip (plant runs).
BIG_FOOT = replace(default_params(), heel=1.0, toe=1.0)
NO_SLIP = 1e9

# -- the independent model -----------------------------------------------------------------
# Pinocchio's angles: body orientation alpha = -theta, alpha = A q + pi (0, 0, 0, 1, 1)
# (tests/test_pinocchio.py), so theta = T q + C, theta' = T q'.
_A = np.array([[1, 0, 0, 0, 0], [1, 1, 0, 0, 0], [1, 1, 1, 0, 0], [1, 1, 0, 1, 0],
               [1, 1, 0, 1, 1]], dtype=float)
_T = -_A
_C = np.array([0.0, 0.0, 0.0, -math.pi, -math.pi])
#: (p_b', theta') = S v_pin on the planar root.
_S = np.block([[np.eye(2), np.zeros((2, 5))], [np.zeros((5, 2)), _T]])


def _se3(y: float = 0.0, angle: float = 0.0) -> pin.SE3:
    return pin.SE3(pin.utils.rotate("z", angle), np.array([0.0, y, 0.0]))


def floating_pin_model(params) -> tuple[pin.Model, int, int]:
    """The five-link chain on a planar root (x, y prismatic joints at the base ankle);
    returns (model, base-ankle frame id, swing-tip frame id)."""
    l, m, inertia, d = params.length, params.mass, params.inertia, params.com_distance
    model = pin.Model()
    jx = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "root_x")
    jy = model.addJoint(jx, pin.JointModelPY(), pin.SE3.Identity(), "root_y")

    def link(parent, placement, name, k, lever):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, name)
        body = pin.Inertia(m[k], np.array([0.0, lever, 0.0]), np.diag([inertia[k]] * 3))
        model.appendBodyToJoint(jid, body, pin.SE3.Identity())
        return jid

    ankle = link(jy, _se3(), "ankle", 0, d[0])
    knee1 = link(ankle, _se3(y=l[0]), "knee1", 1, d[1])
    link(knee1, _se3(y=l[1]), "torso", 2, d[2])
    hip2 = link(knee1, _se3(y=l[1], angle=math.pi), "hip2", 3, l[3] - d[3])
    knee2 = link(hip2, _se3(y=l[3]), "knee2", 4, l[4] - d[4])
    base = model.addFrame(pin.Frame("base_pt", ankle, _se3(), pin.FrameType.OP_FRAME))
    tip = model.addFrame(pin.Frame("tip_pt", knee2, _se3(y=l[4]), pin.FrameType.OP_FRAME))
    return model, base, tip


def pin_impact(theta: np.ndarray, dtheta: np.ndarray, held: bool):
    """The impact by Pinocchio's mass matrix and Jacobians: the KKT system
    [[M, -J^T], [J, 0]] [v+; L] = [M v-; 0] with the tip's rows (and the base's if ``held``).
    Returns (theta'+, landing impulse, base impulse, base velocity after) in our labels."""
    params = default_params()
    model, base, tip = floating_pin_model(params)
    data = model.createData()
    q = np.concatenate((np.zeros(2), np.linalg.solve(_T, theta - _C)))
    v_minus = np.linalg.solve(_S, np.concatenate((np.zeros(2), dtheta)))
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    rows = [pin.getFrameJacobian(model, data, tip, lwa)[:2]]
    if held:
        rows.append(pin.getFrameJacobian(model, data, base, lwa)[:2])
    jac = np.vstack(rows)
    n, k = mass.shape[0], jac.shape[0]
    kkt = np.block([[mass, -jac.T], [jac, np.zeros((k, k))]])
    sol = np.linalg.solve(kkt, np.concatenate((mass @ v_minus, np.zeros(k))))
    out = _S @ sol[:n]
    lam = sol[n:]
    base_imp = lam[2:4] if held else np.zeros(2)
    return out[2:], lam[:2], base_imp, out[:2]


def tip_velocity_state(theta: np.ndarray, v_tip, model=None) -> np.ndarray:
    """Swing-leg-only rates (rad/s) giving the swing tip the velocity v_tip (m/s)."""
    m = model or load_model()
    j = m.tip_jacobian(theta, default_params().vector())
    d = np.zeros(5)
    d[3:] = np.linalg.pinv(j[:, 3:]) @ np.asarray(v_tip, dtype=float)
    return d


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def p():
    return default_params().vector()


def random_impacts(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Touchdown-like states near POSE: the tip moving down."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        th = POSE + rng.normal(scale=0.05, size=5)
        v_tip = np.array([rng.uniform(-0.5, 0.5), -rng.uniform(0.05, 1.0)])
        d = tip_velocity_state(th, v_tip) + rng.normal(scale=0.5, size=5) * [1, 1, 1, 0, 0]
        out.append((th, d))
    return out


# -- the impulse balance against Pinocchio -------------------------------------------------
def test_floating_mass_matrix_is_pinocchios(model, p):
    """D_e from the compiled D and J_com equals the planar-root model's crba."""
    pm, _, _ = floating_pin_model(default_params())
    data = pm.createData()
    s_inv = np.linalg.inv(_S)
    for th, _ in random_impacts(10, seed=1):
        q = np.concatenate((np.zeros(2), np.linalg.solve(_T, th - _C)))
        mass = pin.crba(pm, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        ours = floating_mass_matrix(model.D(th, p), com_jacobian(model, th, p), total_mass(p))
        np.testing.assert_allclose(ours, s_inv.T @ mass @ s_inv, rtol=0, atol=1e-10)


def test_released_impact_against_pinocchio(model, p):
    """Case B (only the tip held) against Pinocchio's KKT, and its own balance: the tip stops,
    no impulse at the base, D_e (q'+ - q'-) = E_t^T L_t, no energy gained."""
    mass = total_mass(p)
    for th, d in random_impacts(20, seed=2):
        dth, lam, v_b = released_impact(model.D(th, p), com_jacobian(model, th, p),
                                        model.tip_jacobian(th, p), mass, d)
        ref = pin_impact(th, d, held=False)
        np.testing.assert_allclose(dth, ref[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(lam, ref[1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(v_b, ref[3], rtol=0, atol=1e-10)
        j = model.tip_jacobian(th, p)
        assert np.abs(v_b + j @ dth).max() < 1e-12  # the landing tip at rest in the world
        de = floating_mass_matrix(model.D(th, p), com_jacobian(model, th, p), mass)
        dq = np.concatenate((v_b, dth - d))
        e_t = np.hstack((np.eye(2), j))
        np.testing.assert_allclose(de @ dq, e_t.T @ lam, rtol=0, atol=1e-10)
        k_minus = 0.5 * d @ model.D(th, p) @ d
        q_plus = np.concatenate((v_b, dth))
        assert 0.5 * q_plus @ de @ q_plus <= k_minus + 1e-12


def test_held_impact_against_pinocchio(model, p):
    """Case A (both feet held) = eq. 5 with the base impulse M dv_com - L_t, against
    Pinocchio's KKT with both feet's rows."""
    for th, d in random_impacts(20, seed=3):
        res = pinned_impact(model, th, d, p)
        ref = pin_impact(th, d, held=True)
        np.testing.assert_allclose(res.dtheta_plus, ref[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.landing_impulse, ref[1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.base_impulse, ref[2], rtol=0, atol=1e-9)
        assert np.abs(ref[3]).max() < 1e-12


# -- the case selection ---------------------------------------------------------------------
def test_positive_base_impulse_is_held_as_pinned(model, p):
    """A tip arriving fast forward and slowly down (as at the nominal's first touchdown): the
    pin pushes the base foot (L_b,y > 0), so case A, the post-impact rates those of eq. 5."""
    d = tip_velocity_state(POSE, (0.35, -0.05), model)
    pinned = pinned_impact(model, POSE, d, p)
    assert pinned.base_impulse[1] > 0.005
    res = unilateral_impact(model, POSE, d, p)
    assert res.case == "held" and res.feasible and not res.slow_release
    assert np.array_equal(res.dtheta_plus, model.impact(POSE, d, p))
    assert np.array_equal(res.base_impulse, pinned.base_impulse)
    assert np.array_equal(res.base_velocity, ZERO[:2])


def test_negative_base_impulse_releases_and_the_foot_moves_up(model, p):
    """The tip straight down at 0.5 m/s: the pin would pull the base foot (L_b,y < 0);
    released, it leaves upward, at the velocity the relabelled model gives its swing tip."""
    d = tip_velocity_state(POSE, (0.0, -0.5), model)
    assert pinned_impact(model, POSE, d, p).base_impulse[1] < -0.1
    res = unilateral_impact(model, POSE, d, p)
    assert res.case == "released" and res.feasible
    assert res.base_velocity[1] > 0.01 and np.array_equal(res.base_impulse, ZERO[:2])
    assert res.pinned_base_impulse[1] < -0.1
    assert res.landing_impulse[1] > 0.0
    assert not np.allclose(res.dtheta_plus, model.impact(POSE, d, p), atol=1e-6)
    sw = relabel(POSE, res.dtheta_plus)  # the new base (the landed tip) at rest
    v_old_base = model.tip_jacobian(sw.theta, p) @ sw.dtheta
    np.testing.assert_allclose(v_old_base, res.base_velocity, rtol=0, atol=1e-12)
    assert impact_flags(res, MU) == []


def test_the_base_impulse_row_is_the_pinned_impacts(model, p):
    """L_b,y = c . L_t: the row gives the pinned impact's base impulse for any landing."""
    for th, d in random_impacts(20, seed=3):
        res = pinned_impact(model, th, d, p)
        c = base_impulse_row(model, th, p)
        assert c @ res.landing_impulse == pytest.approx(res.base_impulse[1], abs=1e-9)


@pytest.mark.parametrize("step", [0.05, 0.1, 0.25])
def test_no_landing_in_the_cone_keeps_the_old_foot_at_a_walking_pose(model, p, step):
    """At touchdown poses of steps 5-25 cm, the hip over either foot or midway, every
    landing impulse inside the cone pulls at the old foot: the margin is negative, and the
    landing the tests above hold as pinned has its impulse far outside the cone."""
    for hip in (0.0, 0.5, 1.0):
        pose = start_pose(hip=(hip * step, 0.68), rear_foot=(step, 0.0))
        margin = hold_margin(model, pose, p, MU)
        assert margin < -0.02, (hip, margin)  # measured -0.053 to -0.067 per N s
    held = pinned_impact(model, POSE, tip_velocity_state(POSE, (0.35, -0.05), model), p)
    assert held.base_impulse[1] > 0 and abs(held.landing_impulse[0]) > MU * \
        held.landing_impulse[1]


@pytest.mark.parametrize("pose", [start_pose(), start_pose(hip=(0.05, 0.69),
                                                            rear_foot=(0.1, 0.0))])
def test_a_slow_set_down_keeps_the_other_foot(model, p, pose):
    """A foot set down straight behind or ahead of the other releases it at about 8 % of its
    own speed: at 1 cm/s slower than the plant's g h / 2 (held, a slow release), at 4 cm/s
    faster (released, and it must come down again)."""
    v_min = 0.5 * default_params().gravity * PlantConfig().h
    slow = unilateral_impact(model, pose, tip_velocity_state(pose, (0.0, -0.01), model), p,
                             v_min)
    assert slow.case == "held" and slow.slow_release
    assert 0.0 < slow.release_velocity[1] < v_min  # measured 0.78-0.79 mm/s
    fast = unilateral_impact(model, pose, tip_velocity_state(pose, (0.0, -0.04), model), p,
                             v_min)
    assert fast.case == "released" and fast.base_velocity[1] > v_min  # measured 3.1 mm/s


def test_slow_release_is_held(model, p):
    """The same state slowed down (the impact is linear in theta'-) until the foot would leave
    at half of g h / 2: held (A, as eq. 5), marked slow_release, not flagged."""
    h = PlantConfig().h
    v_min = 0.5 * default_params().gravity * h
    d = tip_velocity_state(POSE, (0.0, -0.5), model)
    v = unilateral_impact(model, POSE, d, p).base_velocity[1]
    d_slow = d * (0.5 * v_min / v)
    res = unilateral_impact(model, POSE, d_slow, p, min_release_velocity=v_min)
    assert res.case == "held" and res.slow_release and res.feasible
    assert res.release_velocity[1] == pytest.approx(0.5 * v_min, rel=1e-9)
    assert np.array_equal(res.dtheta_plus, model.impact(POSE, d_slow, p))
    assert res.base_impulse[1] < 0.0 and impact_flags(res, MU) == []
    # without the threshold the same state is released
    assert unilateral_impact(model, POSE, d_slow, p).case == "released"


# -- the check's flags ----------------------------------------------------------------------
def _result(case: str, landing=(0.0, 1.0), base=(0.0, 0.0), v=(0.0, 0.0), **kw) -> ImpactResult:
    return ImpactResult(case, ZERO.copy(), np.array(landing, float), np.array(base, float),
                        np.array(v, float), **kw)


@pytest.mark.parametrize(
    "res, feet",
    [
        (_result("held", base=(0.0, 0.5)), []),
        (_result("held", landing=(0.0, -0.1), base=(0.0, 0.5)), ["landing"]),
        (_result("held", landing=(0.9, 1.0), base=(0.0, 0.5)), ["landing"]),  # outside mu
        (_result("held", base=(0.5, 0.5)), ["base"]),  # held, outside the cone
        (_result("held", base=(0.0, -0.2), release_velocity=np.array([0.0, -0.01]),
                 feasible=False), ["base"]),  # released it would sink
        (_result("held", base=(0.0, -0.001), release_velocity=np.array([0.0, 1e-4]),
                 slow_release=True), []),
        (_result("released", v=(0.0, 0.02)), []),
        (_result("released", v=(0.0, -0.02)), ["base"]),  # released, moving into the ground
        (_result("released", landing=(0.0, -0.5), v=(0.0, 0.02)), ["landing"]),
        (_result("pinned", base=(0.0, -0.2)), ["base"]),  # today's check: the pin pulls
        (_result("pinned", landing=(0.0, -0.2), base=(0.0, 0.3)), ["landing"]),
    ],
)
def test_impact_flags(res, feet):
    assert [foot for foot, _ in impact_flags(res, MU)] == feet


def test_infeasible_flag_names_the_release():
    res = _result("held", base=(0.0, -0.2), release_velocity=np.array([0.0, -0.01]),
                  feasible=False)
    (foot, what), = impact_flags(res, MU)
    assert foot == "base" and "into the ground" in what and "-0.2" in what


# -- the plant -----------------------------------------------------------------------------
def _drop(impact: str, check: str = "ideal", n: int = 6) -> Plant:
    """A swing foot dropped 3 cm from 12 cm ahead, no torques (tests/test_contact.py)."""
    plant = Plant(BIG_FOOT, config=PlantConfig(mu=NO_SLIP, impact=impact, contact_check=check))
    seen = {}
    touchdown = plant._touchdown

    def spy():
        if "pre" not in seen:
            seen["pre"], seen["steps"] = plant.state, plant.state.steps
        touchdown()
        seen.setdefault("post", plant.state)

    plant._touchdown = spy
    plant.seen = seen
    plant.reset(start_pose(hip=(0.0, 0.7), rear_foot=(0.12, 0.03)), ZERO, "SSP")
    for _ in range(n):
        plant.step(ZERO)
        if plant.fall is not None:
            break
    return plant


def test_plant_released_touchdown_goes_to_ssp_on_the_new_base():
    """Unilateral: the dropped foot lands, the old base foot is released (case B): SSP on the
    landed foot at once with the legs swapped (steps 1), a lift-off "released at impact" at
    the same instant, the post-impact state relabel(theta, case B's rates), no impact episode
    (pinned: one, at the base foot), and strict goes on past the touchdown."""
    plant = _drop("unilateral")
    pre, post = plant.seen["pre"], plant.seen["post"]
    ev = [e for e in plant.log.events if e["t"] == pre.t]
    assert [e["kind"] for e in ev] == ["touchdown", "lift-off"]
    td, lo = ev
    assert td["impact_case"] == "released" and td["base_velocity"][1] > 0.01
    assert td["pinned_base_impulse"][1] < 0.0 and lo["cause"] == "released at impact"
    assert post.phase is Phase.SSP and post.steps == 1 and post.rear_x is None
    res = unilateral_impact(plant.model, pre.theta, pre.dtheta, plant.p_true,
                            0.5 * plant.true_params.gravity * plant.config.h)
    sw = relabel(pre.theta, res.dtheta_plus)
    assert np.array_equal(post.theta, sw.theta) and np.array_equal(post.dtheta, sw.dtheta)
    assert plant.validity.contact_violations["impact"] == 0
    assert _drop("pinned").validity.contact_violations["impact"] == 1
    strict = _drop("unilateral", "strict")
    assert strict.fall is None and strict.state.t == pytest.approx(0.12)
    assert strict.state.steps >= 1
    pinned_strict = _drop("pinned", "strict")
    assert pinned_strict.fall is not None and "impact at the base" in pinned_strict.fall.reason


def test_released_foot_lands_where_it_comes_back_to_the_ground():
    """After the release the old base foot (behind, never 5 mm up) comes back down: it lands
    at the ground (a rear touchdown "landed" that swaps the legs again), not 3 mm below; the
    swing tip never goes 1 mm under the ground."""
    plant = _drop("unilateral", n=10)
    rear = [e for e in plant.log.events if e["kind"] == "rear-touchdown"]
    assert rear and rear[0]["cause"] == "landed" and rear[0]["relabelled"]
    assert plant.validity.contact_violations["penetration"] == 0
    assert plant.validity.min_swing_tip_height > -1e-6


def test_held_impacts_give_the_pinned_run_bit_for_bit():
    """A tip 0.2 mm up arriving fast forward (1 m/s) and slowly down (0.1 m/s): the pin
    pushes the base foot (case A) at the touchdown; the unilateral run's log equals the
    pinned one's."""
    runs = {}
    th = start_pose(hip=(0.1, 0.68), rear_foot=(0.25, 0.0002))
    d = tip_velocity_state(th, (1.0, -0.1))
    for mode in IMPACT_MODELS:
        plant = Plant(BIG_FOOT, config=PlantConfig(mu=NO_SLIP, impact=mode, falls=False))
        plant.reset(th, d, "SSP")
        for _ in range(2):
            plant.step(ZERO)
        runs[mode] = plant
    td = [e for e in runs["unilateral"].log.events if e["kind"] == "touchdown"]
    assert td and td[0]["impact_case"] == "held" and td[0]["base_impulse"][1] > 0.02
    a, b = runs["pinned"].log.arrays(), runs["unilateral"].log.arrays()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


# -- the option -----------------------------------------------------------------------------
def test_option_default_and_validation():
    assert PlantConfig().impact == "pinned" and IMPACT_MODELS == ("pinned", "unilateral")
    with pytest.raises(ValueError, match="plant.impact"):
        PlantConfig(impact="rigid")
    from biped_codegen.scenarios import get_scenario

    sc = get_scenario({"name": "x", "plant": {"impact": "unilateral"}})
    assert sc.plant.impact == "unilateral"
    with pytest.raises(ValueError, match="plant.impact"):
        get_scenario({"name": "x", "plant": {"impact": "soft"}})


def test_default_nominal_unchanged():
    """The default plant is the pinned one: the nominal walk as before this option (6 steps,
    1.19926734522674 m; docs/experiments.md prints 1.1992673452267388, this machine's build
    gives 1.199267345226736), every impact pinned."""
    from biped_codegen.scenarios import run_scenario

    s = run_scenario("nominal").summary
    assert s["steps"] == 6 and s["distance_m"] == pytest.approx(1.19926734522674, abs=1e-9)
    assert s["impact_model"] == "pinned" and s["impact_cases"] == {"pinned": 8}
    assert s["contact_violations"]["impact"] == 8
