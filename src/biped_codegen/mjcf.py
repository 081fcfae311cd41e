"""The MuJoCo model (MJCF text) of the five-link biped with feet, generated from ``Params``.

MuJoCo's frame: x forward, z up (the plant's y), y out of the plane. Every hinge turns about
+y, so a positive angle turns an upward vector toward +x: clockwise positive, as theta.

The tree is rooted at the hip (body :data:`ROOT`): slides ``root_x``, ``root_z`` (the hip's
world position, m) and the hinge ``root_pitch`` (the torso's absolute angle, theta3). Two
physical legs, "a" and "b", hang from the hip, each ``thigh_* -> shank_* -> foot_*`` on
hinges ``hip_*``, ``knee_*``, ``ankle_*``; at all joint angles zero the torso points up and
the legs hang straight down. Leg "a" carries links 2 (thigh) and 1 (shank) of Table 1, leg
"b" links 4 and 5: the labels at the start, with leg "a" the base. (The hybrid plant keeps
parameters with the roles; with an asymmetric parameter set the two differ after the first
touchdown. Every named parameter set is symmetric.)

Each link's inertial: Table 1's mass, its CoM on the link axis at ``d_i`` from the link's
lower end (the knee end of a thigh, the ankle end of a shank, the hip end of the torso) and
the in-plane inertia ``I_i`` about that CoM as I_yy. The out-of-plane I_xx = I_zz = I_i: they
never act (the motion is planar) and satisfy MuJoCo's triangle inequality.

Each foot is a body on the ankle hinge with mass ``foot_mass`` (CoM on the sole, midway
between heel and toe; inertia of a thin bar of the foot's length) and two contact spheres of
radius :data:`SPHERE_RADIUS` at x = -heel and x = +toe whose bottoms are level with the ankle:
the ankle lies on the sole plane. Only the spheres collide, and only with the floor.

Actuators: one motor per hinge of the legs (gear 1, unlimited), named ``m_<joint>``; the
plant maps the five joint torques u to them by role. The ankle motor acts between shank and
foot. Joint friction (a :class:`~biped_codegen.disturbances.JointFriction`) is modelled by
fixed tendons, one per role and labelling (``fric_<base leg>_<role 1..5>``, coefficients
giving phi_i (joint space) or theta_i (the absolute angles)), with MuJoCo's dry friction
(``frictionloss``, K1) and damping (K2); the plant enables the set of the current labels.
"""

from __future__ import annotations

import math

from biped_codegen.params import Params

#: The root body (at the hip; the torso).
ROOT = "torso"
#: Physical legs; "a" is the base at the start.
LEGS = ("a", "b")
#: The joints in qpos / qvel order.
JOINTS = ("root_x", "root_z", "root_pitch", "hip_a", "knee_a", "ankle_a", "hip_b", "knee_b",
          "ankle_b")
#: Contact sphere radius, m.
SPHERE_RADIUS = 0.002
#: The ankle's stops: the foot's angle to the perpendicular of the shank within +-this (rad).
ANKLE_RANGE = math.radians(60.0)
#: The ankle drive's reflected rotor inertia (kg m^2; the other joints have none). A foot of
#: 0.1 kg alone has 1e-3 kg m^2 about the ankle: a tipped foot under a few hundred N m then
#: turns at hundreds of rad/s, and its toe lands centimetres deep within one step. A 300 N m
#: geared drive reflects 0.1-1 kg m^2; 0.05 keeps a flipping foot's toe within a fraction of a
#: millimetre per step. With the foot flat it adds 0.05 to the stance shank's inertia, whose
#: D_11 about the ankle is about 30 kg m^2.
ANKLE_ARMATURE = 0.05
#: Contact softness: solref (time constant s, damping ratio) and solimp. MuJoCo lets (1 - d) of
#: a contact's unconstrained acceleration through, and a light foot under an ankle torque has
#: a huge one: with d = 0.99 a 1 g foot under 45 N m sank 0.85 mm and the link angles drifted
#: 1.7e-3 rad from the pinned plant in 0.1 s. d = 0.9999 at every depth made the flat foot
#: rock from heel to toe (one sphere at a time, the force ratio reaching mu); 0.999 rising to
#: 0.9999 at 0.5 mm does neither (3.5e-4 rad, force ratio 0.013, in that test).
SOLREF = (0.002, 1.0)
SOLIMP = (0.999, 0.9999, 0.0005, 0.5, 2.0)
#: Constraint solver settings (tightened from MuJoCo's defaults).
SOLVER = {"solver": "Newton", "iterations": 200, "tolerance": 1e-12, "ls_iterations": 50,
          "impratio": 10.0}

_Q = {name: i for i, name in enumerate(JOINTS)}


def joint_index(name: str) -> int:
    """Index of a joint in qpos / qvel (every joint has one coordinate)."""
    return _Q[name]


def role_rows(base: str, space: str) -> list[dict[str, float]]:
    """For roles 1..5 in the labels with ``base`` ("a" or "b") the base leg: the MuJoCo joint
    coefficients of phi_i (``space = "joint"``; phi_1 is the ankle relative to the foot) or of
    theta_i - const (``"generalized"``)."""
    o = "b" if base == "a" else "a"
    if space == "joint":
        return [{f"ankle_{base}": -1.0}, {f"knee_{base}": -1.0}, {f"hip_{base}": -1.0},
                {f"hip_{o}": 1.0}, {f"knee_{o}": 1.0}]
    if space == "generalized":
        return [{"root_pitch": 1.0, f"hip_{base}": 1.0, f"knee_{base}": 1.0},
                {"root_pitch": 1.0, f"hip_{base}": 1.0},
                {"root_pitch": 1.0},
                {"root_pitch": 1.0, f"hip_{o}": 1.0},
                {"root_pitch": 1.0, f"hip_{o}": 1.0, f"knee_{o}": 1.0}]
    raise ValueError(f"space must be 'joint' or 'generalized', got {space!r}")


