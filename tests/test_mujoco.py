"""The MuJoCo plant: the same open-loop motion as the hybrid plant on a flat foot, a foot that
behaves like a foot (slips, tips about the toe, leaves the ground, refuses a loaded
lift-off), the model built from the plant's own parameters, the touchdown's relabelling and
a short closed loop the summary accepts. Short runs: the file takes well under a minute.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytest.importorskip("mujoco")

from biped_codegen.control import Controller  # noqa: E402
from biped_codegen.disturbances import ParameterMismatch  # noqa: E402
from biped_codegen.joints import joint_torque  # noqa: E402
from biped_codegen.log import COLUMNS  # noqa: E402
from biped_codegen.mujoco_plant import MujocoPlant, make_plant  # noqa: E402
from biped_codegen.params import Params  # noqa: E402
from biped_codegen.plant import Plant, PlantConfig  # noqa: E402
from biped_codegen.poses import start_pose  # noqa: E402
from biped_codegen.relabel import relabel  # noqa: E402
from biped_codegen.results import summarize  # noqa: E402
from biped_codegen.scenarios import get_scenario  # noqa: E402
from biped_codegen.types import Measurement, Phase  # noqa: E402

#: A foot with a heel; the next issue's default.
P = Params(heel=0.05)
#: Single support: the hip 3 cm ahead of the stance ankle (the CoP in front of the ankle, on
#: the sole), the swing foot 6 cm up behind.
SSP_POSE = {"hip": (0.03, 0.7), "rear_foot": (-0.15, 0.06)}
LIGHT = PlantConfig(foot_mass=0.001)  # 1 g feet: the paper's massless ones, nearly


def gravity_torques(plant, theta: np.ndarray) -> np.ndarray:
    """Joint torques holding the SSP pose against gravity (N m)."""
    return joint_torque(plant.model.G(theta, plant.p_true))


def sole_cop(plant: MujocoPlant, foot: int) -> float:
    """The CoP of the ground's contact forces on one foot relative to its ankle (m)."""
    mj, d = plant._mj, plant.mj_data
    x_ankle = d.xpos[plant._foot_body[foot], 0]
    num = den = 0.0
    f = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        g = c.geom2 if plant._sphere[c.geom2] >= 0 else c.geom1
        if plant._sphere[g] // 2 != foot:
            continue
        mj.mj_contactForce(plant.mj_model, d, i, f)
        num += (c.pos[0] - x_ankle) * f[0]
        den += f[0]
    return num / den


def test_open_loop_matches_the_hybrid_plant():
    """1 g feet, the same parameters, start state and torques (gravity compensation plus a
    swing-hip and knee push), 0.1 s of SSP with the stance foot flat and the forces inside
    the cone: the link angles agree within 1e-3 rad (measured 3.5e-4), the ground forces
    within 1 N, and MuJoCo's CoP is -tau1/Fy."""
    theta0 = start_pose(P, **SSP_POSE)
    hybrid, mj = Plant(P, config=LIGHT), MujocoPlant(P, config=LIGHT)
    hybrid.reset(theta0, np.zeros(5), Phase.SSP)
    mj.reset(theta0, np.zeros(5), Phase.SSP)
    u = gravity_torques(hybrid, theta0) + np.array([0.0, 0.0, 0.0, 20.0, -10.0])
    worst = 0.0
    for _ in range(5):
        a, b = hybrid.step(u), mj.step(u)
        assert a.phase is b.phase is Phase.SSP
        worst = max(worst, float(np.abs(a.theta - b.theta).max()))
        np.testing.assert_allclose(mj.log.last("reaction"), hybrid.log.last("reaction"),
                                   atol=1.0)
    assert worst < 1e-3
    assert worst > 0.0  # two engines
    v = mj.validity
    assert v.max_friction_ratio < 0.05 and v.min_vertical_reaction > 700.0
    assert v.contact_violations == {}
    assert abs(math.degrees(mj.foot_pitch()[0])) < 0.01  # the stance foot stays flat
    assert v.max_foot_slip < 1e-5 and v.max_penetration < 1e-4
    # the CoP sign: u1 < 0 (braking) puts it in front of the ankle, toward the toe
    assert u[0] < 0 and mj.log.last("cop") > 0
    assert sole_cop(mj, 0) == pytest.approx(mj.log.last("cop"), abs=2e-3)


