"""The shared backward model traced by JAX: the stage functions of DP and ECMS.

Nothing here is physics. Each function calls :mod:`psfhv_opt.powertrain` (the one
source) with the JAX namespace (:func:`psfhv_opt.backend.jax_namespace`), so that
``jax.jit`` compiles exactly the numpy reference's equations, and the design ratios
(:data:`DESIGN_FIELDS`) enter as traced numbers: one compiled program serves every
design, and ``jax.vmap`` maps it over many.

Every other parameter (vehicle, engine, CVT range, flywheel speed range) is a constant
of the compiled program (the static part, :func:`static_base`). Tabulated engine maps and
spin-loss curves (CSV) are not supported here: :func:`check_supported` says so.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.backend import jax_namespace
from psfhv_opt.params import (PSFHV, SYMBOLIC_DESIGN_PARAMETERS, design_values,
                              with_design_values)

__all__ = ["DESIGN_FIELDS", "design_vector", "static_base", "traced_params",
           "check_supported", "c3_demand", "start_speeds", "engine_on_rates", "engine_off_rates",
           "held_ratios", "held_rates"]

#: Design values that are inputs of the compiled programs (not constants): the design
#: parameters that may be symbolic (the gear ratios k1, k2, k3, k_fd, k_fw [-] and the
#: flywheel inertia [kg m^2]), in the registry's order (psfhv_opt.params).
DESIGN_FIELDS = SYMBOLIC_DESIGN_PARAMETERS

_REFERENCE = dict(zip(DESIGN_FIELDS, design_values(PSFHV(), DESIGN_FIELDS)))


def design_vector(params: PSFHV) -> np.ndarray:
    """The values of :data:`DESIGN_FIELDS` of a numeric parameter set (float64, one each)."""
    return np.array(design_values(params, DESIGN_FIELDS), dtype=float)


def static_base(params: PSFHV) -> PSFHV:
    """``params`` with the :data:`DESIGN_FIELDS` set to the paper's values: the part of a
    parameter set that a compiled program holds as constants (hashable, so that programs
    are cached per static part and not per design)."""
    return with_design_values(params, _REFERENCE)


def traced_params(base: PSFHV, design) -> PSFHV:
    """``base`` with the :data:`DESIGN_FIELDS` taken from ``design`` (a traced vector of
    values, one per field), for the model's functions under ``jax.jit``."""
    return with_design_values(base, {name: design[i] for i, name in enumerate(DESIGN_FIELDS)},
                              symbolic=True)


def check_supported(params: PSFHV) -> None:
    """Raise ValueError when ``params`` needs a part of the model that the compiled path
    does not trace (tabulated maps from CSV)."""
    if params.engine.fuel_map_csv:
        raise ValueError(f"engine.fuel_map_csv = {params.engine.fuel_map_csv!r}: the compiled "
                         "(JAX) path supports the analytic fuel model only; use the numpy path")
    if params.flywheel.spin_loss_csv:
        raise ValueError(f"flywheel.spin_loss_csv = {params.flywheel.spin_loss_csv!r}: the "
                         "compiled (JAX) path supports the analytic spin loss only; use the "
                         "numpy path")


def c3_demand(params: PSFHV, omega_wheel_rad_s, torque_wheel_nm):
    """Carrier-3 speed [rad/s] and torque [N m] from the wheel demand, through
    :func:`psfhv_opt.powertrain.final_drive_demand` (k_fd may be traced)."""
    return pt.final_drive_demand(params, omega_wheel_rad_s, torque_wheel_nm, xp=jax_namespace())


def start_speeds(params: PSFHV, omega_c3_rad_s, torque_c3_nm, n_ratio, dt_s):
    """Carrier-2 speed [rad/s] of a free flywheel started from rest, per ratio [-] over a
    step of ``dt_s`` [s] (broadcasting): :func:`psfhv_opt.powertrain.omega_c2_from_rest_rad_s`,
    nan where no start from rest is consistent. The compiled programs evaluate it in
    float64 before their loops (its root test needs float64), as the numpy DP does."""
    return pt.omega_c2_from_rest_rad_s(params, omega_c3_rad_s, torque_c3_nm, n_ratio, dt_s,
                                       xp=jax_namespace())


def engine_on_rates(params: PSFHV, omega_c3_rad_s, torque_c3_nm, soc, n_ratio,
                    omega_c2_start):
    """Engine-on candidates at SOC [-] and CVT ratio [-] (broadcasting): fuel rate [g/s],
    SOC rate [1/s] and feasibility, from :func:`psfhv_opt.powertrain.evaluate_engine_on`
    (the compiler drops the bookkeeping the rates do not need). Where the flywheel is at
    rest (SOC <= ``powertrain.SOC_REST``) a free rotor starts from rest at
    ``omega_c2_start`` [rad/s] (:func:`start_speeds`, per ratio; nan: infeasible), as in
    the numpy DP, ECMS and the replay."""
    xp = jax_namespace()
    from_rest = soc <= pt.SOC_REST
    # the start's nan test reads an input array, so every consumer sees the same mask
    consistent = omega_c2_start == omega_c2_start
    omega_c2 = xp.where(from_rest, xp.where(consistent, omega_c2_start, 0.0),
                        pt.omega_c2_rad_s_from_soc(params, soc, xp=xp))
    on = pt.evaluate_engine_on(params, omega_c3_rad_s, torque_c3_nm, 0.0, omega_c2, n_ratio,
                               xp=xp)
    feasible = xp.logical_and(on["feasible"], xp.logical_or(~from_rest, consistent))
    return on["fuel_rate_g_s"], on["soc_rate_per_s"], feasible


def engine_off_rates(params: PSFHV, omega_c3_rad_s, torque_c3_nm, soc, regen_fraction):
    """Engine-off candidates at SOC [-] with a regeneration share [-] (broadcasting): SOC
    rate [1/s], feasibility and the kinematic CVT ratio [-], from
    :func:`psfhv_opt.powertrain.evaluate_engine_off`."""
    xp = jax_namespace()
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc, xp=xp)
    off = pt.evaluate_engine_off(params, omega_c3_rad_s, torque_c3_nm, 0.0, omega_c2,
                                 regen_fraction, xp=xp)
    return off["soc_rate_per_s"], off["feasible"], off["n_ratio"]


def held_ratios(params: PSFHV, omega_c3_rad_s):
    """CVT ratios N [-] of the held candidates at a carrier-3 speed [rad/s] (a scalar, or
    an array with a trailing axis of length 1): shape (H,) or (..., H), at
    :func:`psfhv_opt.powertrain.held_engine_speeds_rad_s` through
    :func:`psfhv_opt.powertrain.held_ratio` (the design may be traced)."""
    speeds = pt.held_engine_speeds_rad_s(params)
    return pt.held_ratio(params, omega_c3_rad_s, speeds, xp=jax_namespace())


def held_rates(params: PSFHV, omega_c3_rad_s, torque_c3_nm, soc, n_ratio, dt_s):
    """Held candidates (engine on, flywheel held, entered from SOC [-] by the flywheel
    brake) at CVT ratio [-] over ``dt_s`` [s], broadcasting: fuel rate [g/s], SOC rate
    [1/s] and feasibility (the engine's and the brake's), from
    :func:`psfhv_opt.powertrain.evaluate_held`."""
    held = pt.evaluate_held(params, omega_c3_rad_s, torque_c3_nm, 0.0, n_ratio, soc, dt_s,
                            xp=jax_namespace())
    return held["fuel_rate_g_s"], held["soc_rate_per_s"], held["feasible"]
