"""Co-design configs: a TOML file with the free design fields and their bounds, the cycles
of the objective and their weights, the constraints, the outer loop, DP and the starts.

Layout (see ``studies/codesign.toml`` and docs/codesign.md)::

    [codesign]
    name = "codesign"
    base_design = "my_design.toml"   # optional, relative to this file
    soc_initial = 0.6                # [-], start and end of every cycle
    cycles = [{name = "UDDS", weight = 0.55}, {name = "HWFET", weight = 0.45}]
                                     # weights are normalised to sum to 1; CSV paths
                                     # are relative to this file
    rotor_rule = true                # optional: the flywheel inertia scales the rotor's
                                     # speed limit, spin loss and mass (assumption G13)

    [bounds]                         # free fields: [low, high] in their units
    k1 = [0.31, 0.43]
    k_fd = [1.9, 2.55]

    [constraints]                    # false drops a constraint
    top_speed_kmh = 200.0
    gradeability_pct = 40.0
    gradeability_speed_kmh = 15.0
    launch_0_100 = "paper"           # "paper" (no slower than the base design) or [s]
    launch_soc = 0.5
    launch_mode = "linearised"       # or "phase" (the launch inside the NLP)

    [outer]
    max_rounds = 8

    [dp]                             # options of the DP that gives each round's schedule
    soc_grid = 601

    [[starts]]                       # starting designs (default: the base design)
    name = "paper"
    [[starts]]
    name = "taller final drive"
    k_fd = 2.55
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from psfhv_opt.design_file import load_design, read_toml_file
from psfhv_opt.params import PSFHV, default_params
from psfhv_opt.codesign.space import DESIGN_FIELDS, DesignSpace

__all__ = [
    "CycleWeight",
    "Constraints",
    "OuterLoop",
    "CodesignConfig",
    "config_from_dict",
    "load_config",
    "EPA_COMBINED",
]

#: The EPA combined weights of the objective (city UDDS 55 %, highway HWFET 45 %).
EPA_COMBINED = (("UDDS", 0.55), ("HWFET", 0.45))


def _number(where: str, value, lo: float, hi: float, integer: bool = False):
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if not ok or isinstance(value, bool) or not (math.isfinite(value) and lo <= value <= hi):
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{where} = {value!r}: must be {kind} in [{lo}, {hi}]")
    return int(value) if integer else float(value)


def _keys(where: str, table: dict, allowed) -> None:
    bad = sorted(set(table) - set(allowed))
    if bad:
        raise ValueError(f"unknown key(s) {bad} in [{where}]; allowed: {sorted(allowed)}")


@dataclass(frozen=True)
class CycleWeight:
    """A cycle of the objective: built-in name or CSV path, optional first ``head_s`` [s],
    and its weight [-]. ``source`` is the file loaded (a CSV path resolved against the
    config file's folder; empty: ``name``), kept out of the config's fingerprint so that a
    moved study resumes."""

    name: str
    weight: float
    head_s: float | None = None
    source: str = field(default="", compare=False, repr=False)

    @property
    def label(self) -> str:
        return self.name if self.head_s is None else f"{self.name}[:{self.head_s:g}s]"

    def load(self):
        from psfhv_opt.cycles import load_cycle

        cycle = load_cycle(self.source or self.name)
        return cycle if self.head_s is None else cycle.head(self.head_s)


@dataclass(frozen=True)
class Constraints:
    """The performance floor (None drops a constraint): top speed [km/h] on a level road,
    gradeability [%] at ``gradeability_speed_kmh``, 0-100 km/h from ``launch_soc`` no
    slower than the base design ("paper") or than ``launch_0_100_s`` [s]."""

    top_speed_kmh: float | None = 200.0
    gradeability_pct: float | None = 40.0
    gradeability_speed_kmh: float = 15.0
    launch_0_100: str | float | None = "paper"
    launch_soc: float = 0.5
    launch_intervals_per_s: float = 8.0
    launch_substeps: int = 1
    launch_mode: str = "linearised"  # or "phase": the launch inside the round's NLP


@dataclass(frozen=True)
class OuterLoop:
    """Rounds of DP schedule -> co-design NLP. The trust region [-] bounds each round's
    step in z = theta / reference; it doubles (up to ``trust_region_max``) after a round
    that improved while its step hit it, and halves after a round that failed. The loop
    stops when a round improves the combined fuel by less than ``fuel_rtol`` (relative),
    when the new schedule does not improve on the previous round, or after ``max_rounds``."""

    max_rounds: int = 8
    trust_region: float = 0.1
    trust_region_max: float = 0.4
    fuel_rtol: float = 1e-3
    max_iter: int = 500
    tol: float = 1e-6
    branch_passes: int = 3


@dataclass(frozen=True)
class CodesignConfig:
    """A validated co-design config."""

    name: str
    space: DesignSpace
    cycles: tuple
    soc_initial: float = 0.6
    constraints: Constraints = field(default_factory=Constraints)
    outer: OuterLoop = field(default_factory=OuterLoop)
    dp: dict = field(default_factory=lambda: {"soc_grid": 601, "ratio_grid": 101})
    verify_dp: dict = field(default_factory=lambda: {"soc_grid": 2401, "ratio_grid": 101})
    starts: tuple = (("base", {}),)

    @property
    def base(self) -> PSFHV:
        return self.space.base

    def start_params(self) -> list:
        """(name, parameter set) of every start, validated against the bounds and screen."""
        out = []
        for name, overrides in self.starts:
            params = self.space.params(
                [overrides.get(f, v) for f, v in zip(self.space.fields, self.space.reference)]
            )
            self.space.check_start(params, name)
            out.append((name, params))
        return out


def _cycles(entries, root: Path | None = None) -> tuple:
    from psfhv_opt.cycles import resolve_cycle_source

    if entries is None:
        return tuple(CycleWeight(name, weight) for name, weight in EPA_COMBINED)
    if not isinstance(entries, list) or not entries:
        raise ValueError(
            f"codesign.cycles = {entries!r}: must be a non-empty list of tables "
            "{name = ..., weight = ...}"
        )
    out = []
    for i, entry in enumerate(entries):
        where = f"codesign.cycles[{i}]"
        if not isinstance(entry, dict) or "name" not in entry:
            raise ValueError(f"{where} = {entry!r}: a table needs 'name' (and 'weight')")
        _keys(where, entry, ("name", "weight", "head_s"))
        weight = _number(f"{where}.weight", entry.get("weight", 1.0), 1e-6, 1e6)
        head = entry.get("head_s")
        head = None if head is None else _number(f"{where}.head_s", head, 1.0, 1e6)
        name, source = resolve_cycle_source(entry["name"], f"{where}.name", root)
        out.append(CycleWeight(name, weight, head, source))
    names = [c.label for c in out]
    if len(set(names)) != len(names):
        raise ValueError(f"codesign.cycles: cycles repeat ({names})")
    return tuple(out)


def _constraints(table: dict) -> Constraints:
    _keys("constraints", table, Constraints.__dataclass_fields__)
    values = {}
    for key, lo, hi in (("top_speed_kmh", 10.0, 400.0), ("gradeability_pct", 0.1, 200.0)):
        value = table.get(key, getattr(Constraints, key))
        values[key] = None if value is False else _number(f"constraints.{key}", value, lo, hi)
    values["gradeability_speed_kmh"] = _number(
        "constraints.gradeability_speed_kmh", table.get("gradeability_speed_kmh", 15.0), 1.0, 200.0
    )
    launch = table.get("launch_0_100", "paper")
    if launch is False:
        launch = None
    elif launch != "paper":
        launch = _number("constraints.launch_0_100", launch, 1.0, 60.0)
    values["launch_0_100"] = launch
    values["launch_soc"] = _number("constraints.launch_soc", table.get("launch_soc", 0.5), 0.0, 1.0)
    values["launch_intervals_per_s"] = _number(
        "constraints.launch_intervals_per_s", table.get("launch_intervals_per_s", 8.0), 1.0, 50.0
    )
    values["launch_substeps"] = _number(
        "constraints.launch_substeps", table.get("launch_substeps", 1), 1, 8, integer=True
    )
    mode = table.get("launch_mode", "linearised")
    if mode not in ("linearised", "phase"):
        raise ValueError(
            f"constraints.launch_mode = {mode!r}: allowed values are 'linearised' and 'phase'"
        )
    values["launch_mode"] = mode
    return Constraints(**values)


def _outer(table: dict) -> OuterLoop:
    _keys("outer", table, OuterLoop.__dataclass_fields__)
    spec = {
        "max_rounds": (1, 50, True),
        "trust_region": (1e-3, 1.0, False),
        "trust_region_max": (1e-3, 2.0, False),
        "fuel_rtol": (0.0, 0.1, False),
        "max_iter": (1, 10000, True),
        "tol": (1e-12, 1e-2, False),
        "branch_passes": (1, 20, True),
    }
    values = {
        key: _number(f"outer.{key}", table[key], lo, hi, integer)
        for key, (lo, hi, integer) in spec.items()
        if key in table
    }
    return OuterLoop(**values)


def _dp(where: str, table: dict, default: dict) -> dict:
    _keys(where, table, ("soc_grid", "ratio_grid", "workers"))
    out = dict(default)
    for key in table:
        out[key] = _number(
            f"{where}.{key}", table[key], 1 if key == "workers" else 2, 100000, integer=True
        )
    return out


def _flat(table):
    """A table whose dotted keys TOML nested (``flywheel.inertia_kg_m2 = ...`` is
    ``{"flywheel": {"inertia_kg_m2": ...}}``) with the dotted names back: the registry's."""
    if not isinstance(table, dict):
        return table
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update({f"{key}.{inner}": v for inner, v in value.items()})
        else:
            out[key] = value
    return out


def config_from_dict(data: dict, root: Path | None = None) -> CodesignConfig:
    """Validate a parsed config; ``root`` (the config file's folder) resolves a relative
    ``base_design`` path and relative cycle CSV paths."""
    _keys(
        "top level", data, ("codesign", "bounds", "constraints", "outer", "dp", "verify", "starts")
    )
    head = data.get("codesign")
    if not isinstance(head, dict):
        raise ValueError("the config needs a [codesign] table")
    _keys("codesign", head, ("name", "base_design", "soc_initial", "cycles", "rotor_rule"))
    base = default_params()
    if head.get("base_design"):
        path = Path(head["base_design"])
        base = load_design(root / path if root is not None and not path.is_absolute() else path)
    rotor_rule = head.get("rotor_rule", False)
    if not isinstance(rotor_rule, bool):
        raise ValueError(f"codesign.rotor_rule = {rotor_rule!r}: must be true or false")
    if rotor_rule:
        # G13: the flywheel inertia moves the rotor's speed limit, spin loss and mass
        base = dataclasses.replace(
            base, flywheel=dataclasses.replace(base.flywheel, rotor_scaling=True)
        )
    bounds = _flat(data.get("bounds"))
    if not isinstance(bounds, dict) or not bounds:
        raise ValueError(
            f"[bounds] must name one or more of {list(DESIGN_FIELDS)} with [low, high]"
        )
    _keys("bounds", bounds, DESIGN_FIELDS)
    for key, value in bounds.items():
        if not (isinstance(value, list) and len(value) == 2) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        ):
            raise ValueError(f"bounds.{key} = {value!r}: must be [low, high], two numbers")
    fields = tuple(bounds)
    space = DesignSpace(
        base, fields, [bounds[f][0] for f in fields], [bounds[f][1] for f in fields]
    )
    starts = data.get("starts", [{"name": "base"}])
    if not isinstance(starts, list) or not starts:
        raise ValueError("starts must be an array of tables: [[starts]]")
    parsed = []
    for i, entry in enumerate(starts):
        entry = _flat(entry)
        if not isinstance(entry, dict):
            raise ValueError(f"starts[{i}] = {entry!r}: must be a table")
        _keys(f"starts[{i}]", entry, ("name",) + space.fields)
        overrides = {
            k: _number(f"starts[{i}].{k}", v, 1e-6, 1e6) for k, v in entry.items() if k != "name"
        }
        parsed.append((str(entry.get("name", f"start {i}")), overrides))
    config = CodesignConfig(
        name=str(head.get("name", "codesign")),
        space=space,
        cycles=_cycles(head.get("cycles"), root),
        soc_initial=_number("codesign.soc_initial", head.get("soc_initial", 0.6), 0.0, 1.0),
        constraints=_constraints(data.get("constraints", {})),
        outer=_outer(data.get("outer", {})),
        dp=_dp("dp", data.get("dp", {}), {"soc_grid": 601, "ratio_grid": 101}),
        verify_dp=_dp("verify", data.get("verify", {}), {"soc_grid": 2401, "ratio_grid": 101}),
        starts=tuple(parsed),
    )
    config.start_params()  # every start inside the bounds and through the lever screen
    _check_grade_floor(config)
    return config


