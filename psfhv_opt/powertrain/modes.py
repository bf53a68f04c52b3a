"""The driving modes of a step, and the evaluation of decisions (any mode) at a SOC."""

from __future__ import annotations

import enum

import numpy as np

from psfhv_opt.params import PSFHV
from psfhv_opt.powertrain.candidates import free_flywheel_speed
from psfhv_opt.powertrain.demand import StepDemand, omega_c2_rad_s_from_soc
from psfhv_opt.powertrain.engine_off import evaluate_engine_off
from psfhv_opt.powertrain.engine_on import evaluate_engine_on, omega_c2_from_rest_rad_s
from psfhv_opt.powertrain.held import SOC_REST, evaluate_held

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
    ENGINE_DRIVE_HELD = 7  # engine on, flywheel held at rest by its brake (Eq. 17)
    STANDSTILL_CHARGE = 8  # engine on, car held by the wheel brakes, flywheel charging (A16)


def evaluate(
    params: PSFHV,
    demand: StepDemand,
    soc,
    engine_on,
    n_ratio,
    regen_fraction=1.0,
    flywheel_held=False,
) -> dict:
    """Evaluate decisions (engine on/off, N where on, the flywheel held) at SOC [-]; numpy
    only, broadcasting.

    Where the engine is off, ``n_ratio`` is ignored and the kinematic N is returned.
    ``flywheel_held`` (the engine runs) evaluates :func:`~psfhv_opt.powertrain.held.evaluate_held`:
    from SOC > 0 the flywheel brake stops the rotor within the step. An engine-on step
    with the flywheel free at rest (SOC <= ``SOC_REST``) is evaluated at the mean speed of
    a start from rest (:func:`~psfhv_opt.powertrain.engine_on.omega_c2_from_rest_rad_s`).
    The result has the key ``flywheel_held`` (bool).
    """
    soc = np.asarray(soc, dtype=float)
    ratio = np.asarray(n_ratio, dtype=float)
    on_mask = np.asarray(engine_on, dtype=bool)
    held = np.asarray(flywheel_held, dtype=bool)
    omega_c2 = omega_c2_rad_s_from_soc(params, soc)
    from_rest = on_mask & ~held & (soc <= SOC_REST)
    start = (
        omega_c2_from_rest_rad_s(
            params, demand.omega_c3_rad_s, demand.torque_c3_nm, ratio, demand.dt_s
        )
        if from_rest.any()
        else None
    )
    # the one dispatch of a free flywheel (at rest: started from rest, nan: infeasible)
    omega_c2_on, _ = free_flywheel_speed(params, soc, start)
    wheel = (demand.omega_c3_rad_s, demand.torque_c3_nm, demand.pwr_wheel_w)
    on = evaluate_engine_on(params, *wheel, omega_c2_on, ratio)
    off = evaluate_engine_off(params, *wheel, omega_c2, regen_fraction)
    out = {key: np.where(on_mask, on[key], off[key]) for key in on}
    if held.any():
        kept = evaluate_held(params, *wheel, ratio, soc, demand.dt_s)
        out = {key: np.where(held, kept[key], value) for key, value in out.items()}
    out["flywheel_held"] = held | np.zeros(np.shape(out["feasible"]), dtype=bool)
    return out


def classify_mode(
    speed_mps, engine_on, pwr_c3_w, pwr_fw_w, pwr_aux_w=0.0, rtol: float = 0.02, omega_c2_rad_s=None
):
    """:class:`Mode` codes from the evaluated powers (numpy).

    With the engine on, the flywheel counts as neutral while |P_fw| <= rtol * |P_c3| + 50 W;
    with ``omega_c2_rad_s`` [rad/s] given, an engine-on step with carrier 2 at rest is
    engine drive with the flywheel held. An engine-on step at standstill whose flywheel
    absorbs more than 50 W is standstill charging.
    """
    speed = np.asarray(speed_mps, dtype=float)
    on = np.asarray(engine_on, dtype=bool)
    pwr_c3 = np.asarray(pwr_c3_w, dtype=float)
    pwr_fw = np.asarray(pwr_fw_w, dtype=float)
    held = (
        on & (np.asarray(omega_c2_rad_s, dtype=float) <= 0)
        if omega_c2_rad_s is not None
        else np.zeros(np.shape(on), dtype=bool)
    )
    neutral = np.abs(pwr_fw) <= rtol * np.abs(pwr_c3) + 50.0
    return np.select(
        [
            ~on & (speed <= 0),
            ~on & (pwr_c3 >= 0),
            ~on,
            held,
            (speed <= 0) & (pwr_fw < -50.0),
            pwr_c3 < 0,
            neutral,
            pwr_fw > 0,
        ],
        [
            Mode.STANDSTILL,
            Mode.FLYWHEEL_DRIVE,
            Mode.REGEN,
            Mode.ENGINE_DRIVE_HELD,
            Mode.STANDSTILL_CHARGE,
            Mode.ENGINE_BRAKING,
            Mode.ENGINE_DRIVE,
            Mode.ASSIST,
        ],
        default=Mode.RECHARGE,
    ).astype(np.int8)
