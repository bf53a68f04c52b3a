"""Sweep work units: the designs of a study (screened by the full-hybrid rule), the
(design, cycle, strategy) units with their keys, and the columns of a stored row.

The key of a unit is the SHA-256 of the canonical JSON of the full parameter set (with
the *content* of any engine map or spin-loss file it names), the *content* of the cycle
(time, speed and grade samples), the strategy, its settings and the initial SOC.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from psfhv_opt import kinematics
from psfhv_opt.params import DESIGN_PARAMETERS, PSFHV
from psfhv_opt.sweep.config import NO_CYCLE, PERFORMANCE, CycleSpec, Study
from psfhv_opt.sweep.design_sets import SECTIONS, apply_design, canonical_field
from psfhv_opt.sweep.keys import canonical_json, cycle_sha256, file_sha256, stable_hash

__all__ = [
    "WorkUnit",
    "schema_columns",
    "screen",
    "design_rows",
    "build_units",
    "METRIC_KEYS",
    "PERFORMANCE_KEYS",
    "DESIGN_FIELDS",
]

#: The design parameters by their registry names (psfhv_opt.params.DESIGN_PARAMETERS): a
#: swept name is one of these or any other ``section.field``.
DESIGN_FIELDS = tuple(DESIGN_PARAMETERS)
#: Summary entries every strategy row carries (NaN where a run gives none).
METRIC_KEYS = (
    "fuel_g",
    "fuel_l",
    "fuel_economy_km_per_l",
    "fuel_l_per_100km",
    "distance_km",
    "duration_s",
    "soc_initial",
    "soc_final",
    "engine_on_fraction",
    "energy_closure_residual_mj",
)
#: What the ``performance`` rows report (psfhv_opt.performance.performance_metrics).
PERFORMANCE_KEYS = (
    "time_0_100_kmh_s",
    "time_0_160_kmh_s",
    "top_speed_kmh",
    "gradeability_pct_at_15kmh",
)
_IDENTITY = (
    "key",
    "design_id",
    "design_set",
    "cycle",
    "cycle_sha256",
    "strategy",
    "settings_json",
    "overrides_json",
)
_MAP_FILES = (("engine", "fuel_map_csv"), ("flywheel", "spin_loss_csv"))


def _column_name(section: str, name: str) -> str:
    return name if section == "design" else f"{section}.{name}"


def _param_columns() -> list[tuple[str, str]]:
    base = PSFHV()
    out = []
    for section in SECTIONS:
        for f in dataclasses.fields(getattr(base, section)):
            default = getattr(getattr(base, section), f.name)
            kind = "string" if isinstance(default, (str, tuple)) else "double"
            out.append((_column_name(section, f.name), kind))
    return out


def schema_columns() -> list[tuple[str, str]]:
    """(name, "string" | "double") of every column of a row, in order."""
    return (
        [(c, "string") for c in _IDENTITY]
        + _param_columns()
        + [("n_engine_neutral", "double"), ("n_flywheel_neutral", "double")]
        + [(m, "double") for m in METRIC_KEYS + PERFORMANCE_KEYS]
        + [
            ("status", "string"),
            ("message", "string"),
            ("wall_s", "double"),
            ("version", "string"),
            ("extra_json", "string"),
        ]
    )


@dataclass(frozen=True)
class WorkUnit:
    """One (design, cycle, strategy) run, with everything a worker needs (picklable)."""

    key: str
    design_id: str
    design_set: str
    overrides: dict
    params: PSFHV | None  # None for a design that failed screening
    cycle: CycleSpec
    strategy: str
    settings: dict
    soc_initial: float
    screen_status: str  # "ok", or "infeasible_design" with screen_message as the reason
    screen_message: str
    design_columns: dict  # design fields, overrides and mode points for the row
    cycle_sha256: str = ""  # of the cycle's samples; "" for cycle-independent units


def _cell(value):
    return canonical_json(list(value)) if isinstance(value, (tuple, list)) else value


def _design_columns(params: PSFHV | None, overrides: dict, base: PSFHV) -> dict:
    source = params if params is not None else base
    cols = {}
    for section in SECTIONS:
        part = getattr(source, section)
        for f in dataclasses.fields(part):
            cols[_column_name(section, f.name)] = _cell(getattr(part, f.name))
    for name, value in overrides.items():
        section, field_name = canonical_field(name).split(".")
        cols[_column_name(section, field_name)] = _cell(value)
    d = source.design
    if params is not None:
        cols["n_engine_neutral"], cols["n_flywheel_neutral"] = kinematics.mode_points(
            d.k1, d.k2, d.k3
        )
    else:
        cols["n_engine_neutral"] = cols["n_flywheel_neutral"] = math.nan
    return cols


def _identity(params: PSFHV, file_hashes: dict) -> dict:
    """``params.to_dict()`` with each map-file path replaced by the hash of its content."""
    data = params.to_dict()
    for section, key in _MAP_FILES:
        path = data[section][key]
        if path:
            if path not in file_hashes:
                file_hashes[path] = file_sha256(path)
            data[section][key] = f"sha256:{file_hashes[path]}"
    return data


def screen(base: PSFHV, overrides: dict) -> tuple[PSFHV | None, str, str]:
    """(params or None, status, reason): build the variant and apply the full-hybrid rule."""
    try:
        params = apply_design(base, overrides)
    except (ValueError, TypeError) as exc:
        return None, "infeasible_design", f"invalid parameters: {exc}"
    ok, reason = kinematics.design_feasibility(params.design)
    return (params, "ok", reason) if ok else (params, "infeasible_design", reason)


def design_rows(
    study: Study, file_hashes: dict | None = None
) -> list[tuple[str, dict, PSFHV | None, str, str, str, dict]]:
    """(set, overrides, params, status, reason, design_id, identity) per distinct design."""
    file_hashes = {} if file_hashes is None else file_hashes
    out, seen = [], set()
    for set_name, overrides in study.designs():
        params, status, reason = screen(study.base, overrides)
        identity = (
            _identity(params, file_hashes)
            if params is not None
            else {"base": _identity(study.base, file_hashes), "overrides": overrides}
        )
        design_id = stable_hash(identity, 16)
        if design_id in seen:
            continue
        seen.add(design_id)
        out.append((set_name, overrides, params, status, reason, design_id, identity))
    return out


def build_units(study: Study, cycles: dict | None = None) -> list[WorkUnit]:
    """Every work unit of a study, infeasible designs included (they run nothing).

    ``cycles`` maps each of the study's CycleSpecs to its loaded DriveCycle (loaded here
    if not given); their content goes into the keys.
    """
    cycles = {spec: spec.load() for spec in study.cycles} if cycles is None else cycles
    hashes = {spec: cycle_sha256(cycle) for spec, cycle in cycles.items()}
    units = []
    for set_name, overrides, params, status, reason, design_id, identity in design_rows(study):
        pairs = [(c, s) for c in study.cycles for s in study.strategies if s != PERFORMANCE]
        if PERFORMANCE in study.strategies:
            pairs.append((NO_CYCLE, PERFORMANCE))
        columns = _design_columns(params, overrides, study.base)
        for cycle, strategy in pairs:
            settings = dict(study.settings.get(strategy, {}))
            content = hashes.get(cycle, "")
            key = stable_hash(
                {
                    "params": identity,
                    "cycle": {"sha256": content or None},
                    "strategy": strategy,
                    "settings": settings,
                    "soc_initial": study.soc_initial,
                }
            )
            units.append(
                WorkUnit(
                    key,
                    design_id,
                    set_name,
                    dict(overrides),
                    params,
                    cycle,
                    strategy,
                    settings,
                    study.soc_initial,
                    status,
                    reason,
                    columns,
                    content,
                )
            )
    return units