def _check_grade_floor(config: CodesignConfig) -> None:
    """The gradeability floor is what a car climbs, min(powertrain, tyre adhesion): the
    co-design's steady point holds the powertrain part, and the tyre's limit does not move
    with the design fields (not the vehicle mass), so a floor above it is refused here."""
    c = config.constraints
    if c.gradeability_pct is None:
        return
    from psfhv_opt.performance import gradeability

    adhesion = gradeability(config.base, c.gradeability_speed_kmh)["adhesion_pct"]
    if c.gradeability_pct > adhesion:
        raise ValueError(
            f"constraints.gradeability_pct = {c.gradeability_pct:g} %: above the "
            f"tyre adhesion limit {adhesion:.1f} % at {c.gradeability_speed_kmh:g}"
            " km/h, so no design can climb it (docs/performance.md)"
        )


def load_config(path: str | Path, base_design: str | Path | None = None) -> CodesignConfig:
    """Read and validate a co-design config TOML file; ``base_design`` (a design file)
    replaces its ``[codesign] base_design``."""
    path = Path(path)
    data = read_toml_file(path, "co-design config")
    if base_design is not None and isinstance(data.get("codesign"), dict):
        data["codesign"]["base_design"] = str(Path(base_design).resolve())
    try:
        return config_from_dict(data, root=path.parent)
    except ValueError as exc:
        raise ValueError(f"co-design config {str(path)!r}: {exc}") from None
