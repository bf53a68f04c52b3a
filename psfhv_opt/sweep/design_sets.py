"""Design sets: full-factorial grids, space-filling samples and explicit lists of designs.

A design is a dict of overrides on a base :class:`~psfhv_opt.params.PSFHV`. Keys are
parameter names: a bare name is a :class:`~psfhv_opt.params.GearDesign` field (``k1``,
``k_fd``, ``n_max``, ...), a dotted name addresses any other section
(``vehicle.mass_kg``, ``flywheel.inertia_kg_m2``, ``transmission.loss_model``).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass


from psfhv_opt.params import PSFHV

__all__ = [
    "SECTIONS",
    "DesignSet",
    "canonical_field",
    "field_default",
    "check_value",
    "apply_design",
    "grid_designs",
    "sample_designs",
]

SECTIONS = ("design", "vehicle", "engine", "transmission", "flywheel", "fuel")
SAMPLERS = ("lhs", "sobol")
#: Most designs one design set may hold (docs/assumptions.md, I10).
MAX_DESIGNS = 100_000
KINDS = ("grid", "lhs", "sobol", "list")


@functools.lru_cache(maxsize=None)
def canonical_field(name: str) -> str:
    """The dotted ``section.field`` form of a parameter name (bare names mean ``design.``)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"parameter name {name!r}: must be a non-empty string")
    section, _, field_name = name.rpartition(".")
    section = section or "design"
    if section not in SECTIONS:
        raise ValueError(
            f"parameter {name!r}: unknown section {section!r}; "
            f"allowed sections: {', '.join(SECTIONS)}"
        )
    klass = type(getattr(PSFHV(), section))
    allowed = [f.name for f in dataclasses.fields(klass)]
    if field_name not in allowed:
        raise ValueError(
            f"parameter {name!r}: {section} has no field {field_name!r}; "
            f"allowed: {', '.join(allowed)}"
        )
    return f"{section}.{field_name}"


def field_default(name: str):
    """The default value of a parameter (from :func:`psfhv_opt.params.default_params`)."""
    section, field_name = canonical_field(name).split(".")
    return getattr(getattr(PSFHV(), section), field_name)


def short_name(name: str) -> str:
    """``design.k1`` -> ``k1``; other sections keep their dotted name."""
    canonical = canonical_field(name)
    return canonical.split(".", 1)[1] if canonical.startswith("design.") else canonical


def apply_design(base: PSFHV, overrides: dict) -> PSFHV:
    """``base`` with the overrides applied; raises ValueError for invalid values."""
    by_section: dict[str, dict] = {}
    for name, value in overrides.items():
        section, field_name = canonical_field(name).split(".")
        by_section.setdefault(section, {})[field_name] = value
    changes = {
        section: dataclasses.replace(getattr(base, section), **values)
        for section, values in by_section.items()
    }
    return dataclasses.replace(base, **changes)


def check_value(name: str, value):
    """``value`` if it has the type of the parameter ``name`` (a number, not a boolean; a
    string; a list of numbers), checked as a design file checks it; ValueError naming the
    parameter otherwise. Ranges and combinations are the screen's (an infeasible design)."""
    from psfhv_opt.params import check_type

    section, field_name = canonical_field(name).split(".")
    klass = type(getattr(PSFHV(), section))
    spec = next(f for f in dataclasses.fields(klass) if f.name == field_name)
    check_type(section, spec, value)
    return value


def checked_design(design: dict) -> dict:
    """``{short name: value}`` of a design's overrides, each value type-checked."""
    return {short_name(k): check_value(k, v) for k, v in design.items()}


def _check_values(name: str, values) -> list:
    if not isinstance(values, (list, tuple)) or len(values) == 0:
        raise ValueError(f"grid values for {name!r} = {values!r}: must be a non-empty list")
    return [check_value(name, v) for v in values]


def grid_designs(values: dict[str, list]) -> list[dict]:
    """Full-factorial grid: every combination of the listed values (first name varies slowest)."""
    if not isinstance(values, dict) or not values:
        raise ValueError(
            f"values = {values!r}: a grid needs a table of at least one parameter "
            "with a list of values"
        )
    names = [short_name(n) for n in values]
    columns = [_check_values(n, v) for n, v in values.items()]
    size = math.prod(len(c) for c in columns)
    if size > MAX_DESIGNS:
        raise ValueError(
            f"the grid has {size} designs ({' x '.join(str(len(c)) for c in columns)}"
            f"); a design set may have at most {MAX_DESIGNS}: split the study"
        )
    return [dict(zip(names, combo)) for combo in itertools.product(*columns)]


