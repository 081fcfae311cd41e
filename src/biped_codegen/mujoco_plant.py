"""MuJoCo as a second plant: the same ``reset`` / ``step`` -> ``Measurement`` contract, log
columns, validity record and fall criteria as the hybrid :class:`~biped_codegen.plant.Plant`,
on an independent engine with unilateral Coulomb contact and real feet.

The model is :func:`biped_codegen.mjcf.mjcf_xml` of the plant's own parameters (the nominal
ones after every :class:`~biped_codegen.disturbances.ParameterMismatch`): the perturbed
parameters of case 1 are the MuJoCo model too. Elliptic friction cones with the ground's
``PlantConfig.mu``, time step ``PlantConfig.mujoco_timestep`` (0.5 ms), feet of
``PlantConfig.foot_mass`` each, the implicit-in-velocity integrator and a tightened Newton
solver (see :mod:`biped_codegen.mjcf`).

The controller's contract (what an integrator on another simulator or a real robot must
provide; this plant is one implementation of it)
----------------------------------------------------------------------------------------
Every control interval (``PlantConfig.dt``, 20 ms) the controller gets a ``Measurement`` and
returns five torques u (N m), held until the next interval, and a ``lift_off`` request.

* **Labels.** theta_1..theta_5 are absolute link angles from the upward vertical, clockwise
  positive (x forward, y up): 1 the base leg's shank (ankle -> knee), 2 its thigh (knee ->
  hip), 3 the torso (hip -> top), 4 the other thigh (hip -> knee), 5 the other shank (knee ->
  ankle). They come from the shank, thigh and torso angles only; foot pitch and ankle height
  are not in the model. The base leg is the support foot in single support (SSP) and the
  *leading* foot in double support (DSP).
* **The joint torques** u = (base ankle, base knee, base hip, other hip, other knee) act on
  phi = R theta (:data:`biped_codegen.joints.R`); the generalized force is Q = R^T u. The
  base ankle motor acts between shank and foot (positive u1 turns the shank clockwise, the
  foot counter-clockwise: the CoP moves toward the heel). The other ankle is not in the model:
  the integrator chooses it. Here it is a stiff PD that keeps the swing foot level in SSP and
  passive (zero torque) for the rear foot in DSP, as the paper's rear ankle.
* **Phase from contact forces.** A foot *carries load* when the ground's normal force on it
  exceeds its own weight by more than :data:`LOAD_TOL` (1 N; the ankle then carries it).
  - SSP -> DSP at a *touchdown*: the other foot carries load ahead of the base ankle. The legs
    swap roles there (:func:`biped_codegen.relabel.relabel`: the new base is the landed foot,
    ``steps`` grows by one, ``base_x`` is the new base ankle's x, ``rear_x`` the old one's).
    Torques held inside that interval are relabelled (:func:`~biped_codegen.relabel.
    relabel_held`: the old base ankle, now the rear one, gets none). A foot that comes down at
    or behind the base ankle starts DSP *without* a swap and without a step (a
    "rear-touchdown").
  - DSP -> SSP when the rear foot's ground force reaches zero (it left the ground), or at an
    accepted lift-off request.
  - ``lift_off`` is a request the ground may refuse: while the rear foot carries load (more
    than :data:`LIFTOFF_LOAD_TOL` above its weight) the request is refused, counted
    (``validity.liftoff_refusals``) and DSP goes on; the rear load at every request is kept
    (``validity.max_liftoff_rear_load``). An accepted request relabels nothing: the rear leg
    becomes the swing leg.
* **Sensors** at 1 kHz (``Samples``): theta, dtheta in the labels in force at each sample,
  the torques applied, the phase and ``steps``; ``Measurement`` is the last sample plus
  ``base_x`` (world x of the base ankle, m; it moves if the foot slides) and ``rear_x`` (DSP).
* **Inner loop.** ``step(u, inner=f)`` calls ``f(sample)`` at every sensor sample, and holds
  its torques until the next one (not delayed).

Disturbances act on the five joints *by role*, re-mapped at each touchdown: friction as
MuJoCo joint friction (dry ``frictionloss`` K1, exact Coulomb, not the hybrid plant's tanh
smoothing; and damping K2) on phi (joint space) or on theta (the absolute angles, the paper's
printed reading: fixed tendons), the constant torque as applied joint torque; none on the
non-base ankle. A push is a jump of theta (base ankle and both feet's pitch kept) and of
dtheta (base ankle velocity kept). Noise corrupts the measured samples only.

Validity and contact checks (``PlantConfig.contact_check``): the kinds of the hybrid plant,
read on this ground (episodes: consecutive violating steps of one kind at one foot count once).

* "lift": the base foot has no ground force (MuJoCo's ground cannot pull; the analogue of
  the hybrid plant's normal force below -1 N is a support that left the ground);
* "slip": a loaded contact point slid more than :data:`SLIP_DISTANCE_TOL` since it touched
  (the force is always inside MuJoCo's cone; sliding is what the hybrid ratio test guards);
* "cop": the base foot's demanded CoP, -tau1 / Fy (tau1 the total ankle torque: u1 plus the
  disturbance's share), outside [-heel - :data:`COP_TOL`, toe + :data:`COP_TOL`];
* "impact": never here (MuJoCo's impulses are unilateral and inside the cone);
* "penetration": a contact point more than :data:`PENETRATION_TOL` below the ground.

With ``contact_check = "strict"`` the first violation ends the run as a :class:`Fall` naming
kind and foot ("base", "rear", "swing"). ``max_foot_slip`` is the farthest a loaded contact
point slid (the creep included), ``max_penetration`` the deepest contact, and
``max_loaded_foot_pitch_deg`` the largest |pitch| of a loaded foot.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from biped_codegen import plant as _hybrid
from biped_codegen.compiled import CompiledModel, load_model
from biped_codegen.disturbances import Disturbance, combined_friction
from biped_codegen.joints import generalized_force
from biped_codegen.log import Log
from biped_codegen.mjcf import LEGS, ROOT, SPHERE_RADIUS, joint_index, mjcf_xml
from biped_codegen.params import Params
from biped_codegen.plant import Fall, Plant, PlantBase, PlantConfig, PlantState, Validity
from biped_codegen.relabel import relabel_held
from biped_codegen.types import Measurement, Phase, Samples

# Contact-check tolerances: the hybrid plant's (biped_codegen.plant), the same numbers.
LIFT_FORCE_TOL = -float(getattr(_hybrid, "LIFT_MIN_NORMAL_N", -1.0))  # N: a pull ("lift")
SLIP_RATIO_TOL = float(getattr(_hybrid, "CONE_FACTOR", 1.01))  # |t| <= this * mu * n ("slip")
COP_TOL = float(getattr(_hybrid, "COP_MARGIN_M", 1e-3))  # m outside [-heel, toe] ("cop")
PENETRATION_TOL = float(getattr(_hybrid, "PENETRATION_DEPTH_M", 1e-3))  # m ("penetration")
LIFTOFF_LOAD_TOL = float(getattr(_hybrid, "LIFTOFF_MAX_REAR_LOAD_N", 1.0))  # N: refused above
# MuJoCo only
LOAD_TOL = 1.0  # N above the foot's own weight: the foot carries load
SLIP_DISTANCE_TOL = 1e-3  # m: a loaded contact point sliding this far ("slip")
#: The feet are placed this far into the ground at reset (m), so that their contacts act from
#: the first step (at zero distance MuJoCo has none, and a light foot under an ankle torque
#: spins freely for one step).
INITIAL_DEPTH = 1e-5
KINDS: tuple[str, ...] = tuple(getattr(_hybrid, "CONTACT_KINDS",
                                       ("lift", "slip", "cop", "impact", "penetration")))
#: Swing-foot level keeping: natural frequency (rad/s) and damping ratio of the ankle PD.
SWING_FOOT_OMEGA = 150.0
SWING_FOOT_ZETA = 1.0

_X, _Z, _PSI = 0, 1, 2
_SHIFT = np.array([0.0, 0.0, 0.0, math.pi, math.pi])


def _mujoco():
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("the MuJoCo plant needs the package mujoco: pip install "
                          "'biped_codegen[mujoco]'") from exc
    return mujoco


@dataclass
class MujocoValidity(Validity):
    """:class:`~biped_codegen.plant.Validity` plus the MuJoCo ground's own figures."""

    max_penetration: float = 0.0  # m, deepest contact point below the ground
    max_loaded_foot_pitch_deg: float = 0.0  # |pitch| of a foot carrying load, deg
    min_contact_force_base: float = math.inf  # N, the base foot's ground force (>= 0)
    contact_episodes: list = field(default_factory=list)  # {"t", "t_end", "kind", "foot"}


