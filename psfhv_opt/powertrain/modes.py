"""The driving modes of a step, and the evaluation of decisions (any mode) at a SOC."""

from __future__ import annotations

import enum

import numpy as np

from psfhv_opt.params import PSFHV
from psfhv_opt.powertrain.demand import StepDemand, omega_c2_rad_s_from_soc
from psfhv_opt.powertrain.engine_off import evaluate_engine_off
from psfhv_opt.powertrain.engine_on import evaluate_engine_on

__all__ = ["Mode", "evaluate", "classify_mode"]


class Mode(enum.IntEnum):
    """Driving mode of one step (paper Figs. 6-7, plus braking and standstill)."""

    STANDSTILL = 0  # engine off, car at rest; the flywheel carries the auxiliaries
    FLYWHEEL_DRIVE = 1  # engine off, flywheel drives
    REGEN = 2  # engine off, braking into the flywheel
    ASSIST = 3  # engine on, flywheel also drives
    ENGINE_DRIVE = 4  # engine on, flywheel (nearly) neutral
    RECHARGE = 5  # engine on, flywheel absorbs
    ENGINE_BRAKING = 6  # engine on while the car brakes


def evaluate(params: PSFHV, demand: StepDemand, soc, engine_on, n_ratio,
             regen_fraction=1.0) -> dict:
    """Evaluate decisions (engine on/off, N where on) at SOC [-]; numpy only, broadcasting.

    Where the engine is off, ``n_ratio`` is ignored and the kinematic N is returned.
    """
    omega_c2 = omega_c2_rad_s_from_soc(params, np.asarray(soc, dtype=float))
    args = (demand.omega_c3_rad_s, demand.torque_c3_nm, demand.pwr_wheel_w, omega_c2)
    on = evaluate_engine_on(params, *args, np.asarray(n_ratio, dtype=float))
    off = evaluate_engine_off(params, *args, regen_fraction)
    mask = np.asarray(engine_on, dtype=bool)
    return {key: np.where(mask, on[key], off[key]) for key in on}


def classify_mode(speed_mps, engine_on, pwr_c3_w, pwr_fw_w, pwr_aux_w=0.0, rtol: float = 0.02):
    """:class:`Mode` codes from the evaluated powers (numpy).

    With the engine on, the flywheel counts as neutral while |P_fw| <= rtol * |P_c3| + 50 W.
    """
    speed = np.asarray(speed_mps, dtype=float)
    on = np.asarray(engine_on, dtype=bool)
    pwr_c3 = np.asarray(pwr_c3_w, dtype=float)
    pwr_fw = np.asarray(pwr_fw_w, dtype=float)
    neutral = np.abs(pwr_fw) <= rtol * np.abs(pwr_c3) + 50.0
    return np.select(
        [~on & (speed <= 0), ~on & (pwr_c3 >= 0), ~on, pwr_c3 < 0, neutral, pwr_fw > 0],
        [Mode.STANDSTILL, Mode.FLYWHEEL_DRIVE, Mode.REGEN, Mode.ENGINE_BRAKING,
         Mode.ENGINE_DRIVE, Mode.ASSIST],
        default=Mode.RECHARGE,
    ).astype(np.int8)