def _slip(mu: float) -> float:
    theta0 = start_pose(P, **SSP_POSE)
    mj = MujocoPlant(P, config=PlantConfig(foot_mass=0.001, mu=mu))
    mj.reset(theta0, np.zeros(5), Phase.SSP)
    u = gravity_torques(mj, theta0) + np.array([0.0, 0.0, -150.0, 150.0, 0.0])
    for _ in range(5):
        mj.step(u)
    return mj.validity.max_foot_slip, mj.validity.max_friction_ratio


def test_lowering_mu_makes_a_loaded_foot_slip():
    """The hips thrown apart push the stance foot back: on mu = 0.8 it holds (the force
    ratio stays under mu), on mu = 0.02 it slides."""
    held, ratio_held = _slip(0.8)
    slid, ratio_slid = _slip(0.02)
    assert ratio_held < 0.8 and held < 1e-4
    assert ratio_slid == pytest.approx(0.02, rel=0.02)  # at the cone
    assert slid > 2e-3  # measured 3.5 mm in 0.1 s (held: below 0.1 mm)


def test_a_cop_past_the_toe_tips_the_foot_about_the_toe():
    """u1 = -300 N m asks for a CoP past the toe: the heel rises, the toe stays
    where it is, the check counts a "cop" episode (and strict ends the run there)."""
    theta0 = start_pose(P, **SSP_POSE)
    for check in ("ideal", "strict"):
        mj = MujocoPlant(P, config=PlantConfig(contact_check=check))
        mj.reset(theta0, np.zeros(5), Phase.SSP)
        u = gravity_torques(mj, theta0)
        u[0] = -300.0  # the actuator limit: a CoP 0.37 m ahead of the ankle at the weight
        d = mj.mj_data
        heel, toe = mj._sphere_geom[0], mj._sphere_geom[1]
        toe_x0 = d.geom_xpos[toe, 0]
        for _ in range(3):
            if mj.fall is None:
                mj.step(u)
        if check == "strict":
            assert mj.fall is not None and mj.fall.reason.startswith("contact cop at the base")
            assert mj.validity.first_contact_violation["kind"] == "cop"
            continue
        assert math.degrees(mj.foot_pitch()[0]) > 3.0  # clockwise: toe down, heel up
        assert d.geom_xpos[heel, 2] > 0.01
        assert abs(d.geom_xpos[toe, 0] - toe_x0) < 1e-3
        assert d.geom_xpos[toe, 2] - 0.002 < 1e-3  # the toe on the ground
        assert mj.validity.contact_violations.get("cop", 0) >= 1


def test_a_foot_pulled_up_leaves_the_ground_and_a_loaded_one_refuses():
    """DSP in the start pose: a lift-off request while the rear foot carries its share is
    refused and counted; the rear knee flexed (u5 > 0) pulls the foot up, the phase becomes
    SSP by itself and the foot clears the ground."""
    theta0 = start_pose(P)
    mj = MujocoPlant(P)
    m0 = mj.reset(theta0, np.zeros(5), Phase.DSP)
    assert m0.phase is Phase.DSP and m0.rear_x == pytest.approx(-0.1, abs=1e-6)
    u = gravity_torques(mj, theta0)
    m1 = mj.step(u, lift_off=True)
    v = mj.validity
    assert v.liftoff_refusals == 1 and v.max_liftoff_rear_load > 50.0
    assert any(e["kind"] == "lift-off-refused" for e in mj.log.events)
    assert m1.samples.phase[0] == int(Phase.DSP)
    u[4] += 40.0
    for _ in range(5):
        m = mj.step(u)
    lifts = [e for e in mj.log.events if e["kind"] == "lift-off"]
    assert lifts and lifts[0]["cause"] == "rear reaction reached zero"
    assert m.phase is Phase.SSP and m.rear_x is None
    assert mj.log.last("swing_tip")[1] > 5e-3
    assert mj.log.last("reaction")[2:].tolist() == [0.0, 0.0]


