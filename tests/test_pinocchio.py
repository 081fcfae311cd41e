"""The compiled model against an independent rigid-body library (Pinocchio), numerically.

The same planar five-link chain is built as a ``pin.Model`` with revolute-z joints, as a tree:
ankle joint at the origin -> knee -> hip, where the torso and the swing thigh are both children
of the stance thigh's hip end; the swing knee is a child of the swing thigh. Every body's local
+y axis runs along its link (from the joint to the link's far end).

Angle map. Pinocchio turns counter-clockwise about z, so a body whose link has our clockwise
absolute angle theta_i has world orientation alpha_i = -theta_i. With the joint angles q:
alpha_1 = q1, alpha_2 = alpha_1 + q2, alpha_3 = alpha_2 + q3 (torso), and the swing hip's placement
is turned by pi so that q = 0 is standing straight with the swing leg hanging down
(theta_4 = theta_5 = pi): alpha_4 = alpha_2 + pi + q4, alpha_5 = alpha_4 + q5. Hence
theta = T q + c with the constant T = -A (A the tree's path-sum matrix) and c = (0, 0, 0, -pi, -pi),
and every Pinocchio quantity maps as M_pin = T^T D T, tau_pin = T^T Q, J_pin = J T, qdd = T^-1 thdd.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import assert_close, random_states

N = 200
RTOL = 1e-9

# Rows: the joints on the path from the root to each body (alpha = A q + pi * [0,0,0,1,1]).
A = np.array(
    [
        [1, 0, 0, 0, 0],
        [1, 1, 0, 0, 0],
        [1, 1, 1, 0, 0],
        [1, 1, 0, 1, 0],
        [1, 1, 0, 1, 1],
    ],
    dtype=float,
)
T = -A
C = np.array([0.0, 0.0, 0.0, -math.pi, -math.pi])
T_INV = np.linalg.inv(T)
R_REL = np.eye(5) - np.eye(5, k=-1)  # phi = R theta, Q = R^T u


def q_of_theta(theta):
    return (np.asarray(theta) - C) @ T_INV.T


def theta_of_q(q):
    return np.asarray(q) @ T.T + C


def _se3(x=0.0, y=0.0, angle=0.0):
    return pin.SE3(pin.utils.rotate("z", angle), np.array([x, y, 0.0]))


def build_pin_model(params):
    """Pinocchio model of the biped for a Params; returns (model, frame ids by point name)."""
    l, m, inertia, d = params.length, params.mass, params.inertia, params.com_distance
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0.0, -params.gravity, 0.0]), np.zeros(3))

    def link(parent, placement, name, k, lever):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, name)
        # Rotational inertia about the CoM; only the z entry matters for planar motion.
        body = pin.Inertia(m[k], np.array([0.0, lever, 0.0]), np.diag([inertia[k]] * 3))
        model.appendBodyToJoint(jid, body, pin.SE3.Identity())
        return jid

    ankle = link(0, _se3(), "ankle", 0, d[0])
    knee1 = link(ankle, _se3(y=l[0]), "knee1", 1, d[1])
    torso = link(knee1, _se3(y=l[1]), "torso", 2, d[2])
    # Swing leg: CoMs measured back from the far (lower) end of each link.
    hip2 = link(knee1, _se3(y=l[1], angle=math.pi), "hip2", 3, l[3] - d[3])
    knee2 = link(hip2, _se3(y=l[3]), "knee2", 4, l[4] - d[4])

    frames = {}
    for name, joint, y in [
        ("ankle", ankle, 0.0),
        ("knee1", knee1, 0.0),
        ("hip", torso, 0.0),
        ("torso_top", torso, l[2]),
        ("knee2", knee2, 0.0),
        ("swing_tip", knee2, l[4]),
    ]:
        frames[name] = model.addFrame(
            pin.Frame(name + "_pt", joint, _se3(y=y), pin.FrameType.OP_FRAME)
        )
    return model, frames


@pytest.fixture(scope="module")
def states():
    return random_states(N, seed=31337)


@pytest.fixture(scope="module")
def pin_eval(params, states):
    """Pinocchio's numbers for every state, mapped back to our coordinates where natural."""
    model, frames = build_pin_model(params)
    data = model.createData()
    th, dth, _, u, _ = states
    q_all, v_all = q_of_theta(th), dth @ T_INV.T
    tau_all = (u @ R_REL) @ T  # T^T R^T u, row-wise
    out = {k: [] for k in ("M", "nle", "g", "pts", "J", "Jd", "com", "vcom", "ddq", "K", "V")}
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for q, v, tau in zip(q_all, v_all, tau_all, strict=True):
        M = pin.crba(model, data, q)
        out["M"].append(np.triu(M) + np.triu(M, 1).T)
        out["nle"].append(pin.rnea(model, data, q, v, np.zeros(5)).copy())
        out["g"].append(pin.computeGeneralizedGravity(model, data, q).copy())
        out["ddq"].append(pin.aba(model, data, q, v, tau).copy())
        pin.forwardKinematics(model, data, q, v, np.zeros(5))
        pin.updateFramePlacements(model, data)
        out["pts"].append({n: data.oMf[f].translation[:2].copy() for n, f in frames.items()})
        tip = frames["swing_tip"]
        out["J"].append(pin.computeFrameJacobian(model, data, q, tip, lwa)[:2].copy())
        pin.forwardKinematics(model, data, q, v, np.zeros(5))
        out["Jd"].append(pin.getFrameClassicalAcceleration(model, data, tip, lwa).linear[:2].copy())
        out["com"].append(pin.centerOfMass(model, data, q, v)[:2].copy())
        out["vcom"].append(data.vcom[0][:2].copy())
        out["K"].append(pin.computeKineticEnergy(model, data, q, v))
        out["V"].append(pin.computePotentialEnergy(model, data, q))
    res = {k: np.array(v) for k, v in out.items() if k != "pts"}
    res["pts"] = {n: np.array([p[n] for p in out["pts"]]) for n in frames}
    return res


