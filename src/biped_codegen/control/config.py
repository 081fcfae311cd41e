"""Controller settings: the paper's values, and every departure from it as a named option.

Where the paper is silent or, read literally, does not walk (see README, "nominal-literal"),
the choice is here, documented, and switchable. ``ControllerConfig.literal()`` gives the
paper-literal reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from biped_codegen.params import Limits, default_limits

SOLVERS = ("gauss-newton", "ipopt", "sqpmethod")


@dataclass(frozen=True)
class ControllerConfig:
    """NMPC settings (SI units, radians)."""

    # -- the paper (section 5) -----------------------------------------------------------
    horizon: int = 3  # N_C = N_P for all three NMPCs
    dt: float = 0.02  # s
    foot_length: float = 0.2  # FL, m
    sigma: float = 0.02  # eq. 12, m
    speed: float = 0.3  # desired CoM speed, m/s
    distance: float = 1.2  # x_CoM^d, measured from the initial CoM, m
    beta_min: float = 4.0  # eq. 17
    beta_max: float = 6.0
    delta: float = 1.5  # eq. 18
    eta: float = 1.0  # eq. 19 (paper: unstated)
    epsilon: float = 0.01  # eq. 19 (paper: unstated), m
    step_length_memory: int = 1  # L of eq. 18 is the mean of this many last steps (1: the
    # paper's previous step; 2 damps a short-long alternation that L = last step feeds)
    first_step_length: float = 0.1  # L of eq. 18 before any step: the initial feet distance, m
    limits: Limits = field(default_factory=default_limits)
    hip_band: tuple[float, float] | None = (0.69, 0.72)  # the hip-height band eq. 9 keeps, m
    # (None: Table 2's h_hip, 0.68-0.72); its upper part bends the knees less: case 1's heavy
    # robot needs ~290 N m at the stance knee at 0.68 m
    # -- weights (the paper gives none) ----------------------------------------------------
    w_stance_energy: float = 1e-4  # w1^St, per (N m)^2
    w_stance_speed: float = 500.0  # w2^St, per (m/s)^2
    w_swing_energy: float = 1e-4  # w1^Sw
    w_torso_energy: float = 1e-4  # weight of eq. 21
    w_torso_angle: float = 1200.0  # departure: + this * theta3^2 in the torso NMPC, per
    # rad^2 (0: the paper, whose torso NMPC only keeps the band of eq. 22: the torso drifts
    # to the band's edges and is braked there by the penalty, in bursts of up to 300 N m
    # that the noisy torso sensor of case 3 sets off)
    w_torso_rate: float = 150.0  # + this * dtheta3^2, per (rad/s)^2 (0: the paper)
    w_torque_rate: float = 3e-4  # on (u_k - u_{k-1})^2 of each NMPC's own torques, from the
    # torques applied last, per (N m)^2 (0: the paper)
    # -- support band of eqs. 11 / 24 (Fig. 2 is missing) -----------------------------------
    # SSP: [x_b + ssp_back, x_b + FL - margin]; DSP: [x_rear + dsp_back, x_front + FL - margin]
    # (feet extend from the ankle forward by FL).
    ssp_back: float = 0.0
    dsp_back: float = 0.0
    front_margin: float = 0.0
    # -- soft constraints: penalty rho * (violation / scale)^2 -----------------------------
    rho: float = 1e3
    scale_angle: float = math.radians(1.0)  # joint ranges, rad
    scale_torso: float = math.radians(0.1)  # torso band, rad
    scale_height: float = 1e-3  # hip and swing-tip heights, m
    scale_com: float = 1e-2  # support band, m
    scale_speed: float = 0.2  # speed constraints, m/s (at 0.01 the swing foot, moving fast,
    # could not descend without leaving eq. 17's band: steps of 0.5 m with a heavier robot)
    # -- smoothing of the paper's switches (so SQP converges) -----------------------------
    gate_width: float = 0.005  # sigmoid / tanh width for x_e - x_b switches, m
    # -- departures from the literal paper (named, see README) ------------------------------
    liftoff_rule: str = "com-past-ankle"  # or "reaction" (paper: rear reaction reaches zero)
    liftoff_margin: float = 0.0  # CoM this far past the stance ankle, m
    lift_reward: float = 400.0  # -lift_reward * (2 alpha - 1) * y_e while the swing foot is
    # behind and alpha > 1/2 (walking on; 0: paper)
    set_down_weight: float = 100.0  # + this * min(1 - 2 alpha, 1) * y_e while the swing foot is
    # behind and alpha < 1/2 (stopping: put the rear foot down; 0: paper)
    past_step_weight: float = 300.0  # + this * y_e once the swing foot is past L (eq. 18's
    # previous step length): lands near L unless the CoM trigger of eq. 19 fires first (0: paper)
    past_step_fraction: float = 0.85  # ... the weight starts at this fraction of L (the foot
    # overshoots while it descends; at 1.0 the steps grew without bound)
    capture_point_landing: bool = True  # the past-step weight starts no earlier than the
    # capture point x_com + xdot_com / omega, omega = sqrt(g / y_com) (a balance-based minimum)
    eq18_past_step: str = "paper"  # eq. 18 bounds the swing foot's vertical speed ahead of
    # the stance foot, dy_e <= -delta xdot sin(pi x_e / L) sin(pi y_e / h_m): a minimum descent
    # within L; past L the bound turns positive and lets the foot rise. "paper" keeps that;
    # "hold" clips x_e at L (past L the foot may not rise); "descend" mirrors the bound past L
    # (a minimum descent there too)
    swing_speed_cap: float = 0.4  # departure: eqs. 17-18 scale the swing foot's speeds with
    # the CoM speed; above this (m/s, 4/3 of the desired speed) they use this instead, so a
    # push that doubles the CoM speed does not drag the swing foot forward faster than it can
    # lift (inf: the paper)
    capture_overshoot_weight: float = 0.0  # + this * y_e once the swing foot is past the
    # capture point + capture_overshoot_margin (an upper bound on the step, for pushes; 0: off)
    capture_overshoot_margin: float = 0.05  # m
    landing_depth: float = 0.01  # ahead of the stance foot, plan the tip down to -this (m):
    # the prediction knows no ground, so with y_e >= 0 it plans to hover (0: paper)
    land_when_stopping: bool = True  # the landing depth also behind the stance foot once
    # alpha < 1/2 (stopping), so the rear foot is put down instead of hovering (False: ahead
    # only)
    min_normal_force: float = 50.0  # soft lower bound on the base foot's vertical reaction in
    # the stance NMPC (N); the paper has none and, without it, the ankle pulls the foot down
    scale_force: float = 10.0  # N
    observer_loop: str = "sample"  # the NDO runs on each interval's samples at the control
    # instant ("control"), or in a 1 kHz inner loop that also cancels the change of the estimate
    # since the plan in the applied torque (Fig. 3's cancellation, "sample")
    estimate_filter_s: float = 0.15  # time constant of a first-order filter on the estimate
    # the NMPCs plan with, s (0: the estimate as it is, the paper); with observer_loop =
    # "sample" the inner loop still cancels the unfiltered estimate's change since the plan
    estimate_filter_joints: tuple = (0, 1, 2, 3, 4)  # the joints (0-based) it filters
    measurement_filter: tuple[float, float] | None = None  # (tau_angle, tau_rate), s: the
    # controller and the observer see filtered angles / rates (control/filter.py); None: off
    measurement_filter_joints: tuple = (2,)  # the joints (0-based) filtered: the torso, whose
    # sensor case 3 makes noisy
    energy_of: str = "nominal"  # torque energy of the nominal-equivalent torques u + tau_hat
    # ("nominal") or of the applied ones ("applied"); equal without an observer
    # -- solver ------------------------------------------------------------------------------
    solver: str = "gauss-newton"  # or "ipopt", "sqpmethod" (CasADi nlpsol with slacks)
    max_iter: int = 12
    tol: float = 1e-3  # step size (N m) at which Gauss-Newton stops
    architecture: str = "series"  # or "monolithic"
    compile_nlp: bool = True  # Gauss-Newton evaluates its functions as compiled C (cached)
    solver_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"solver: expected one of {SOLVERS}, got {self.solver!r}")
        if self.liftoff_rule not in ("com-past-ankle", "reaction"):
            raise ValueError(
                f"liftoff_rule: expected 'com-past-ankle' or 'reaction', got {self.liftoff_rule!r}"
            )
        if self.architecture not in ("series", "monolithic"):
            raise ValueError(
                f"architecture: expected 'series' or 'monolithic', got {self.architecture!r}"
            )
        if self.observer_loop not in ("control", "sample"):
            raise ValueError(
                f"observer_loop: expected 'control' or 'sample', got {self.observer_loop!r}"
            )
        if self.energy_of not in ("nominal", "applied"):
            raise ValueError(f"energy_of: expected 'nominal' or 'applied', got {self.energy_of!r}")
        for name in ("w_torque_rate", "estimate_filter_s", "set_down_weight", "w_torso_angle",
                     "w_torso_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        if self.hip_band is not None:
            lo, hi = (float(x) for x in self.hip_band)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                raise ValueError(f"hip_band: expected (low, high) with 0 < low < high (m), got "
                                 f"{self.hip_band!r}")
            object.__setattr__(self, "hip_band", (lo, hi))
        if not set(self.estimate_filter_joints) <= set(range(5)):
            raise ValueError(f"estimate_filter_joints: 0-based joint indices 0..4, got "
                             f"{self.estimate_filter_joints!r}")
        object.__setattr__(self, "estimate_filter_joints",
                           tuple(int(j) for j in self.estimate_filter_joints))
        if self.measurement_filter is not None:
            ta, tr = (float(x) for x in self.measurement_filter)
            if not (math.isfinite(ta) and math.isfinite(tr) and ta > 0 and tr > 0):
                raise ValueError(f"measurement_filter: expected (tau_angle, tau_rate) > 0 (s), "
                                 f"got {self.measurement_filter!r}")
            object.__setattr__(self, "measurement_filter", (ta, tr))
        object.__setattr__(self, "measurement_filter_joints",
                           tuple(int(j) for j in self.measurement_filter_joints))
        m = self.step_length_memory
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            raise ValueError(f"step_length_memory: must be an integer >= 1, got {m!r}")
        if self.eq18_past_step not in ("paper", "hold", "descend"):
            raise ValueError(f"eq18_past_step: expected 'paper', 'hold' or 'descend', got "
                             f"{self.eq18_past_step!r}")
        cap = self.swing_speed_cap  # inf allowed (off); NaN, <= 0 and non-numbers are not
        if isinstance(cap, bool) or not isinstance(cap, int | float) or not cap > 0:
            raise ValueError(f"swing_speed_cap: must be a number > 0 (m/s; inf: off), got "
                             f"{cap!r}")
        if self.horizon < 1:
            raise ValueError(f"horizon: must be >= 1, got {self.horizon}")

    @classmethod
    def literal(cls, **overrides) -> ControllerConfig:
        """The paper read literally: lift-off by the rear reaction, no swing-height reward or
        stopping rule, Table 2's hip band, no torque-rate term, torso regulation or swing
        speed cap, the estimate unfiltered."""
        return replace(
            cls(), liftoff_rule="reaction", lift_reward=0.0, set_down_weight=0.0,
            landing_depth=0.0, past_step_weight=0.0, min_normal_force=-math.inf,
            hip_band=None, w_torque_rate=0.0, estimate_filter_s=0.0, w_torso_angle=0.0,
            w_torso_rate=0.0, swing_speed_cap=math.inf, **overrides
        )
