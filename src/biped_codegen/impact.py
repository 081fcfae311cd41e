"""The touchdown impact: the paper's pinned one (eq. 5) and a rigid inelastic impact with
unilateral contact at both feet.

The floating-base model adds the base foot's position p_b (m) to theta: with q = (p_b, theta),
every point moves at p_b' + J_i theta', so the kinetic energy is q'^T D_e q' / 2 with

    D_e = [[M I, M J_com], [M J_com^T, D]]

(M the total mass, J_com the CoM Jacobian, D the pinned mass matrix; the feet are massless).
The landing tip moves at E_t q' with E_t = [I, J_tip], the base foot at E_b q' = p_b'. Before
the impact the base foot is at rest (p_b'- = 0). Impulses are the ground's on the foot,
(tangential x, normal y), N s; velocities m/s and rad/s; theta in the labels before the impact.

* **held** (case A): both feet stay, D_e (q'+ - q'-) = E_t^T L_t + E_b^T L_b with E_t q'+ = 0 and
  p_b'+ = 0. Its theta rows are eq. 5 (the compiled ``impact``), and L_b = M dv_com - L_t.
  Accepted when the old base foot's normal impulse L_b,y >= 0.
* **released** (case B): only the landing foot is held, L_b = 0: D_e (q'+ - q'-) = E_t^T L_t,
  E_t q'+ = 0; the old base foot leaves at p_b'+. Accepted when p_b'+,y >= 0.

:func:`unilateral_impact` takes A when it is accepted, else B. Two ends of B:

* *slow release*: a foot that would leave slower than ``min_release_velocity`` (the plant
  passes g h / 2: under gravity alone it is back on the ground within one sub-step h) is held
  (A, ``slow_release``): the rigid model's answer is a train of ever smaller bounces at both
  feet (a Zeno sequence) whose limit is both feet on the ground, and the small negative base
  impulse of A stands for the sum of those bounces' positive ones;
* *no answer*: when the released foot would move into the ground (p_b'+,y below
  -:data:`RELEASE_MIN_NORMAL_VELOCITY_MPS`), neither case holds (the frictionless release is
  not the answer and the sliding case is not modelled): A, marked ``feasible=False``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from biped_codegen.compiled import CompiledModel
from biped_codegen.params import param_index

#: The plant's impact models (``PlantConfig.impact``).
IMPACT_MODELS: tuple[str, ...] = ("pinned", "unilateral")
#: The released foot's normal velocity may be this far below 0 (round-off) for a slow release
#: rather than "no answer", m/s.
RELEASE_MIN_NORMAL_VELOCITY_MPS = 1e-9

_MASSES = slice(param_index("m1"), param_index("m5") + 1)


@dataclass(frozen=True)
class ImpactResult:
    """One impact. ``case``: "pinned" (eq. 5, no choice made), "held" (A) or "released" (B).

    ``dtheta_plus`` (5,) rad/s in the labels before the impact; ``landing_impulse`` and
    ``base_impulse`` (2,) N s, the ground's on the landing foot and on the old base foot (zero
    when released); ``base_velocity`` (2,) m/s, the old base foot's velocity after (zero when
    held); ``release_velocity`` (2,) m/s, what that velocity would be released (computed only
    when A was refused, else None); ``feasible``: the case's own condition holds (a slow
    release counts as feasible); ``slow_release``: held because the foot would leave slower
    than the plant resolves (see the module docstring); ``pinned_base_impulse`` (2,) N s, what
    holding the old base foot takes (case A's, in every case)."""

    case: str
    dtheta_plus: np.ndarray
    landing_impulse: np.ndarray
    base_impulse: np.ndarray
    base_velocity: np.ndarray
    release_velocity: np.ndarray | None = None
    feasible: bool = True
    slow_release: bool = False
    pinned_base_impulse: np.ndarray | None = None


def total_mass(p: np.ndarray) -> float:
    """M = m1 + ... + m5 of a parameter vector, kg."""
    return float(np.asarray(p, dtype=float)[_MASSES].sum())


def com_jacobian(model: CompiledModel, theta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """J_com = d com / d theta, (2, 5), m/rad (the CoM velocity is linear in theta')."""
    theta = np.asarray(theta, dtype=float)
    return np.asarray(model.com_velocity(np.tile(theta, (5, 1)), np.eye(5), p)).T.copy()


def floating_mass_matrix(d: np.ndarray, j_com: np.ndarray, mass: float) -> np.ndarray:
    """D_e (7, 7) of q = (p_b, theta): [[M I, M J_com], [M J_com^T, D]] (kg, kg m, kg m^2)."""
    de = np.zeros((7, 7))
    de[:2, :2] = mass * np.eye(2)
    de[:2, 2:] = mass * j_com
    de[2:, :2] = mass * j_com.T
    de[2:, 2:] = d
    return de


def released_impact(d: np.ndarray, j_com: np.ndarray, j_tip: np.ndarray, mass: float,
                    dtheta_minus: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Case B: only the landing tip held, the base foot (at rest before) free.

    Solves [[D_e, -E_t^T], [E_t, 0]] [q'+; L_t] = [D_e q'-; 0] with E_t = [I, J_tip].
    Returns (theta'+ (5,) rad/s, landing impulse L_t (2,) N s, base foot velocity p_b'+ (2,)
    m/s)."""
    de = floating_mass_matrix(d, j_com, mass)
    e_t = np.hstack((np.eye(2), j_tip))
    kkt = np.zeros((9, 9))
    kkt[:7, :7] = de
    kkt[:7, 7:] = -e_t.T
    kkt[7:, :7] = e_t
    q_minus = np.concatenate((np.zeros(2), dtheta_minus))
    sol = np.linalg.solve(kkt, np.concatenate((de @ q_minus, np.zeros(2))))
    return sol[2:7].copy(), sol[7:].copy(), sol[:2].copy()


def pinned_impact(model: CompiledModel, theta: np.ndarray, dtheta_minus: np.ndarray,
                  p: np.ndarray) -> ImpactResult:
    """Eq. 5 (the compiled ``impact``), with the impulse the pin gives the base foot,
    M dv_com - L_t (N s)."""
    dth_plus, landing = model.impact_impulse(theta, dtheta_minus, p)
    dv = model.com_velocity(theta, dth_plus, p) - model.com_velocity(theta, dtheta_minus, p)
    base = total_mass(p) * dv - landing
    return ImpactResult("pinned", dth_plus, landing, base, np.zeros(2), pinned_base_impulse=base)


def base_impulse_row(model: CompiledModel, theta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """c (2,): the old base foot's normal impulse that holding it pinned takes, per N s of the
    landing impulse, L_b,y = c . L_t (case A: L_b = (M J_com D^-1 J_tip^T - I) L_t, the row
    of y). It depends on the pose alone, not on the landing's speed."""
    theta = np.asarray(theta, dtype=float)
    j_tip = model.tip_jacobian(theta, p)
    transfer = total_mass(p) * com_jacobian(model, theta, p) @ np.linalg.solve(
        model.D(theta, p), j_tip.T)
    return (transfer - np.eye(2))[1].copy()


def hold_margin(model: CompiledModel, theta: np.ndarray, p: np.ndarray, mu: float) -> float:
    """The largest normal impulse the old base foot can get per N s of the landing's normal
    impulse, over landing impulses inside the friction cone mu: c_y + mu |c_x| with c =
    :func:`base_impulse_row`. Negative: at this pose every landing the ground can give
    needs a pull at the old foot (case A refused), so the old foot is released."""
    c = base_impulse_row(model, theta, p)
    return float(c[1] + mu * abs(c[0]))


def unilateral_impact(model: CompiledModel, theta: np.ndarray, dtheta_minus: np.ndarray,
                      p: np.ndarray, min_release_velocity: float = 0.0) -> ImpactResult:
    """The unilateral rigid impact: case A ("held") if the old base foot's normal impulse is
    >= 0, else case B ("released") if that foot then moves up at >= ``min_release_velocity``
    (m/s), else A: a slow release, or (the foot would move into the ground) infeasible. See
    the module docstring."""
    held = pinned_impact(model, theta, dtheta_minus, p)

    def hold(**kw) -> ImpactResult:
        return ImpactResult("held", held.dtheta_plus, held.landing_impulse, held.base_impulse,
                            held.base_velocity, pinned_base_impulse=held.base_impulse, **kw)

    if held.base_impulse[1] >= 0.0:
        return hold()
    dth_plus, landing, v_base = released_impact(
        model.D(theta, p), com_jacobian(model, theta, p), model.tip_jacobian(theta, p),
        total_mass(p), np.asarray(dtheta_minus, dtype=float))
    if v_base[1] >= max(min_release_velocity, 0.0):
        return ImpactResult("released", dth_plus, landing, np.zeros(2), v_base, v_base,
                            pinned_base_impulse=held.base_impulse)
    if v_base[1] >= -RELEASE_MIN_NORMAL_VELOCITY_MPS:
        return hold(release_velocity=v_base, slow_release=True)
    return hold(release_velocity=v_base, feasible=False)