def test_angle_map_standing():
    """q = 0 is standing straight, and the map is the documented one."""
    np.testing.assert_allclose(theta_of_q(np.zeros(5)) % (2 * math.pi),
                               np.array([0, 0, 0, math.pi, math.pi]), atol=1e-15)
    # pinocchio's relative angles are the negatives of ours along the stance chain
    np.testing.assert_allclose(T_INV[:3, :3], -np.array([[1, 0, 0], [-1, 1, 0], [0, -1, 1]]))


def test_mass_matrix(model, params, states, pin_eval):
    th = states[0]
    D = model.D(th, params)
    assert_close("pinocchio D (T^T D T vs crba)", T.T @ D @ T, pin_eval["M"], RTOL)


def test_bias_rnea(model, params, states, pin_eval):
    th, dth, *_ = states
    bias = model.bias(th, dth, params) @ T  # T^T (H dth + G), row-wise
    assert_close("pinocchio bias (vs rnea, qdd=0)", bias, pin_eval["nle"], RTOL)


def test_gravity(model, params, states, pin_eval):
    th = states[0]
    assert_close("pinocchio G", model.G(th, params) @ T, pin_eval["g"], RTOL)


def test_forward_dynamics_aba(model, params, states, pin_eval):
    th, dth, _, u, _ = states
    ddth = model.forward_dynamics(th, dth, u, params)
    assert_close("pinocchio forward_dynamics (vs aba)", ddth, pin_eval["ddq"] @ T.T, RTOL)


def test_points(model, params, states, pin_eval):
    th = states[0]
    pts = model.points(th, params)
    for name, expected in pin_eval["pts"].items():
        assert_close("pinocchio points", pts[name], expected, RTOL, scale=1.0)


def test_tip_jacobian(model, params, states, pin_eval):
    J = model.tip_jacobian(states[0], params)
    assert_close("pinocchio tip_jacobian", J @ T, pin_eval["J"], RTOL)


def test_tip_bias(model, params, states, pin_eval):
    th, dth, *_ = states
    assert_close("pinocchio tip_bias", model.tip_bias(th, dth, params), pin_eval["Jd"], RTOL)


def test_com(model, params, states, pin_eval):
    th, dth, *_ = states
    assert_close("pinocchio com", model.points(th, params)["com"], pin_eval["com"], RTOL,
                 scale=1.0)
    assert_close("pinocchio com_velocity", model.com_velocity(th, dth, params), pin_eval["vcom"],
                 RTOL)


def test_energy(model, params, states, pin_eval):
    th, dth, *_ = states
    k, v = model.energy(th, dth, params)
    scale = params.total_mass * params.gravity * sum(params.length[:2])
    assert_close("pinocchio kinetic energy", k[:, None], pin_eval["K"][:, None], RTOL, scale=scale)
    assert_close("pinocchio potential energy", v[:, None], pin_eval["V"][:, None], RTOL,
                 scale=scale)
