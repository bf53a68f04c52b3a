"""Sweep execution: screen designs, build keyed work units, run them through joblib, store rows.

A work unit is (design, cycle, strategy). It runs
:func:`psfhv_opt.strategies.run_strategy` (or a ``module:function`` with the same
signature) and becomes one tidy row. The key of a unit is the SHA-256 of the canonical
JSON of the full parameter set, the cycle, the strategy, its settings and the initial SOC,
so the same work is recognised across runs, machines and design sets.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import json
import math
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt.params import PSFHV
from psfhv_opt.sweep.config import NO_CYCLE, PERFORMANCE, CycleSpec, Study
from psfhv_opt.sweep.design_sets import apply_design, canonical_field
from psfhv_opt.sweep.store import ResultStore

__all__ = ["WorkUnit", "SweepSummary", "canonical_json", "stable_hash", "design_rows",
           "build_units", "run_unit", "run_sweep", "METRIC_KEYS", "DESIGN_FIELDS", "BACKENDS"]

BACKENDS = ("loky", "dask")
DESIGN_FIELDS = tuple(f.name for f in dataclasses.fields(PSFHV().design))
#: Summary entries every strategy row carries (NaN where a run gives none).
METRIC_KEYS = ("fuel_g", "fuel_l", "fuel_economy_km_per_l", "fuel_l_per_100km", "distance_km",
               "duration_s", "soc_initial", "soc_final", "engine_on_fraction",
               "energy_closure_residual_mj")
_RESERVED = {"cycle", "strategy", "status", "message", "wall_s", "energy_mj"}


def canonical_json(value) -> str:
    """JSON with sorted keys, no whitespace and floats in repr form (a stable text)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True,
                      default=lambda v: v.item() if isinstance(v, np.generic) else list(v))


