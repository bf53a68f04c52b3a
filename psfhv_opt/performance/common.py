"""What the performance analyses share: the tyre adhesion limit and the input checks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfhv_opt.params import GRAVITY_M_S2, PSFHV

__all__ = ["Traction", "MPS_PER_KMH", "check_soc", "check_speed"]

MPS_PER_KMH = 1.0 / 3.6


@dataclass(frozen=True)
class Traction:
    """Tyre adhesion limit of the driven axle (assumption P1, docs/assumptions.md).

    The paper gives none; without it the flywheel drive near N_fn multiplies torque
    without bound. F_wheel <= adhesion_coefficient * driven_axle_load_fraction * M g cos(theta).
    """

    adhesion_coefficient: float = 0.9  # dry asphalt
    driven_axle_load_fraction: float = 0.6  # front-drive midsize sedan, static

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("adhesion_coefficient", 0.05, 2.0),
            ("driven_axle_load_fraction", 0.05, 1.0),
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"traction.{name} = {value!r}: allowed range is [{lo}, {hi}]")

    def force_max_n(self, params: PSFHV, grade_rad: float = 0.0) -> float:
        """Largest wheel force the tyres transmit [N] (static axle load, no weight transfer)."""
        return (
            self.adhesion_coefficient
            * self.driven_axle_load_fraction
            * params.vehicle.mass_kg
            * GRAVITY_M_S2
            * math.cos(grade_rad)
        )


def check_soc(name: str, soc) -> np.ndarray:
    """``soc`` [-] as an array, or a ValueError naming ``name`` unless every value is in [0, 1]."""
    soc = np.asarray(soc, dtype=float)
    if soc.size == 0 or not np.all(np.isfinite(soc)) or np.any(soc < 0) or np.any(soc > 1):
        raise ValueError(f"{name} = {soc.tolist()!r}: SOC must lie in [0, 1]")
    return soc


def check_speed(name: str, speed, lo: float = 0.0) -> np.ndarray:
    """``speed`` [m/s] as an array, or a ValueError naming ``name`` unless in [lo, 150]."""
    speed = np.asarray(speed, dtype=float)
    if (
        speed.size == 0
        or not np.all(np.isfinite(speed))
        or np.any(speed < lo)
        or np.any(speed > 150)
    ):
        raise ValueError(f"{name} = {speed.tolist()!r}: allowed range is ({lo}, 150] m/s")
    return speed