def test_the_model_is_built_from_the_perturbed_parameters():
    """Case 1's +50 % mass, inertia and CoM distance are the MuJoCo model's too."""
    mj = MujocoPlant(P, [ParameterMismatch(1.5, 1.5, 1.5)], config=PlantConfig(foot_mass=0.2))
    m = mj.mj_model
    true = P.perturbed(1.5, 1.5, 1.5)
    assert mj.true_params == true
    bodies = {"thigh_a": 1, "shank_a": 0, "torso": 2, "thigh_b": 3, "shank_b": 4}
    for name, i in bodies.items():
        b = m.body(name).id
        assert m.body_mass[b] == pytest.approx(1.5 * P.mass[i])
        assert m.body_inertia[b, 1] == pytest.approx(1.5 * P.inertia[i])  # in-plane
        com = 1.5 * P.com_distance[i]
        assert m.body_ipos[b, 2] == pytest.approx(com if name == "torso" else
                                                  -(P.length[i] - com))
    assert m.body_mass[m.body("foot_a").id] == pytest.approx(0.2)
    assert m.opt.timestep == 0.0005 and m.opt.cone == 1  # elliptic
    assert m.geom_friction[m.geom("floor").id, 0] == pytest.approx(0.8)
    assert isinstance(make_plant(P, config=PlantConfig(engine="mujoco")), MujocoPlant)
    assert isinstance(make_plant(P), Plant)


def test_touchdown_ahead_swaps_the_labels():
    """Dropped with the swing foot 12 cm ahead: it lands, ``steps`` grows, the new base is the
    landed foot, the old base the rear one, and theta is the relabelled one (continuous)."""
    theta0 = start_pose(P, hip=(0.0, 0.7), rear_foot=(0.12, 0.03))
    mj = MujocoPlant(P)
    mj.reset(theta0, np.zeros(5), Phase.SSP)
    u = np.zeros(5)  # it falls forward onto the swing foot
    before = None
    for _ in range(20):
        prev = mj.state
        m = mj.step(u)
        if m.steps:
            before = prev
            break
    assert m.steps == 1 and mj.base_leg == "b"
    td = next(e for e in mj.log.events if e["kind"] == "touchdown")
    assert td["step_length"] == pytest.approx(0.12, abs=0.01)
    k = int(np.argmax(m.samples.steps == 1))  # the first sample in the new labels
    assert m.base_x == pytest.approx(td["base_x"], abs=1e-3)
    swapped = relabel(m.samples.theta[k - 1]).theta if k else relabel(before.theta).theta
    np.testing.assert_allclose(m.samples.theta[k], swapped, atol=0.02)  # 1 ms apart


def test_short_closed_loop_gives_measurements_and_a_summary():
    """About 1 s of the nominal with the controller: a Measurement every interval, 20 sensor
    samples in each, the hybrid plant's log columns, and a summary."""
    sc = get_scenario("nominal")
    cfg = PlantConfig(engine="mujoco")
    plant = make_plant(sc.params, sc.disturbances, seed=sc.seed, config=cfg)
    ctrl = Controller(sc.params, sc.controller, dt=cfg.dt)
    theta0 = start_pose(sc.params)
    meas = plant.reset(theta0, np.zeros(5), Phase.DSP)
    ctrl.reset(start=(theta0, np.zeros(5)))
    wall = time.perf_counter()
    end = "t_max"
    for _ in range(50):
        u = ctrl.step(meas)
        meas = plant.step(u, lift_off=ctrl.lift_off, inner=ctrl.inner)
        assert isinstance(meas, Measurement)
        if plant.fall is not None:
            end = "fall"
            break
        assert len(meas.samples) == 20
        assert np.all(np.diff(meas.samples.t) == pytest.approx(1e-3))
    arrays = plant.log.arrays()
    assert set(COLUMNS) <= set(arrays)
    n = len(plant.log)
    for k, width in COLUMNS.items():
        assert arrays[k].shape == ((n,) if width == 0 else (n, width))
    summary = summarize(sc, plant, ctrl, end, None, time.perf_counter() - wall)
    assert summary["fell"] == (plant.fall is not None)
    assert summary["duration_s"] == pytest.approx(meas.t)
    assert np.isfinite(summary["distance_m"])
    v = plant.validity.as_dict()
    for key in ("contact_violations", "first_contact_violation", "max_foot_slip",
                "max_liftoff_rear_load", "liftoff_refusals", "max_penetration",
                "max_loaded_foot_pitch_deg"):
        assert key in v
    assert summary["plant"] == "mujoco"
    assert summary["max_penetration_m"] == v["max_penetration"]
    assert summary["max_loaded_foot_pitch_deg"] == v["max_loaded_foot_pitch_deg"]