def stable_hash(value, length: int = 24) -> str:
    """Hex SHA-256 prefix of :func:`canonical_json` of ``value``."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()[:length]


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


def _design_columns(params: PSFHV | None, overrides: dict, base: PSFHV,
                    swept: list[str]) -> dict:
    source = params if params is not None else base
    cols = {name: getattr(source.design, name) for name in DESIGN_FIELDS}
    for name in swept:
        if name not in cols:
            section, field_name = canonical_field(name).split(".")
            cols[name] = getattr(getattr(source, section), field_name)
    cols.update(overrides)
    d = source.design
    if params is not None:
        cols["n_engine_neutral"], cols["n_flywheel_neutral"] = kinematics.mode_points(d.k1, d.k2, d.k3)
    else:
        cols["n_engine_neutral"] = cols["n_flywheel_neutral"] = math.nan
    return cols


def screen(base: PSFHV, overrides: dict) -> tuple[PSFHV | None, str, str]:
    """(params or None, status, reason): build the variant and apply the full-hybrid rule."""
    try:
        params = apply_design(base, overrides)
    except (ValueError, TypeError) as exc:
        return None, "infeasible_design", f"invalid parameters: {exc}"
    ok, reason = kinematics.design_feasibility(params.design)
    return (params, "ok", reason) if ok else (params, "infeasible_design", reason)


def design_rows(study: Study) -> list[tuple[str, dict, PSFHV | None, str, str, str]]:
    """(set, overrides, params, status, reason, design_id) per distinct design."""
    out, seen = [], set()
    for set_name, overrides in study.designs():
        params, status, reason = screen(study.base, overrides)
        identity = params.to_dict() if params is not None else \
            {"base": study.base.to_dict(), "overrides": overrides}
        design_id = stable_hash(identity, 16)
        if design_id in seen:
            continue
        seen.add(design_id)
        out.append((set_name, overrides, params, status, reason, design_id))
    return out


def build_units(study: Study) -> list[WorkUnit]:
    """Every work unit of a study, infeasible designs included (they run nothing)."""
    units, swept = [], study.swept_fields
    for set_name, overrides, params, status, reason, design_id in design_rows(study):
        identity = params.to_dict() if params is not None else \
            {"base": study.base.to_dict(), "overrides": overrides}
        pairs = [(c, s) for c in study.cycles for s in study.strategies if s != PERFORMANCE]
        if PERFORMANCE in study.strategies:
            pairs.append((NO_CYCLE, PERFORMANCE))
        for cycle, strategy in pairs:
            settings = dict(study.settings.get(strategy, {}))
            key = stable_hash({"params": identity,
                               "cycle": cycle.to_dict(),
                               "strategy": strategy, "settings": settings,
                               "soc_initial": study.soc_initial})
            units.append(WorkUnit(key, design_id, set_name, dict(overrides), params, cycle,
                                  strategy, settings, study.soc_initial, status, reason,
                                  _design_columns(params, overrides, study.base, swept)))
    return units


@functools.lru_cache(maxsize=16)
def _cycle(spec: CycleSpec):
    return spec.load()


def _resolve(strategy: str):
    if ":" not in strategy:
        from psfhv_opt.strategies import run_strategy

        return functools.partial(run_strategy, strategy)
    module_name, _, func_name = strategy.partition(":")
    return getattr(importlib.import_module(module_name), func_name)


def _scalar(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    return None


def run_unit(unit: WorkUnit) -> dict:
    """Run one unit and return its row; never raises (failures become status 'error')."""
    from psfhv_opt import __version__

    row = {"key": unit.key, "design_id": unit.design_id, "design_set": unit.design_set,
           "cycle": unit.cycle.label,
           "strategy": unit.strategy,
           "settings_json": canonical_json(unit.settings),
           "overrides_json": canonical_json(unit.overrides),
           **unit.design_columns}
    row.update({k: math.nan for k in METRIC_KEYS})
    row.update(status=unit.screen_status, message=unit.screen_message, wall_s=0.0,
               version=__version__)
    if unit.screen_status != "ok":
        return row
    start = time.perf_counter()
    if unit.strategy == PERFORMANCE:
        try:
            from psfhv_opt.performance import performance_metrics

            row.update(performance_metrics(unit.params, unit.soc_initial, **unit.settings))
        except Exception as exc:  # noqa: BLE001 - a failed unit is a result, the sweep goes on
            row.update(status="error", message=f"{type(exc).__name__}: {exc}")
        row["wall_s"] = time.perf_counter() - start
        return row
    try:
        solve = _resolve(unit.strategy)
        result = solve(unit.params, _cycle(unit.cycle), unit.soc_initial, progress=False,
                       **unit.settings)
        summary = result.summary
        for k, v in summary.items():
            if k in _RESERVED or _scalar(v) is None:
                continue
            row[k] = _scalar(v)
        energy = summary.get("energy_mj", {})
        row["energy_closure_residual_mj"] = float(energy.get("closure_residual", math.nan))
        row.update(status=str(summary.get("status", "unknown")),
                   message=str(summary.get("message", "")))
    except Exception as exc:  # noqa: BLE001 - a failed unit is a result, the sweep goes on
        last = traceback.extract_tb(exc.__traceback__)[-1]
        row.update(status="error",
                   message=f"{type(exc).__name__}: {exc} ({Path(last.filename).name}:{last.lineno})")
    row["wall_s"] = time.perf_counter() - start
    return row


@dataclass
class SweepSummary:
    """Counts of one sweep invocation (units, i.e. design x cycle x strategy rows)."""

    total: int = 0
    done: int = 0  # run now, status ok
    failed: int = 0  # run now, status not ok (error, infeasible trajectory, ...)
    infeasible: int = 0  # written now for designs that failed the screen
    skipped: int = 0  # already in the store
    wall_s: float = 0.0

    def line(self) -> str:
        return (f"{self.total} units: done {self.done}, skipped {self.skipped}, "
                f"failed {self.failed}, infeasible {self.infeasible} ({self.wall_s:.1f} s)")


def _parallel_results(units: list[WorkUnit], jobs: int, backend: str, scheduler: str | None):
    from joblib import Parallel, delayed, parallel_config

    calls = (delayed(run_unit)(u) for u in units)
    if backend == "loky":
        with parallel_config(backend="loky", n_jobs=jobs):
            yield from Parallel(return_as="generator_unordered", batch_size=1)(calls)
        return
    from dask.distributed import Client

    with Client(scheduler) as client:  # noqa: F841 - joblib's dask backend finds it
        with parallel_config(backend="dask", n_jobs=-1):
            yield from Parallel(return_as="generator_unordered", batch_size=1)(calls)


def run_sweep(study: Study, out: str | Path, jobs: int = 1, backend: str = "loky",
              scheduler: str | None = None, progress: bool = True,
              compact: bool = True) -> SweepSummary:
    """Run every unit of ``study`` that ``out`` does not hold yet; returns the counts."""
    from tqdm.auto import tqdm

    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r}: allowed values are {', '.join(BACKENDS)}")
    if backend == "dask" and not scheduler:
        raise ValueError("backend = 'dask' needs a scheduler address (e.g. tcp://host:8786)")
    if backend == "loky" and scheduler:
        raise ValueError(f"scheduler = {scheduler!r} applies to backend 'dask', not 'loky'")
    if not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs = {jobs!r}: must be an integer >= 1")
    start = time.perf_counter()
    store = ResultStore(out)
    store.clean_temporaries()
    _write_manifest(study, Path(out))
    units = build_units(study)
    present = store.keys()
    summary = SweepSummary(total=len(units))
    todo = []
    for unit in units:
        if unit.key in present:
            summary.skipped += 1
        elif unit.screen_status != "ok":
            store.write_row(run_unit(unit))
            summary.infeasible += 1
        else:
            todo.append(unit)
    bar = tqdm(total=len(todo), desc=f"sweep {study.name}", unit="run", disable=not progress,
               smoothing=0.1)
    try:
        for row in _parallel_results(todo, jobs, backend, scheduler) if todo else ():
            store.write_row(row)
            if row["status"] == "ok":
                summary.done += 1
            else:
                summary.failed += 1
            bar.update(1)
            bar.set_postfix(failed=summary.failed, refresh=False)
    finally:
        bar.close()
    if compact:
        store.compact()
    summary.wall_s = time.perf_counter() - start
    return summary


def _write_manifest(study: Study, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    manifest = {"name": study.name, "swept_fields": study.swept_fields,
                "cycles": [c.label for c in study.cycles], "strategies": list(study.strategies),
                "soc_initial": study.soc_initial}
    tmp = out / ".tmp-manifest.json"
    tmp.write_text(json.dumps(manifest, indent=2))
    tmp.replace(out / "manifest.json")
