"""Types shared between the plant, the controllers and the observer."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

#: The model's named points, in the column order of the compiled ``points`` function. The
#: symbolic side (which may import only ``params``) keeps its own copy; a test checks they agree.
POINT_NAMES: tuple[str, ...] = ("ankle", "knee1", "hip", "torso_top", "knee2", "swing_tip",
                                "com")
#: Point name -> its column in a points array (2, 7).
POINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(POINT_NAMES)}


class Phase(IntEnum):
    """Support phase: single (one foot on the ground) or double support."""

    SSP = 0
    DSP = 1

    @classmethod
    def parse(cls, value: Phase | str | int) -> Phase:
        """Accept a Phase, its name ("SSP"/"DSP", any case) or its number (0/1)."""
        if isinstance(value, Phase):
            return value
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                raise ValueError(f"phase: expected 'SSP' or 'DSP', got {value!r}") from None
        if isinstance(value, int | np.integer) and int(value) in (0, 1):
            return cls(int(value))
        raise ValueError(f"phase: expected 'SSP' or 'DSP', got {value!r}")


@dataclass(frozen=True)
class Samples:
    """Sensor-rate readings inside one control interval (K samples).

    ``t`` (K,) s; ``theta``, ``dtheta`` (K, 5) as the sensors give them (noisy where a
    disturbance says so); ``u`` (K, 5) the actuator torques applied, N m; ``phase`` (K,) and
    ``steps`` (K,) the labelling in force at each sample (``steps`` grows at each touchdown,
    where the legs swap their labels).

    ``force`` (K, 5) or None: the feet's force/torque sensors, where the plant has them
    (``plant.force_sensors``): the ground's force on the base foot (Fx, Fy), on the rear
    foot in DSP (lam_x, lam_y; 0 in SSP), N, and the torque the base sole transmits at the
    ankle, tau1 (N m; the CoP is -tau1 / Fy), each under the torques ``u`` held into the
    sample.
    """

    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    u: np.ndarray
    phase: np.ndarray
    steps: np.ndarray
    force: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class Measurement:
    """What the controller sees at a control instant (never the plant's true parameters).

    ``theta``/``dtheta`` are the last sensor sample (rad, rad/s), in the labels of ``phase``
    and ``base_x`` (world x of the base foot, m); ``rear_x`` is the world x of the other
    foot when it is on the ground (DSP), else None. ``steps`` counts touchdowns so far.
    """

    t: float
    theta: np.ndarray
    dtheta: np.ndarray
    phase: Phase
    base_x: float
    rear_x: float | None
    samples: Samples
    steps: int = 0
