"""The design vector of the co-design: which parameters are free, their bounds and scales,
and the map between the vector and a parameter set.

A design vector theta holds the free fields of :data:`DESIGN_FIELDS` (gear ratios k1, k2,
k3 [-], final drive k_fd [-], flywheel reduction k_fw [-], flywheel inertia
``flywheel.inertia_kg_m2`` [kg m^2]: the design parameters of :mod:`psfhv_opt.params` that
may be symbolic, by their registry names) in that order. The NLP works on the scaled
vector z = theta / reference (reference = the base design's values), so that every
component is near 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt.params import (
    DESIGN_PARAMETERS,
    PSFHV,
    SYMBOLIC_DESIGN_PARAMETERS,
    with_design_values,
)
import psfhv_opt.params as design_registry

#: The design parameters the co-design may free (the registry's symbolic ones).
DESIGN_FIELDS = SYMBOLIC_DESIGN_PARAMETERS

__all__ = ["DESIGN_FIELDS", "DesignSpace", "design_values", "with_values", "UNITS"]

#: Unit of each design field (for tables and the sensitivity output), from the registry.
UNITS = {name: DESIGN_PARAMETERS[name].unit for name in DESIGN_FIELDS}


def design_values(params: PSFHV, fields=DESIGN_FIELDS) -> np.ndarray:
    """The values of design ``fields`` in a numeric parameter set."""
    return np.asarray(design_registry.design_values(params, tuple(fields)), dtype=float)


def with_values(params: PSFHV, fields, values) -> PSFHV:
    """A numeric parameter set with design ``fields`` set to ``values`` (validated)."""
    return with_design_values(params, {name: float(v) for name, v in zip(fields, values)})


@dataclass(frozen=True)
class DesignSpace:
    """Free design fields, their bounds and the base parameter set.

    ``lower``/``upper`` are the bounds of theta [units of each field]; ``reference`` the
    base design's values (the scale of z = theta / reference). Fields not listed keep the
    base design's values.
    """

    base: PSFHV
    fields: tuple
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        fields = tuple(self.fields)
        unknown = sorted(set(fields) - set(DESIGN_FIELDS))
        if unknown or not fields:
            raise ValueError(
                f"design fields {unknown or fields}: choose one or more of {list(DESIGN_FIELDS)}"
            )
        if len(set(fields)) != len(fields):
            raise ValueError(f"design fields {list(fields)}: names repeat")
        order = [f for f in DESIGN_FIELDS if f in fields]
        perm = [fields.index(f) for f in order]
        lower = np.asarray(self.lower, dtype=float)[perm]
        upper = np.asarray(self.upper, dtype=float)[perm]
        for name, lo, hi in zip(order, lower, upper):
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
                raise ValueError(f"bounds.{name} = [{lo}, {hi}]: need 0 < low < high")
        object.__setattr__(self, "fields", tuple(order))
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    @property
    def reference(self) -> np.ndarray:
        return design_values(self.base, self.fields)

    @property
    def size(self) -> int:
        return len(self.fields)

    def values(self, params: PSFHV) -> np.ndarray:
        """theta of a numeric parameter set."""
        return design_values(params, self.fields)

    def params(self, theta) -> PSFHV:
        """The numeric parameter set at theta (the base design elsewhere)."""
        return with_values(self.base, self.fields, theta)

    def contains(self, theta, rtol: float = 1e-9) -> bool:
        theta = np.asarray(theta, dtype=float)
        slack = rtol * np.abs(self.reference)
        return bool(np.all(theta >= self.lower - slack) and np.all(theta <= self.upper + slack))

    def check_start(self, params: PSFHV, name: str) -> np.ndarray:
        """theta of a start design; ValueError when it leaves the bounds or fails the
        lever screen."""
        theta = self.values(params)
        for field_name, value, lo, hi in zip(self.fields, theta, self.lower, self.upper):
            if not lo <= value <= hi:
                raise ValueError(
                    f"start {name!r}: {field_name} = {value:g} lies outside its "
                    f"bounds [{lo:g}, {hi:g}]"
                )
        ok, reason = kinematics.design_feasibility(params.design)
        if not ok:
            raise ValueError(f"start {name!r} fails the lever screen: {reason}")
        return theta

    def as_dict(self, theta) -> dict:
        return {name: float(v) for name, v in zip(self.fields, theta)}
