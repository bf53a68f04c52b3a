"""The shared backward model traced by JAX: the candidate set of DP and ECMS.

Nothing here is physics. The compiled programs evaluate the one candidate set of
:mod:`psfhv_opt.powertrain` (:func:`candidate_set`) with the JAX namespace (:data:`XP`),
so that ``jax.jit`` compiles exactly the numpy reference's equations, and the design
ratios (:data:`DESIGN_FIELDS`) enter as traced numbers (:func:`traced_params`): one
compiled program serves every design, and ``jax.vmap`` maps it over many.

Every other parameter (vehicle, engine, CVT range, flywheel speed range) is a constant
of the compiled program (the static part, :func:`static_base`). Tabulated engine maps and
spin-loss curves (CSV) are not supported here: :func:`check_supported` says so.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.backend import jax_namespace
from psfhv_opt.params import PSFHV, SYMBOLIC_DESIGN_PARAMETERS, design_values, with_design_values

__all__ = [
    "XP",
    "DESIGN_FIELDS",
    "design_vector",
    "static_base",
    "traced_params",
    "check_supported",
    "c3_demand",
    "candidate_set",
]

#: Design values that are inputs of the compiled programs (not constants): the design
#: parameters that may be symbolic (the gear ratios k1, k2, k3, k_fd, k_fw [-] and the
#: flywheel inertia [kg m^2]), in the registry's order (psfhv_opt.params).
DESIGN_FIELDS = SYMBOLIC_DESIGN_PARAMETERS

_REFERENCE = dict(zip(DESIGN_FIELDS, design_values(PSFHV(), DESIGN_FIELDS)))
#: The namespace the compiled programs trace the model and the kernels with.
XP = jax_namespace()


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
    return with_design_values(
        base, {name: design[i] for i, name in enumerate(DESIGN_FIELDS)}, symbolic=True
    )


def check_supported(params: PSFHV) -> None:
    """Raise ValueError when ``params`` needs a part of the model that the compiled path
    does not trace (tabulated maps from CSV)."""
    if params.engine.fuel_map_csv:
        raise ValueError(
            f"engine.fuel_map_csv = {params.engine.fuel_map_csv!r}: the compiled "
            "(JAX) path supports the analytic fuel model only; use the numpy path"
        )
    if params.flywheel.spin_loss_csv:
        raise ValueError(
            f"flywheel.spin_loss_csv = {params.flywheel.spin_loss_csv!r}: the "
            "compiled (JAX) path supports the analytic spin loss only; use the "
            "numpy path"
        )


def c3_demand(params: PSFHV, omega_wheel_rad_s, torque_wheel_nm):
    """Carrier-3 speed [rad/s] and torque [N m] from the wheel demand, through
    :func:`psfhv_opt.powertrain.final_drive_demand` (k_fd may be traced)."""
    return pt.final_drive_demand(params, omega_wheel_rad_s, torque_wheel_nm, xp=XP)


def candidate_set(params: PSFHV, ratio_nodes) -> pt.CandidateSet:
    """The step's candidates (:class:`psfhv_opt.powertrain.CandidateSet`) on the engine-on
    ratios ``ratio_nodes`` [-] (a numpy or traced array), held at
    :func:`psfhv_opt.powertrain.held_engine_speeds_rad_s` (static: the engine's speed
    range). The compiled programs evaluate it with :data:`XP`; its starts from rest
    (:meth:`~psfhv_opt.powertrain.CandidateSet.start_speeds`) in float64 before their
    loops, as the numpy DP does."""
    return pt.CandidateSet.for_ratios(params, ratio_nodes)