def _f(x: float) -> str:
    return repr(float(x))


def _inertial(z: float, mass: float, inertia: float) -> str:
    i = _f(inertia)
    return (f'<inertial pos="0 0 {_f(z)}" mass="{_f(mass)}" '
            f'diaginertia="{i} {i} {i}"/>')


def mjcf_xml(params: Params, *, foot_mass: float = 0.1, mu: float = 0.8,
             timestep: float = 0.0005, friction_space: str | None = None) -> str:
    """The MJCF text. ``foot_mass`` kg per foot, ``mu`` the ground's friction coefficient,
    ``timestep`` s; ``friction_space`` ("joint", "generalized" or None) adds the friction
    tendons (disabled: zero frictionloss and damping until the plant sets them)."""
    if not (foot_mass > 0 and math.isfinite(foot_mass)):
        raise ValueError(f"foot_mass must be > 0 kg, got {foot_mass}")
    if not (mu >= 0 and math.isfinite(mu)):
        raise ValueError(f"mu must be >= 0, got {mu}")
    if not (timestep > 0 and math.isfinite(timestep)):
        raise ValueError(f"timestep must be > 0 s, got {timestep}")
    l, m, inertia, d = params.length, params.mass, params.inertia, params.com_distance
    heel, toe, r = params.heel, params.toe, SPHERE_RADIUS
    foot_len = heel + toe
    foot_i = foot_mass * (foot_len**2 + (2 * r) ** 2) / 12.0
    foot_com_x = 0.5 * (toe - heel)
    solref = " ".join(_f(v) for v in SOLREF)
    solimp = " ".join(_f(v) for v in SOLIMP)
    fr = f"{_f(mu)} 0.005 0.0001"

    def leg(name: str, thigh: int, shank: int) -> str:
        return f"""
      <body name="thigh_{name}">
        <joint name="hip_{name}"/>
        {_inertial(-(l[thigh] - d[thigh]), m[thigh], inertia[thigh])}
        <geom type="capsule" fromto="0 0 0 0 0 {_f(-l[thigh])}" size="0.02"/>
        <body name="shank_{name}" pos="0 0 {_f(-l[thigh])}">
          <joint name="knee_{name}"/>
          {_inertial(-(l[shank] - d[shank]), m[shank], inertia[shank])}
          <geom type="capsule" fromto="0 0 0 0 0 {_f(-l[shank])}" size="0.018"/>
          <body name="foot_{name}" pos="0 0 {_f(-l[shank])}">
            <joint name="ankle_{name}" limited="true"
                   range="{_f(-ANKLE_RANGE)} {_f(ANKLE_RANGE)}" solreflimit="{solref}"
                   solimplimit="{solimp}" armature="{_f(ANKLE_ARMATURE)}"/>
            <inertial pos="{_f(foot_com_x)} 0 0" mass="{_f(foot_mass)}"
                      diaginertia="{_f(foot_i)} {_f(foot_i)} {_f(foot_i)}"/>
            <geom name="heel_{name}" class="sole" pos="{_f(-heel)} 0 {_f(r)}"/>
            <geom name="toe_{name}" class="sole" pos="{_f(toe)} 0 {_f(r)}"/>
          </body>
        </body>
      </body>"""

    legs = leg("a", 1, 0) + leg("b", 3, 4)
    tendons = ""
    if friction_space is not None:
        parts = []
        for base in LEGS:
            for i, row in enumerate(role_rows(base, friction_space), start=1):
                js = "".join(f'<joint joint="{j}" coef="{_f(c)}"/>' for j, c in row.items())
                parts.append(f'    <fixed name="fric_{base}_{i}" frictionloss="0" '
                             f'damping="0">{js}</fixed>')
        tendons = "  <tendon>\n" + "\n".join(parts) + "\n  </tendon>\n"
    motors = "\n".join(f'    <motor name="m_{j}" joint="{j}" gear="1" ctrllimited="false"/>'
                       for j in JOINTS[3:])
    return f"""<mujoco model="biped_codegen five-link biped">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{_f(timestep)}" gravity="0 0 {_f(-params.gravity)}"
          integrator="implicitfast" cone="elliptic" solver="{SOLVER['solver']}"
          iterations="{SOLVER['iterations']}" tolerance="{_f(SOLVER['tolerance'])}"
          ls_iterations="{SOLVER['ls_iterations']}" impratio="{_f(SOLVER['impratio'])}"/>
  <default>
    <joint type="hinge" axis="0 1 0" damping="0" armature="0"/>
    <geom contype="0" conaffinity="0" rgba="0.6 0.6 0.7 1"/>
    <default class="sole">
      <geom type="sphere" size="{_f(r)}" contype="2" conaffinity="1" condim="3"
            friction="{fr}" solref="{solref}" solimp="{solimp}" rgba="0.8 0.3 0.2 1"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" contype="1" conaffinity="1" condim="3"
          friction="{fr}" solref="{solref}" solimp="{solimp}" rgba="0.9 0.9 0.9 1"/>
    <body name="{ROOT}">
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="root_pitch"/>
      {_inertial(d[2], m[2], inertia[2])}
      <geom type="capsule" fromto="0 0 0 0 0 {_f(l[2])}" size="0.03"/>{legs}
    </body>
  </worldbody>
{tendons}  <actuator>
{motors}
  </actuator>
</mujoco>
"""
