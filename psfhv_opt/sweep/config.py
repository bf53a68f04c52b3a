"""Study configs: a TOML file that names the base design, cycles, strategies and design sets.

Layout (see ``studies/sweep_quick.toml`` and docs/sweeps.md)::

    [study]
    name = "quick"
    base_design = "my_design.toml"   # optional, relative to this file
    soc_initial = 0.6                # [-]
    cycles = ["UDDS", "wltc", {name = "HWFET", head_s = 300},
              {name = "trip.csv", resample_s = 1}]   # CSV paths relative to this file
    strategies = ["ecms", "dp"]      # names of psfhv_opt.strategies, or "module:function";
                                     # "performance" adds 0-100 km/h etc. once per design

    [strategy.dp]                    # keyword options passed to that strategy's solve()
    soc_grid = 41

    [[designs]]
    kind = "grid"                    # grid | lhs | sobol | list
    values = { k1 = [0.35, 0.37], k3 = [0.31, 0.33] }
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from psfhv_opt.design_file import load_design, read_toml_file
from psfhv_opt.params import PSFHV, default_params
from psfhv_opt.strategies.dp.problem import DEFAULT_RATIO_GRID, DEFAULT_SOC_SPACING, SWEEP_SOC_GRID
from psfhv_opt.sweep.design_sets import DesignSet

__all__ = [
    "CycleSpec",
    "Study",
    "load_study",
    "study_from_dict",
    "PERFORMANCE",
    "NO_CYCLE",
    "SWEEP_DEFAULTS",
]

#: Strategy name of the per-design performance metrics (0-100 km/h, top speed, grade); it
#: runs once per design, not per cycle (options under [strategy.performance]).
PERFORMANCE = "performance"


@dataclass(frozen=True)
class CycleSpec:
    """A cycle by built-in name or CSV path, optionally resampled to a ``resample_s`` [s]
    step and then cut to its first ``head_s`` [s]. ``source`` is what is loaded (the
    resolved CSV path; empty: ``name``)."""

    name: str
    head_s: float | None = None
    resample_s: float | None = None
    source: str = ""

    @property
    def label(self) -> str:
        label = self.name if self.resample_s is None else f"{self.name}@{self.resample_s:g}s"
        return label if self.head_s is None else f"{label}[:{self.head_s:g}s]"

    def to_dict(self) -> dict:
        return {"name": self.name, "head_s": self.head_s, "resample_s": self.resample_s}

    def load(self):
        from psfhv_opt.cycles import load_cycle

        cycle = load_cycle(self.source or self.name)
        if self.resample_s is not None:
            cycle = cycle.resampled(self.resample_s)
        return cycle if self.head_s is None else cycle.head(self.head_s)


#: The cycle label of cycle-independent rows (the performance metrics).
NO_CYCLE = CycleSpec("-")


@dataclass(frozen=True)
class Study:
    """A validated study: what to run on which designs."""

    name: str
    base: PSFHV
    cycles: tuple[CycleSpec, ...]
    strategies: tuple[str, ...]
    settings: dict = field(default_factory=dict)  # strategy name -> options dict
    design_sets: tuple[DesignSet, ...] = ()
    soc_initial: float = 0.6
    include_base: bool = True

    @property
    def swept_fields(self) -> list[str]:
        """Every parameter name varied or fixed by some design set, in first-seen order."""
        names: dict[str, None] = {}
        for design_set in self.design_sets:
            for design in design_set.designs:
                names.update(dict.fromkeys(design))
        return list(names)

    def designs(self) -> list[tuple[str, dict]]:
        """(set name, overrides) for every design, the base design first if included."""
        out = [("base", {})] if self.include_base else []
        out.extend((s.name, dict(d)) for s in self.design_sets for d in s.designs)
        return out


def _resolve_cycle(name: str, where: str, root: Path | None) -> tuple[str, str]:
    """(name, source): a built-in's canonical name, or the CSV path as given and resolved
    against ``root``; ValueError if it is neither."""
    from psfhv_opt.cycles import resolve_cycle_source

    return resolve_cycle_source(name, where, root)


def _positive_seconds(where: str, value) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not (
        isinstance(value, (int, float)) and math.isfinite(value) and value > 0
    ):
        raise ValueError(f"{where} = {value!r}: must be a number > 0 [s]")
    return float(value)


def _cycle_spec(entry, index: int, root: Path | None = None) -> CycleSpec:
    where = f"study.cycles[{index}]"
    if isinstance(entry, str) and entry:
        name, source = _resolve_cycle(entry, where, root)
        return CycleSpec(name, source=source)
    if isinstance(entry, dict):
        bad = set(entry) - {"name", "head_s", "resample_s"}
        if bad or not isinstance(entry.get("name"), str) or not entry["name"]:
            raise ValueError(
                f"{where} = {entry!r}: a table needs 'name' and may have 'head_s' and 'resample_s'"
            )
        name, source = _resolve_cycle(entry["name"], f"{where}.name", root)
        return CycleSpec(
            name,
            _positive_seconds(f"{where}.head_s", entry.get("head_s")),
            _positive_seconds(f"{where}.resample_s", entry.get("resample_s")),
            source,
        )
    raise ValueError(f"{where} = {entry!r}: must be a cycle name or {{name = ..., head_s = ...}}")


def _strategy_name(name, index: int) -> str:
    from psfhv_opt.strategies import STRATEGIES

    if not isinstance(name, str) or not (name in STRATEGIES or name == PERFORMANCE or ":" in name):
        raise ValueError(
            f"study.strategies[{index}] = {name!r}: allowed values are "
            f"{', '.join(STRATEGIES)}, {PERFORMANCE!r} or 'module:function'"
        )
    return name


#: Strategy options a sweep uses unless the study sets them ([strategy.NAME]). DP runs at
#: the sweep's grid (``dp.SWEEP_SOC_GRID`` = 1001 SOC nodes equally spaced in flywheel
#: speed x 101 ratio points, the boundary cost-to-go): its measured bias against the
#: 4801-node fuel is +0.48 % (UDDS), +0.03 % (HWFET), -0.03 % (WLTC) at the default design
#: (studies/dp_grid_bias.py; the former 301 nodes equally spaced in SOC were +3.4 % on
#: UDDS), and ``sweep-report`` prints it beside every gap. ``cost_to_go``, ``soc_spacing``
#: and ``backend`` are named so that a store's rows say which DP ran (rows of another grid
#: are not resumed as these); one thread per unit, since the sweep's workers already
#: occupy the cores.
SWEEP_DEFAULTS = {
    "dp": {
        "soc_grid": SWEEP_SOC_GRID,
        "soc_spacing": DEFAULT_SOC_SPACING,
        "ratio_grid": DEFAULT_RATIO_GRID,
        "cost_to_go": "boundary",
        "backend": "numpy",
        "workers": 1,
    }
}


def study_from_dict(data: dict, root: Path | None = None) -> Study:
    """Validate a parsed config; ``root`` resolves a relative ``base_design`` path."""
    allowed_top = {"study", "strategy", "designs"}
    bad = set(data) - allowed_top
    if bad:
        raise ValueError(
            f"unknown top-level table(s) {sorted(bad)}; allowed: {sorted(allowed_top)}"
        )
    head = data.get("study")
    if not isinstance(head, dict):
        raise ValueError("the config needs a [study] table")
    allowed = {"name", "base_design", "soc_initial", "cycles", "strategies", "include_base"}
    bad = set(head) - allowed
    if bad:
        raise ValueError(f"unknown key(s) {sorted(bad)} in [study]; allowed: {sorted(allowed)}")
    base = default_params()
    if head.get("base_design"):
        path = Path(head["base_design"])
        if root is not None and not path.is_absolute():
            path = root / path
        base = load_design(path)
    soc = head.get("soc_initial", 0.6)
    if not (isinstance(soc, (int, float)) and not isinstance(soc, bool) and 0.0 <= soc <= 1.0):
        raise ValueError(f"study.soc_initial = {soc!r}: allowed range is [0, 1]")
    cycles = head.get("cycles", [])
    if not isinstance(cycles, list) or not cycles:
        raise ValueError(f"study.cycles = {cycles!r}: must be a non-empty list")
    strategies = head.get("strategies", [])
    if not isinstance(strategies, list) or not strategies:
        raise ValueError(
            f"study.strategies = {strategies!r}: must be a non-empty list (nothing to run)"
        )
    names = tuple(_strategy_name(s, i) for i, s in enumerate(strategies))
    if len(set(names)) != len(names):
        raise ValueError(f"study.strategies = {list(names)}: names repeat")
    settings = data.get("strategy", {})
    if not isinstance(settings, dict) or not all(isinstance(v, dict) for v in settings.values()):
        raise ValueError("[strategy.NAME] tables must hold keyword options")
    unused = set(settings) - set(names)
    if unused:
        raise ValueError(
            f"[strategy.{sorted(unused)[0]}] configures a strategy that "
            f"study.strategies does not list ({', '.join(names)})"
        )
    entries = data.get("designs", [])
    if not isinstance(entries, list):
        raise ValueError("designs must be an array of tables: [[designs]]")
    include_base = head.get("include_base", True)
    if not isinstance(include_base, bool):
        raise ValueError(f"study.include_base = {include_base!r}: must be true or false")
    sets = tuple(DesignSet.from_config(e, i) for i, e in enumerate(entries))
    if not sets and not include_base:
        raise ValueError("no [[designs]] and include_base = false: no design to run")
    merged = {
        name: {**SWEEP_DEFAULTS.get(name, {}), **settings.get(name, {})}
        for name in names
        if name in SWEEP_DEFAULTS or name in settings
    }
    return Study(
        name=str(head.get("name", "study")),
        base=base,
        cycles=_unique_cycles(tuple(_cycle_spec(c, i, root) for i, c in enumerate(cycles))),
        strategies=names,
        settings=merged,
        design_sets=sets,
        soc_initial=float(soc),
        include_base=include_base,
    )


def _unique_cycles(specs: tuple[CycleSpec, ...]) -> tuple[CycleSpec, ...]:
    labels = [s.label for s in specs]
    repeated = sorted({label for label in labels if labels.count(label) > 1})
    if repeated:
        raise ValueError(
            f"study.cycles lists {repeated[0]!r} twice (names are "
            "case-insensitive, aliases count: wltc = WLTC3b)"
        )
    return specs


def load_study(path: str | Path) -> Study:
    """Read and validate a study config TOML file."""
    path = Path(path)
    data = read_toml_file(path, "study config")
    try:
        return study_from_dict(data, root=path.parent)
    except ValueError as exc:
        raise ValueError(f"study config {str(path)!r}: {exc}") from None