def sample_designs(
    method: str, n: int, bounds: dict[str, list], seed: int, decimals: int = 6
) -> list[dict]:
    """Space-filling sample of ``n`` designs inside ``bounds`` (Latin hypercube or Sobol).

    Values are rounded to ``decimals`` places so that a design written to TOML or parquet
    and read back hashes to the same key.
    """
    from scipy.stats import qmc

    if method not in SAMPLERS:
        raise ValueError(f"sampler = {method!r}: allowed values are {', '.join(SAMPLERS)}")
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_DESIGNS:
        raise ValueError(f"n = {n!r}: must be an integer in [1, {MAX_DESIGNS}]")
    if not isinstance(decimals, int) or isinstance(decimals, bool) or not 0 <= decimals <= 15:
        raise ValueError(f"decimals = {decimals!r}: must be an integer in [0, 15]")
    if method == "sobol" and n & (n - 1):
        raise ValueError(
            f"n = {n}: a Sobol sample must have a power-of-two size "
            f"(e.g. {2 ** max(0, round(math.log2(n)))}) to keep its balance"
        )
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ValueError(f"seed = {seed!r}: must be an integer")
    if not isinstance(bounds, dict) or not bounds:
        raise ValueError(
            f"bounds = {bounds!r}: a {method} sample needs a table of bounds for "
            "at least one parameter"
        )
    names, lo, hi = [], [], []
    for name, pair in bounds.items():
        if (
            not isinstance(pair, (list, tuple))
            or len(pair) != 2
            or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in pair
            )
            or not pair[0] < pair[1]
        ):
            raise ValueError(f"bounds for {name!r} = {pair!r}: must be [low, high] with low < high")
        if not isinstance(field_default(name), (int, float)):
            raise ValueError(f"parameter {name!r} is not numeric and cannot be sampled")
        names.append(short_name(name))
        lo.append(float(pair[0]))
        hi.append(float(pair[1]))
    sampler = (
        qmc.LatinHypercube(d=len(names), seed=seed)
        if method == "lhs"
        else qmc.Sobol(d=len(names), scramble=True, seed=seed)
    )
    unit = sampler.random(n)
    points = qmc.scale(unit, lo, hi)
    return [{name: round(float(v), decimals) for name, v in zip(names, row)} for row in points]


@dataclass(frozen=True)
class DesignSet:
    """One named set of designs from a study config (``kind`` in grid/lhs/sobol/list)."""

    name: str
    kind: str
    designs: tuple[dict, ...]

    @classmethod
    def from_config(cls, entry: dict, index: int) -> "DesignSet":
        """Build a set from one ``[[designs]]`` table of a study config."""
        where = f"[[designs]] #{index + 1}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: must be a table")
        kind = entry.get("kind")
        if kind not in KINDS:
            raise ValueError(f"{where}: kind = {kind!r}; allowed values are {', '.join(KINDS)}")
        name = entry.get("name", f"{kind}{index + 1}")
        allowed = {"name", "kind", "fixed"} | {
            "grid": {"values"},
            "list": {"points"},
            "lhs": {"n", "seed", "bounds", "decimals"},
            "sobol": {"n", "seed", "bounds", "decimals"},
        }[kind]
        bad = set(entry) - allowed
        if bad:
            raise ValueError(
                f"{where} ({kind}): unknown key(s) {sorted(bad)}; allowed: {sorted(allowed)}"
            )
        try:
            if kind == "grid":
                designs = grid_designs(entry.get("values", {}))
            elif kind == "list":
                points = entry.get("points")
                if (
                    not isinstance(points, list)
                    or not points
                    or not all(isinstance(p, dict) for p in points)
                ):
                    raise ValueError(f"points = {points!r}: must be a non-empty list of tables")
                designs = [checked_design(p) for p in points]
            else:
                for required in ("n", "seed", "bounds"):
                    if required not in entry:
                        raise ValueError(f"missing key {required!r}")
                designs = sample_designs(
                    kind, entry["n"], entry["bounds"], entry["seed"], entry.get("decimals", 6)
                )
            fixed = entry.get("fixed", {})
            if not isinstance(fixed, dict):
                raise ValueError(f"fixed = {fixed!r}: must be a table of parameter = value")
            fixed = checked_design(fixed)
        except ValueError as exc:
            raise ValueError(f"{where} ({name}): {exc}") from None
        clash = {k for d in designs for k in d} & set(fixed)
        if clash:
            raise ValueError(f"{where} ({name}): {sorted(clash)} both varied and fixed")
        return cls(name=str(name), kind=kind, designs=tuple({**fixed, **d} for d in designs))
