"""ECMS kernels: the admissibility rule of a candidate and the selection of the
admissible candidate with the least equivalent power P_fuel + s P_storage [W].

Written with operators that numpy arrays, JAX arrays and Python floats share, so that the
numpy passes (:mod:`psfhv_opt.strategies.ecms`, step by step on Python floats or on
whole tables), the comparison vehicles' pass and the compiled passes
(:mod:`psfhv_opt.compiled.ecms`) apply one rule.
"""

from __future__ import annotations

import numpy as np

from psfhv_opt.backend import NUMPY

__all__ = ["SOC_TOL", "SHIFT_TOL", "admissible", "equivalent_power_w", "select"]

#: SOC [-] a candidate may end outside [0, 1] and still be admissible (round-off).
SOC_TOL = 1e-9
#: CVT ratio [-] a shift may exceed the shift limit by and still be admissible.
SHIFT_TOL = 1e-9


def admissible(feasible, n_ratio, soc_next, n_prev, dn_limit):
    """Candidate mask: feasible, SOC [-] kept in [0, 1] (within :data:`SOC_TOL`), and
    reachable from the previous step's N ``n_prev`` [-] within ``dn_limit`` [-] (no limit
    where ``n_prev`` is nan, at the first step)."""
    in_range = (soc_next >= -SOC_TOL) & (soc_next <= 1.0 + SOC_TOL)
    reach = (abs(n_ratio - n_prev) <= dn_limit + SHIFT_TOL) | (n_prev != n_prev)
    return feasible & in_range & reach


def equivalent_power_w(pwr_fuel_w, pwr_storage_w, s):
    """P_fuel + s P_storage [W]: the ECMS cost of a candidate at equivalence factor s [-]."""
    return pwr_fuel_w + s * pwr_storage_w


def select(costs, masks, *, xp=NUMPY):
    """The admissible candidate with the least cost [W], over the last axis of one or more
    parts of a candidate table (their columns counted one part after the other): its
    column index and its cost (inf where no candidate is admissible; then index 0). Ties
    go to the lowest index."""
    best_index = best_value = None
    offset = 0
    for cost, mask in zip(costs, masks):
        masked = xp.where(mask, cost, np.inf)
        index = xp.argmin(masked, axis=-1)
        value = xp.take_along_axis(masked, index[..., None], axis=-1)[..., 0]
        if best_index is None:
            best_index, best_value = index, value
        else:
            better = value < best_value
            best_index = xp.where(better, index + offset, best_index)
            best_value = xp.where(better, value, best_value)
        offset += masked.shape[-1]
    return best_index, best_value