def _role_matrix(base: int) -> np.ndarray:
    """T (5, 9) with theta = T q + shift, for base leg 0 ("a") or 1 ("b")."""
    b, o = LEGS[base], LEGS[1 - base]
    hb, kb = joint_index(f"hip_{b}"), joint_index(f"knee_{b}")
    ho, ko = joint_index(f"hip_{o}"), joint_index(f"knee_{o}")
    T = np.zeros((5, 9))
    T[:, _PSI] = 1.0
    T[0, [hb, kb]] = 1.0
    T[1, hb] = 1.0
    T[3, ho] = 1.0
    T[4, [ho, ko]] = 1.0
    return T


def _actuator_matrix(base: int) -> np.ndarray:
    """A (6, 5): motor torques (hip_a, knee_a, ankle_a, hip_b, knee_b, ankle_b) = A u."""
    b, o = base, 1 - base
    A = np.zeros((6, 5))
    A[3 * b + 2, 0] = -1.0  # ankle: phi1 = -q_ankle (the foot flat)
    A[3 * b + 1, 1] = -1.0  # knee: phi2 = theta2 - theta1 = -q_knee
    A[3 * b + 0, 2] = -1.0  # hip: phi3 = theta3 - theta2 = -q_hip
    A[3 * o + 0, 3] = 1.0  # hip: phi4 = theta4 - theta3 = pi + q_hip
    A[3 * o + 1, 4] = 1.0  # knee: phi5 = theta5 - theta4 = q_knee
    return A


class MujocoPlant(PlantBase):
    """The five-link walker with feet on MuJoCo. Same constructor and contract as
    :class:`~biped_codegen.plant.Plant`; ``params`` are the nominal parameters."""

    engine = "mujoco"

    def __init__(
        self,
        params: Params | None = None,
        disturbances: Sequence[Disturbance] = (),
        seed: int = 0,
        config: PlantConfig | None = None,
        model: CompiledModel | None = None,
    ) -> None:
        mj = _mujoco()
        self._mj = mj
        self._set_params(params, disturbances)
        true = self.true_params
        self.seed = seed
        self.config = cfg = config or PlantConfig()
        if cfg.contact_check not in ("ideal", "strict"):
            raise ValueError(f"PlantConfig.contact_check must be 'ideal' or 'strict', got "
                             f"{cfg.contact_check!r}")
        self.model = model or load_model()  # the 5-link model: kinematics for reset and log
        self.fric = combined_friction(self.disturbances)
        self.tau_ext = sum((d.joint_torque() for d in self.disturbances), np.zeros(5))
        self._fric_space = None
        if self.fric[0] > 0 or self.fric[1] > 0:
            self._fric_space = "generalized" if self.fric[3] else "joint"
        self.xml = mjcf_xml(true, foot_mass=cfg.foot_mass, mu=cfg.mu,
                            timestep=cfg.mujoco_timestep, friction_space=self._fric_space)
        self.mj_model = mj.MjModel.from_xml_string(self.xml)
        self.mj_data = mj.MjData(self.mj_model)
        ts = cfg.mujoco_timestep
        self._n_interval = int(round(cfg.dt / ts))
        self._n_sample = int(round(cfg.h * cfg.sample_every / ts))
        if (abs(self._n_interval * ts - cfg.dt) > 1e-9 * cfg.dt or self._n_sample < 1
                or self._n_interval % self._n_sample):
            raise ValueError(f"PlantConfig.mujoco_timestep = {ts} s must divide the sensor "
                             f"period {cfg.h * cfg.sample_every} s and the interval {cfg.dt} s")
        m = self.mj_model
        self._T = [_role_matrix(0), _role_matrix(1)]
        self._A = [_actuator_matrix(0), _actuator_matrix(1)]
        self._foot_body = [m.body(f"foot_{leg}").id for leg in LEGS]
        self._shank_body = [m.body(f"shank_{leg}").id for leg in LEGS]
        self._root = m.body(ROOT).id
        self._ankle_q = [joint_index(f"ankle_{leg}") for leg in LEGS]
        self._sphere = np.full(m.ngeom, -1)  # geom id -> sphere index 0..3 (foot * 2 + toe)
        for f, leg in enumerate(LEGS):
            self._sphere[m.geom(f"heel_{leg}").id] = 2 * f
            self._sphere[m.geom(f"toe_{leg}").id] = 2 * f + 1
        self._sphere_geom = np.array([m.geom(f"{k}_{leg}").id for leg in LEGS
                                      for k in ("heel", "toe")])
        self._foot_weight = cfg.foot_mass * true.gravity
        i_ankle = float(m.body_inertia[self._foot_body[0], 1] + m.dof_armature[self._ankle_q[0]]
                        + cfg.foot_mass * (0.5 * (true.toe - true.heel)) ** 2)
        self._kp = i_ankle * SWING_FOOT_OMEGA**2
        self._kd = 2.0 * SWING_FOOT_ZETA * i_ankle * SWING_FOOT_OMEGA
        self._heel, self._toe = true.heel, true.toe
        self._l3 = true.length[2]
        self._fric_ids = [np.array([m.tendon(f"fric_{leg}_{i}").id for i in range(1, 6)])
                          if self._fric_space else np.zeros(0, dtype=int) for leg in LEGS]
        self._state: PlantState | None = None

    # -- public API --------------------------------------------------------------------------
    @property
    def base_leg(self) -> str:
        """The physical leg ("a" or "b") that is the base now."""
        return LEGS[self._base]

    def foot_pitch(self) -> np.ndarray:
        """Absolute pitch of feet "a" and "b" (rad, clockwise positive; 0 flat)."""
        q = self.mj_data.qpos
        return np.array([self._foot_pitch(q, f) for f in (0, 1)])

    def reset(
        self,
        theta: Sequence[float] | np.ndarray,
        dtheta: Sequence[float] | np.ndarray,
        phase: Phase | str = Phase.DSP,
        base_x: float = 0.0,
        t: float = 0.0,
    ) -> Measurement:
        """Place the robot: the base ankle at (base_x, 0), both feet flat, leg "a" the base.
        The base ankle is at rest; dtheta sets the joints' rates."""
        mj, m, d = self._mj, self.mj_model, self.mj_data
        theta = Plant._vec("theta", theta)
        dtheta = Plant._vec("dtheta", dtheta)
        phase = Phase.parse(phase)
        pts = self.model.points_array(theta, self.p_true)
        names = self.model.POINT_NAMES
        tip = pts[:, names.index("swing_tip")]
        links_y = pts[1, [names.index(k) for k in ("knee1", "hip", "torso_top", "knee2")]]
        if links_y.min() < 0.0:
            raise ValueError(f"reset: a link point is below the ground (y = {links_y.min():.4g} m)")
        if phase is Phase.DSP:
            if abs(tip[1]) > 1e-6:
                raise ValueError(f"reset: DSP needs the rear foot on the ground, its height is "
                                 f"{tip[1]:.3g} m")
            if tip[0] >= 0.0:
                raise ValueError(f"reset: in DSP the leading foot is the base; the other foot "
                                 f"is at x = {tip[0]:+.4f} m relative to it (must be < 0)")
        elif tip[1] < -1e-9:
            raise ValueError(f"reset: the swing tip is below the ground (y = {tip[1]:.4g} m)")
        mj.mj_resetData(m, d)
        self._base = 0
        self._set_theta(theta, dtheta, np.array([float(base_x), -INITIAL_DEPTH]), np.zeros(2))
        mj.mj_forward(m, d)
        self._t = float(t)
        self._phase = phase
        self._steps = 0
        self._u_held = np.zeros(5)
        self._rng = np.random.default_rng(self.seed)
        self._log = Log()
        self.validity = MujocoValidity()
        self.fall: Fall | None = None
        self.substeps_taken = 0
        self._anchor = np.full(4, np.nan)  # x of each contact sphere where it touched, m
        self._active = {}  # (kind, foot) -> violating at the last step
        self._touched_down_this_interval = False
        self._contacts()
        self._set_friction()
        self._state = self._read_state()
        for dd in self.disturbances:
            self._log.event(t, "disturbance", disturbance=dd.describe())
        self._record(np.zeros(5))
        return self._measurement(self._make_samples([self._state], [np.zeros(5)]))

    def step(
        self,
        u: Sequence[float] | np.ndarray,
        lift_off: bool = False,
        inner: Callable[[Samples], np.ndarray] | None = None,
    ) -> Measurement:
        """Advance one control interval with the joint torques u (N m) held; ``lift_off``
        asks to lift the rear foot (DSP; the ground refuses while the foot carries load);
        ``inner`` a sensor-rate inner loop as for :meth:`Plant.step`."""
        if self._state is None:
            raise RuntimeError("MujocoPlant.reset(...) must be called first")
        if self.fall is not None:
            raise RuntimeError(f"the robot fell at t = {self.fall.t:.3f} s ({self.fall.reason}); "
                               "reset the plant")
        u = Plant._vec("u", u)
        cfg = self.config
        t0 = self._t
        for dd in self.disturbances:
            jump = dd.jump(t0, t0 + cfg.dt)
            if jump is not None:
                self._jump(*jump)
                self._log.event(t0, "push", delta_theta=list(jump[0]),
                                delta_dtheta=list(jump[1]))
        if lift_off and self._phase is Phase.DSP:
            load = self._leg_load[1 - self._base]
            v = self.validity
            v.max_liftoff_rear_load = max(v.max_liftoff_rear_load, float(load))
            if load > LIFTOFF_LOAD_TOL:
                v.liftoff_refusals += 1
                self._log.event(t0, "lift-off-refused", rear_load=float(load))
            else:
                self._phase = Phase.SSP
                self._log.event(t0, "lift-off", cause="controller", rear_load=float(load))
        self._u_held = u.copy()
        self._touched_down_this_interval = False
        states, us, readings, inner_samples = [], [], [], []
        mj, m, d = self._mj, self.mj_model, self.mj_data
        for k in range(self._n_interval):
            self._apply()
            mj.mj_step(m, d)
            self._t = t0 + (k + 1) * cfg.mujoco_timestep
            self.substeps_taken += 1
            if self._diverged():
                break
            self._contacts()
            self._events()
            self._state = self._read_state()
            if self._check():
                break
            if (k + 1) % self._n_sample == 0:
                states.append(self._state)
                us.append(self._u_held.copy())
                readings.append(self._force_reading())
                if inner is not None:
                    sample = self._make_samples([self._state], [self._u_held], readings[-1:])
                    inner_samples.append(sample)
                    self._u_held = Plant._vec("inner-loop torque", inner(sample))
        if inner is None or not inner_samples:
            samples = self._make_samples(states, us, readings) if states else None
        else:
            from biped_codegen.plant import concat_samples

            samples = concat_samples(inner_samples)
        if self.fall is None:
            self._t = t0 + cfg.dt
            self._state = replace(self._state, t=self._t)
        mj.mj_forward(m, d)  # forces and accelerations at the logged state
        self._record(self._u_held)
        return self._measurement(samples)

    # -- MuJoCo state <-> labels ---------------------------------------------------------------
    def _foot_pitch(self, q: np.ndarray, f: int) -> float:
        """Absolute pitch of foot f (0 "a", 1 "b"), rad."""
        j = 3 + 3 * f
        return float(q[_PSI] + q[j] + q[j + 1] + q[j + 2])

    def _theta(self, q: np.ndarray) -> np.ndarray:
        return self._T[self._base] @ q + _SHIFT

    def _set_theta(self, theta: np.ndarray, dtheta: np.ndarray, ankle: np.ndarray,
                   ankle_v: np.ndarray, pitch=(0.0, 0.0), pitch_v=(0.0, 0.0)) -> None:
        """Set qpos / qvel: theta, dtheta in the current labels, the base ankle at ``ankle``
        with velocity ``ankle_v`` (world x, z), the feet's pitch (base, other) and rates."""
        d = self.mj_data
        b, o = self._base, 1 - self._base
        hb, ho = 3 + 3 * b, 3 + 3 * o
        q = np.zeros(9)
        v = np.zeros(9)
        for arr, th, pit in ((q, theta, pitch), (v, dtheta, pitch_v)):
            arr[_PSI] = th[2]
            arr[hb] = th[1] - th[2]
            arr[hb + 1] = th[0] - th[1]
            arr[hb + 2] = pit[0] - th[0]
            arr[ho] = th[3] - th[2]
            arr[ho + 1] = th[4] - th[3]
            arr[ho + 2] = pit[1] - th[4]
        q[ho] -= math.pi
        q[ho + 2] += math.pi
        l1, l2 = self.true_params.length[0], self.true_params.length[1]
        if b == 1:  # leg "b" carries links 5 and 4
            l1, l2 = self.true_params.length[4], self.true_params.length[3]
        s1, c1, s2, c2 = (math.sin(theta[0]), math.cos(theta[0]), math.sin(theta[1]),
                          math.cos(theta[1]))
        q[_X] = ankle[0] + l1 * s1 + l2 * s2
        q[_Z] = ankle[1] + l1 * c1 + l2 * c2
        v[_X] = ankle_v[0] + l1 * c1 * dtheta[0] + l2 * c2 * dtheta[1]
        v[_Z] = ankle_v[1] - l1 * s1 * dtheta[0] - l2 * s2 * dtheta[1]
        d.qpos[:] = q
        d.qvel[:] = v

    def _jump(self, d_theta: np.ndarray, d_dtheta: np.ndarray) -> None:
        """A push: theta and dtheta jump; the base ankle's position and velocity and both
        feet's pitch and pitch rates stay."""
        mj, m, d = self._mj, self.mj_model, self.mj_data
        mj.mj_forward(m, d)
        q, v = d.qpos.copy(), d.qvel.copy()
        T = self._T[self._base]
        b, o = self._base, 1 - self._base
        ankle = d.xpos[self._foot_body[b], [0, 2]].copy()
        jac = np.zeros((3, m.nv))
        mj.mj_jacBody(m, d, jac, None, self._foot_body[b])
        ankle_v = (jac @ v)[[0, 2]]
        pitch = (self._foot_pitch(q, b), self._foot_pitch(q, o))
        pitch_v = (self._foot_pitch(v, b), self._foot_pitch(v, o))
        self._set_theta(T @ q + _SHIFT + d_theta, T @ v + d_dtheta, ankle, ankle_v, pitch,
                        pitch_v)
        mj.mj_forward(m, d)
        self._state = self._read_state()

    def _read_state(self) -> PlantState:
        d = self.mj_data
        T = self._T[self._base]
        x = d.xpos[self._foot_body, 0]
        rear = float(x[1 - self._base]) if self._phase is Phase.DSP else None
        return PlantState(self._t, T @ d.qpos + _SHIFT, T @ d.qvel, self._phase,
                          float(x[self._base]), rear, self._steps)

    # -- forces in, forces out -----------------------------------------------------------------
    def _set_friction(self) -> None:
        """Enable the friction tendons of the current labels (none on the non-base ankle)."""
        if self._fric_space is None:
            return
        m = self.mj_model
        k1, k2 = float(self.fric[0]), float(self.fric[1])
        for f, leg in enumerate(LEGS):
            on = f == self._base
            for i in range(1, 6):
                tid = m.tendon(f"fric_{leg}_{i}").id
                m.tendon_frictionloss[tid] = k1 if on else 0.0
                m.tendon_damping[tid] = k2 if on else 0.0

    def _apply(self) -> None:
        """Motor torques from the held u plus the constant disturbance (by role), and the
        non-base ankle's rule."""
        d = self.mj_data
        ctrl = self._A[self._base] @ (self._u_held + self.tau_ext)
        o = 1 - self._base
        if self._phase is Phase.SSP:  # keep the swing foot level
            pitch = self._foot_pitch(d.qpos, o)
            rate = self._foot_pitch(d.qvel, o)
            ctrl[3 * o + 2] = -self._kp * pitch - self._kd * rate
        d.ctrl[:] = ctrl

    def _contacts(self) -> None:
        """Per foot: ground force (Fx, Fz) world, N; contact spheres' depth; slip anchors.
        (Scalar Python: a few contacts, called at every MuJoCo step.)"""
        d = self.mj_data
        n = d.ncon
        fx, fz = [0.0, 0.0], [0.0, 0.0]
        touching = [False] * 4
        if n:
            con = d.contact
            g1, g2, adr = con.geom1, con.geom2, con.efc_address
            frame = con.frame
            ef = d.efc_force
            sphere = self._sphere
            for k in range(n):
                s2 = sphere[g2[k]]
                s, sign = (s2, 1.0) if s2 >= 0 else (sphere[g1[k]], -1.0)
                a = adr[k]
                fn = ef[a]
                if s < 0 or fn <= 0.0:
                    continue
                f1, f2 = ef[a + 1], ef[a + 2]
                fr = frame[k]
                touching[s] = True
                foot = s // 2
                fx[foot] += sign * (fn * fr[0] + f1 * fr[3] + f2 * fr[6])
                fz[foot] += sign * (fn * fr[2] + f1 * fr[5] + f2 * fr[8])
        self._force = np.array([[fx[0], fz[0]], [fx[1], fz[1]]])
        self._touching = touching = np.array(touching)
        self._leg_load = self._force[:, 1] - self._foot_weight
        pos = d.geom_xpos[self._sphere_geom]
        self._depth = np.maximum(SPHERE_RADIUS - pos[:, 2], 0.0)
        xs = pos[:, 0]
        anchor = self._anchor
        new = touching & np.isnan(anchor)
        anchor[new] = xs[new]
        anchor[~touching] = np.nan
        self._slip = np.where(touching, np.abs(xs - anchor), 0.0)

    def _events(self) -> None:
        """The phase machine on the contact forces."""
        b, o = self._base, 1 - self._base
        x = self.mj_data.xpos[self._foot_body, 0]
        if self._phase is Phase.SSP:
            if self._leg_load[o] > LOAD_TOL:
                if x[o] > x[b]:
                    step_length = float(x[o] - x[b])
                    self._u_held = relabel_held(self._u_held)
                    self._base = o
                    self._steps += 1
                    self._phase = Phase.DSP
                    self._touched_down_this_interval = True
                    self._set_friction()
                    self._log.event(self._t, "touchdown", step=self._steps,
                                    step_length=step_length, base_x=float(x[o]),
                                    load=float(self._force[o, 1]))
                else:
                    self._phase = Phase.DSP
                    self._touched_down_this_interval = True
                    self._log.event(self._t, "rear-touchdown", offset=float(x[o] - x[b]),
                                    load=float(self._force[o, 1]))
        elif self._force[o, 1] <= 0.0:
            self._phase = Phase.SSP
            self._log.event(self._t, "lift-off", cause="rear reaction reached zero")

    def _diverged(self) -> bool:
        d = self.mj_data
        bad = d.warning[self._mj.mjtWarning.mjWARN_BADQACC].number > 0
        if not bad and math.isfinite(float(d.qpos.sum()) + float(d.qvel.sum())):
            return False
        last = self._state
        self.fall = Fall(last.t, "diverged", last_finite_state=last)
        self._log.event(last.t, "fall", reason="diverged", non_finite_at=self._t)
        self._t = last.t
        return True

    # -- validity --------------------------------------------------------------------------------
    def _violation(self, kind: str, foot: str, now: bool) -> bool:
        """Track an episode of one kind at one foot; True when a new one starts."""
        key = (kind, foot)
        ep = self._active.get(key)
        if not now:
            self._active.pop(key, None)
            return False
        if ep is not None:
            ep["t_end"] = self._t
            return False
        v = self.validity
        v.contact_violations[kind] = v.contact_violations.get(kind, 0) + 1
        ep = {"t": self._t, "t_end": self._t, "kind": kind, "foot": foot}
        v.contact_episodes.append(ep)
        self._active[key] = ep
        if v.first_contact_violation is None:
            v.first_contact_violation = {"t": self._t, "kind": kind, "foot": foot}
        return True

    def _ankle_friction(self) -> float:
        """The base ankle's share of the joint friction now (N m, on phi1): the role-1
        tendon's force (joint space), or the sum of the five (absolute angles: (R^-T Q)_1)."""
        if self._fric_space is None:
            return 0.0
        d, mj = self.mj_data, self._mj
        ids = self._fric_ids[self._base]
        f = -self.mj_model.tendon_damping[ids] * d.ten_velocity[ids]
        n = d.nefc
        if n:
            typ = d.efc_type[:n]
            rows = np.nonzero(typ == mj.mjtConstraint.mjCNSTR_FRICTION_TENDON)[0]
            for r in rows:
                hit = np.nonzero(ids == d.efc_id[r])[0]
                if hit.size:
                    f[hit[0]] += d.efc_force[r]
        # tendon i measures phi_i (or theta_i); phi1 = -q_ankle: the ankle's share is f1 (or
        # sum f: a generalized force Q on theta is the joint torque R^-T Q, whose first is sum Q)
        return float(f.sum()) if self._fric_space == "generalized" else float(f[0])

    def _ankle_torque(self, u1: float) -> float:
        """tau1, the ankle torque the base sole transmits under the ankle motor's u1 (N m):
        u1 plus the constant torque's and the friction's ankle shares."""
        return u1 + self.tau_ext[0] + self._ankle_friction()

    def _check(self) -> bool:
        """Update the validity record at a MuJoCo step; True when the run ends (a fall)."""
        cfg, v, d = self.config, self.validity, self.mj_data
        b, o = self._base, 1 - self._base
        dsp = self._phase is Phase.DSP
        f = self._force
        loaded = self._leg_load > LOAD_TOL
        role = {b: "base", o: "rear" if dsp else "swing"}
        fy = float(f[b, 1])
        v.min_contact_force_base = min(v.min_contact_force_base, fy)
        fy_all = min(fy, float(f[o, 1])) if dsp else fy
        if self._touched_down_this_interval:
            v.min_vertical_reaction_touchdown = min(v.min_vertical_reaction_touchdown, fy_all)
        else:
            v.min_vertical_reaction = min(v.min_vertical_reaction, fy_all)
        for ft in (b, o) if dsp else (b,):
            if f[ft, 1] > 0:
                r = abs(f[ft, 0]) / f[ft, 1]
                v.max_friction_ratio = max(v.max_friction_ratio, r)
                v.friction_flags += int(r > cfg.mu)
        tau1 = self._ankle_torque(self._u_held[0])
        cop = -tau1 / fy if fy > 0 else math.nan
        exc = max(-self._heel - cop, cop - self._toe, 0.0) if fy > 0 else 0.0
        v.max_cop_excursion = max(v.max_cop_excursion, exc)
        v.max_penetration = max(v.max_penetration, float(self._depth.max()))
        q = d.qpos
        for ft in (0, 1):
            if loaded[ft]:
                slip = float(self._slip[2 * ft: 2 * ft + 2].max())
                v.max_foot_slip = max(v.max_foot_slip, slip)
                pitch = abs(math.degrees(self._foot_pitch(q, ft)))
                v.max_loaded_foot_pitch_deg = max(v.max_loaded_foot_pitch_deg, pitch)
        hip_z = float(q[_Z])
        links_z = (float(d.xpos[self._shank_body[b], 2]), hip_z,
                   hip_z + self._l3 * math.cos(q[_PSI]), float(d.xpos[self._shank_body[o], 2]))
        low = min(links_z)
        v.min_link_height = min(v.min_link_height, low)
        if not dsp:
            tip_z = float(d.xpos[self._foot_body[o], 2])
            v.min_swing_tip_height = min(v.min_swing_tip_height, tip_z)
            v.scuff_samples += int(tip_z < -1e-9)
        new = []
        if self._violation("lift", "base", fy <= 0.0):
            new.append(("lift", "base"))
        for ft in (0, 1):
            s_now = bool(loaded[ft] and self._slip[2 * ft: 2 * ft + 2].max() > SLIP_DISTANCE_TOL)
            if self._violation("slip", role[ft], s_now):
                new.append(("slip", role[ft]))
            p_now = bool(self._depth[2 * ft: 2 * ft + 2].max() > PENETRATION_TOL)
            if self._violation("penetration", role[ft], p_now):
                new.append(("penetration", role[ft]))
        cop_bad = exc > COP_TOL if fy > 0 else tau1 != 0.0
        if self._violation("cop", "base", bool(cop_bad)):
            new.append(("cop", "base"))
        if new and cfg.contact_check == "strict":
            kind, foot = min(new, key=lambda kf: KINDS.index(kf[0]))
            what = {"lift": f"ground force {fy:.4g} N",
                    "slip": f"slid {1e3 * float(self._slip.max()):.3g} mm",
                    "cop": f"CoP {cop:+.4g} m at Fy = {fy:.4g} N, sole [{-self._heel:g}, "
                           f"{self._toe:g}] m",
                    "penetration": f"{1e3 * float(self._depth.max()):.3g} mm deep"}[kind]
            return self._fell(f"contact {kind} at the {foot} foot ({what})", contact_kind=kind,
                              foot=foot)
        if not cfg.falls:
            return False
        reason = None
        if hip_z < cfg.fall_hip_height:
            reason = f"hip below {cfg.fall_hip_height} m"
        elif abs(q[_PSI]) > math.radians(cfg.fall_torso_deg):
            reason = f"torso tilted past {cfg.fall_torso_deg} deg"
        elif low < 0.0:
            reason = "a link point touched the ground"
        elif not dsp and d.xpos[self._foot_body[o], 2] < -cfg.fall_scuff_depth:
            reason = f"swing foot more than {cfg.fall_scuff_depth} m below the ground"
        return reason is not None and self._fell(reason)

    def _fell(self, reason: str, **detail) -> bool:
        self.fall = Fall(self._t, reason)
        self._log.event(self._t, "fall", reason=reason, **detail)
        return True

    def _points(self) -> np.ndarray:
        """World (x, z) of base ankle, base knee, hip, torso top, other knee, other ankle,
        CoM: (2, 7), the columns of ``POINT_NAMES``."""
        d = self.mj_data
        b, o = self._base, 1 - self._base
        q = d.qpos
        l3 = self.true_params.length[2]
        hip = np.array([q[_X], q[_Z]])
        top = hip + l3 * np.array([math.sin(q[_PSI]), math.cos(q[_PSI])])
        xz = [0, 2]
        return np.column_stack([d.xpos[self._foot_body[b], xz], d.xpos[self._shank_body[b], xz],
                                hip, top, d.xpos[self._shank_body[o], xz],
                                d.xpos[self._foot_body[o], xz], d.subtree_com[self._root, xz]])

    # -- outputs ---------------------------------------------------------------------------------
    def _make_samples(self, states: list[PlantState], us: list[np.ndarray],
                      readings: list[np.ndarray] | None = None) -> Samples:
        """Samples of ``states``; with ``plant.force_sensors`` the feet's readings taken
        with them (``readings``; None: read now, for a sample of the current state)."""
        th = np.array([s.theta for s in states]).reshape(-1, 5)
        dth = np.array([s.dtheta for s in states]).reshape(-1, 5)
        for dd in self.disturbances:
            th, dth = dd.corrupt(th, dth, self._rng)
        force = None
        if self.config.force_sensors:
            force = np.array(readings if readings is not None
                             else [self._force_reading()] * len(states)).reshape(-1, 5)
        return Samples(t=np.array([s.t for s in states]), theta=th, dtheta=dth,
                       u=np.array(us).reshape(-1, 5),
                       phase=np.array([int(s.phase) for s in states], dtype=int),
                       steps=np.array([s.steps for s in states], dtype=int), force=force)

    def _force_reading(self) -> np.ndarray:
        """The feet's sensors now (Samples.force): the ground's (Fx, Fy) on the base foot and
        on the rear foot in DSP (0 in SSP), N, from the contact forces of the last MuJoCo
        step, and the ankle torque tau1 the base sole transmits (u1 plus the constant
        torque's and the friction's ankle shares), N m."""
        b, o = self._base, 1 - self._base
        rear = self._force[o] if self._phase is Phase.DSP else np.zeros(2)
        tau1 = self._ankle_torque(self._u_held[0])
        return np.concatenate((self._force[b], rear, [tau1]))

    def _measurement(self, samples: Samples | None) -> Measurement:
        s = self._state
        if samples is None or not (len(samples) and samples.t[-1] == s.t
                                   and samples.steps[-1] == s.steps):
            samples = self._make_samples([s], [self._u_held])
        return Measurement(s.t, samples.theta[-1].copy(), samples.dtheta[-1].copy(), s.phase,
                           s.base_x, s.rear_x, samples, s.steps)

    def _record(self, u: np.ndarray) -> None:
        """A log row at the current state (after mj_forward), the hybrid plant's columns."""
        mj, m, d = self._mj, self.mj_model, self.mj_data
        s = self._state
        mj.mj_subtreeVel(m, d)
        self._contacts()
        b, o = self._base, 1 - self._base
        dsp = self._phase is Phase.DSP
        base_f = self._force[b].copy()
        lam = self._force[o].copy() if dsp else np.zeros(2)
        pts = self._points()
        acc = self._T[self._base] @ d.qacc
        fy = base_f[1]
        u1 = self._ankle_torque(u[0])
        cm = self.model
        j = cm.tip_jacobian(s.theta, self.p_true)
        dist = (cm.D(s.theta, self.p_nom) @ acc + cm.bias(s.theta, s.dtheta, self.p_nom)
                - generalized_force(u) - j.T @ lam)
        self._log.append(
            t=s.t, phase=int(s.phase), steps=s.steps, theta=s.theta.copy(),
            dtheta=s.dtheta.copy(), u=u.copy(), base_x=s.base_x,
            rear_x=math.nan if s.rear_x is None else s.rear_x,
            com=pts[:, 6].copy(), dcom=d.subtree_linvel[self._root, [0, 2]].copy(),
            hip=pts[:, 2].copy(), swing_tip=pts[:, 5].copy(),
            reaction=np.concatenate((base_f, lam)), disturbance=dist,
            cop=-u1 / fy if fy > 0 else math.nan,
        )


def make_plant(
    params: Params | None = None,
    disturbances: Sequence[Disturbance] = (),
    seed: int = 0,
    config: PlantConfig | None = None,
    model: CompiledModel | None = None,
) -> Plant | MujocoPlant:
    """The plant ``config.engine`` names: "hybrid" (:class:`~biped_codegen.plant.Plant`) or
    "mujoco" (:class:`MujocoPlant`)."""
    config = config or PlantConfig()
    if config.engine == "hybrid":
        return Plant(params, disturbances, seed=seed, config=config, model=model)
    if config.engine == "mujoco":
        return MujocoPlant(params, disturbances, seed=seed, config=config, model=model)
    raise ValueError(f"PlantConfig.engine must be 'hybrid' or 'mujoco', got {config.engine!r}")
