"""Sweep execution: validate a study, screen designs, build keyed work units, run them
through joblib/loky or dask, and store one row per unit.

A work unit is (design, cycle, strategy). It runs
:func:`psfhv_opt.strategies.run_strategy` (or a ``module:function`` with the same
signature) and becomes one row. The key of a unit is the SHA-256 of the canonical JSON of
the full parameter set (with the *content* of any engine map or spin-loss file it names),
the *content* of the cycle (time, speed and grade samples), the strategy, its settings
and the initial SOC, so the same work is recognised across runs, machines and design
sets, and an edited cycle or map file runs again.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import json
import math
import os
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt.params import PSFHV
from psfhv_opt.sweep.config import NO_CYCLE, PERFORMANCE, CycleSpec, Study
from psfhv_opt.sweep.design_sets import SECTIONS, apply_design, canonical_field
from psfhv_opt.sweep.store import ResultStore

__all__ = ["WorkUnit", "SweepSummary", "SweepError", "canonical_json", "stable_hash",
           "design_rows", "build_units", "check_study", "cycle_sha256", "file_sha256",
           "run_unit", "run_sweep", "schema_columns", "METRIC_KEYS", "PERFORMANCE_KEYS",
           "DESIGN_FIELDS", "BACKENDS", "DEFAULT_TIMEOUT_S"]

BACKENDS = ("loky", "dask")
DESIGN_FIELDS = tuple(f.name for f in dataclasses.fields(PSFHV().design))
#: Summary entries every strategy row carries (NaN where a run gives none).
METRIC_KEYS = ("fuel_g", "fuel_l", "fuel_economy_km_per_l", "fuel_l_per_100km", "distance_km",
               "duration_s", "soc_initial", "soc_final", "engine_on_fraction",
               "energy_closure_residual_mj")
#: What the ``performance`` rows report (psfhv_opt.performance.performance_metrics).
PERFORMANCE_KEYS = ("time_0_100_kmh_s", "time_0_160_kmh_s", "top_speed_kmh",
                    "gradeability_pct_at_15kmh")
#: dask: how long the sweep waits for a worker, or for any unit to finish [s].
DEFAULT_TIMEOUT_S = 600.0
_IDENTITY = ("key", "design_id", "design_set", "cycle", "cycle_sha256", "strategy",
             "settings_json", "overrides_json")
_RESERVED = {"cycle", "strategy", "status", "message", "wall_s", "energy_mj"}
_RETRY_KEEP = ("ok", "infeasible_design")  # statuses --retry-failed leaves alone
_MAP_FILES = (("engine", "fuel_map_csv"), ("flywheel", "spin_loss_csv"))


class SweepError(ValueError):
    """A sweep cannot run or go on (no dask scheduler or worker, a stalled cluster)."""


def canonical_json(value) -> str:
    """JSON with sorted keys, no whitespace and floats in repr form (a stable text)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True,
                      default=lambda v: v.item() if isinstance(v, np.generic) else list(v))


def stable_hash(value, length: int = 24) -> str:
    """Hex SHA-256 prefix of :func:`canonical_json` of ``value``."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()[:length]


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes; ValueError if it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise ValueError(f"cannot read {str(path)!r} ({exc.strerror})") from None


def cycle_sha256(cycle) -> str:
    """Hex SHA-256 of a cycle's samples (time, speed, grade as little-endian float64)."""
    digest = hashlib.sha256()
    for values in (cycle.time_s, cycle.speed_mps, cycle.grade_percent):
        digest.update(np.ascontiguousarray(values, dtype="<f8").tobytes())
    return digest.hexdigest()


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
    return ([(c, "string") for c in _IDENTITY] + _param_columns()
            + [("n_engine_neutral", "double"), ("n_flywheel_neutral", "double")]
            + [(m, "double") for m in METRIC_KEYS + PERFORMANCE_KEYS]
            + [("status", "string"), ("message", "string"), ("wall_s", "double"),
               ("version", "string"), ("extra_json", "string")])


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
        cols["n_engine_neutral"], cols["n_flywheel_neutral"] = kinematics.mode_points(d.k1, d.k2, d.k3)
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


def design_rows(study: Study, file_hashes: dict | None = None) \
        -> list[tuple[str, dict, PSFHV | None, str, str, str, dict]]:
    """(set, overrides, params, status, reason, design_id, identity) per distinct design."""
    file_hashes = {} if file_hashes is None else file_hashes
    out, seen = [], set()
    for set_name, overrides in study.designs():
        params, status, reason = screen(study.base, overrides)
        identity = _identity(params, file_hashes) if params is not None else \
            {"base": _identity(study.base, file_hashes), "overrides": overrides}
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
            key = stable_hash({"params": identity, "cycle": {"sha256": content or None},
                               "strategy": strategy, "settings": settings,
                               "soc_initial": study.soc_initial})
            units.append(WorkUnit(key, design_id, set_name, dict(overrides), params, cycle,
                                  strategy, settings, study.soc_initial, status, reason,
                                  columns, content))
    return units


def _resolve_function(strategy: str):
    module_name, _, func_name = strategy.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"strategy {strategy!r}: cannot import {module_name!r} ({exc})") from None
    solve = getattr(module, func_name, None)
    if not callable(solve):
        raise ValueError(f"strategy {strategy!r}: module {module_name!r} has no function "
                         f"{func_name!r}")
    return solve


def check_study(study: Study) -> dict:
    """Validate everything a study will use before any unit runs; returns the loaded
    cycles (CycleSpec -> DriveCycle).

    Every cycle is loaded (and checked against the size limit); every strategy is
    resolved, and its options are checked by name and by a probe run on each cycle's
    first two steps with the first design that passes the screen (see
    :func:`psfhv_opt.checks.check_strategy_options`). ValueError names the problem.
    """
    from psfhv_opt.checks import check_strategy_options
    from psfhv_opt.cycles import check_cycle_size

    cycles = {}
    for index, spec in enumerate(study.cycles):
        try:
            cycle = spec.load()
            check_cycle_size(cycle)
        except ValueError as exc:
            raise ValueError(f"study.cycles[{index}] = {spec.label!r}: {exc}") from None
        cycles[spec] = cycle
    probe_params = next((params for _, _, params, status, *_ in design_rows(study)
                         if status == "ok"), None)
    for name in study.strategies:
        settings = dict(study.settings.get(name, {}))
        where = f"[strategy.{name}]" if settings else f"strategy {name!r}"
        if name == PERFORMANCE:
            from psfhv_opt.performance import performance_metrics

            _check_performance(where, performance_metrics, probe_params, study.soc_initial,
                               settings)
            continue
        solve = _resolve_function(name) if ":" in name else None
        if probe_params is None:
            continue
        for spec, cycle in cycles.items():
            try:
                check_strategy_options(name, probe_params, cycle, study.soc_initial, settings,
                                       solve=solve)
            except ValueError as exc:
                raise ValueError(f"{where} on cycle {spec.label!r}: {exc}") from None
    return cycles


def _check_performance(where: str, metrics, params, soc_initial: float, settings: dict) -> None:
    import inspect

    allowed = [n for n, p in inspect.signature(metrics).parameters.items()
               if p.kind is p.KEYWORD_ONLY]
    unknown = sorted(set(settings) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown option(s) {unknown}; allowed: {', '.join(allowed)}")
    if params is not None:
        try:
            metrics(params, soc_initial, **settings)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{where}: {str(exc).splitlines()[0]}") from None


@functools.lru_cache(maxsize=16)
def _cycle(spec: CycleSpec):
    cycle = spec.load()
    return cycle, cycle_sha256(cycle)


def _resolve(strategy: str):
    if ":" not in strategy:
        from psfhv_opt.strategies import run_strategy

        return functools.partial(run_strategy, strategy)
    return _resolve_function(strategy)


def _scalar(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    return None


def _base_row(unit: WorkUnit) -> dict:
    from psfhv_opt import __version__

    row = {"key": unit.key, "design_id": unit.design_id, "design_set": unit.design_set,
           "cycle": unit.cycle.label, "cycle_sha256": unit.cycle_sha256,
           "strategy": unit.strategy,
           "settings_json": canonical_json(unit.settings),
           "overrides_json": canonical_json(unit.overrides),
           **unit.design_columns}
    row.update({k: math.nan for k in METRIC_KEYS})
    row.update(status=unit.screen_status, message=unit.screen_message, wall_s=0.0,
               version=__version__)
    return row


def run_unit(unit: WorkUnit) -> dict:
    """Run one unit and return its row; never raises (failures become status 'error')."""
    row = _base_row(unit)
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
        cycle, content = _cycle(unit.cycle)
        if content != unit.cycle_sha256:
            raise ValueError(f"cycle {unit.cycle.label!r} changed on disk since the sweep "
                             "started (its content hash differs); re-run the sweep")
        solve = _resolve(unit.strategy)
        result = solve(unit.params, cycle, unit.soc_initial, progress=False, **unit.settings)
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


def _watch_parent(parent_pid: int) -> None:
    """In a worker process: exit as soon as the sweep process that started it is gone."""
    name = f"psfhv-opt-parent-watch-{parent_pid}"
    if any(t.name == name for t in threading.enumerate()):
        return

    def watch() -> None:
        # a dead parent re-parents this process, so getppid() changes; a SIGKILLed sweep
        # cannot tell its loky workers to stop, and they would finish their queue
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name=name, daemon=True).start()


def _run_in_worker(unit: WorkUnit, parent_pid: int) -> dict:
    if os.getpid() != parent_pid:
        _watch_parent(parent_pid)
    return run_unit(unit)


@dataclass
class SweepSummary:
    """Counts of one sweep invocation (units, i.e. design x cycle x strategy rows)."""

    total: int = 0
    done: int = 0  # run now, status ok
    failed: int = 0  # run now, status not ok (error, infeasible trajectory, ...)
    infeasible: int = 0  # written now for designs that failed the screen
    skipped: int = 0  # already in the store
    retried: int = 0  # stored with a status other than ok, removed and run again
    quarantined: int = 0  # store files that failed validation, moved aside
    wall_s: float = 0.0

    def line(self) -> str:
        extra = "".join(f", {name} {n}" for name, n in (("retried", self.retried),
                                                          ("quarantined files", self.quarantined))
                        if n)
        return (f"{self.total} units: done {self.done}, skipped {self.skipped}, "
                f"failed {self.failed}, infeasible {self.infeasible}{extra} "
                f"({self.wall_s:.1f} s)")


def _loky_results(units: list[WorkUnit], jobs: int):
    from joblib import Parallel, delayed, parallel_config

    parent = os.getpid()
    calls = (delayed(_run_in_worker)(u, parent) for u in units)
    with parallel_config(backend="loky", n_jobs=jobs):
        yield from Parallel(return_as="generator_unordered", batch_size=1)(calls)


def _dask_results(units: list[WorkUnit], scheduler: str, timeout_s: float):
    try:
        from distributed import Client, wait
    except ImportError:
        raise SweepError("--backend dask needs the dask extra: pip install "
                         "'psfhv-opt[dask]'") from None
    connect_s = min(timeout_s, 30.0)
    try:
        client = Client(scheduler, timeout=connect_s)
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"cannot reach the dask scheduler at {scheduler} within "
                         f"{connect_s:g} s ({type(exc).__name__}); is `dask scheduler` "
                         "running there?") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except (TimeoutError, OSError):
            raise SweepError(f"no dask worker connected to {scheduler} within {timeout_s:g} s "
                             f"(start one: dask worker {scheduler})") from None
        futures = {client.submit(run_unit, unit, key=f"psfhv-unit-{unit.key}", pure=False): unit
                   for unit in units}
        pending = set(futures)
        while pending:
            try:
                done, pending = wait(pending, timeout=timeout_s, return_when="FIRST_COMPLETED")
            except TimeoutError:
                workers = len(client.scheduler_info().get("workers", {}))
                raise SweepError(
                    f"no unit finished within {timeout_s:g} s ({len(pending)} pending, "
                    f"{workers} dask worker(s) connected to {scheduler}); the rows written so "
                    "far are kept: re-run the sweep to resume (--timeout S waits longer)") \
                    from None
            for future in done:
                try:
                    yield future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the unit is a row
                    row = _base_row(futures[future])
                    row.update(status="error",
                               message=f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
                    yield row


def run_sweep(study: Study, out: str | Path, jobs: int = 1, backend: str = "loky",
              scheduler: str | None = None, progress: bool = True, compact: bool = True,
              retry_failed: bool = False, timeout_s: float = DEFAULT_TIMEOUT_S) -> SweepSummary:
    """Run every unit of ``study`` that ``out`` does not hold yet; returns the counts.

    The study is validated first (:func:`check_study`), then the store's single-writer
    lock is taken (:class:`~psfhv_opt.sweep.store.StoreLockedError` if another sweep has
    it), invalid store files are quarantined and the units run. ``retry_failed`` runs
    again the stored units whose status is neither ``ok`` nor ``infeasible_design``.
    ``timeout_s`` [s] (dask only) bounds the wait for a worker and for each next result.
    """
    from tqdm.auto import tqdm

    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r}: allowed values are {', '.join(BACKENDS)}")
    if backend == "dask" and not scheduler:
        raise ValueError("backend = 'dask' needs a scheduler address (e.g. tcp://host:8786)")
    if backend == "loky" and scheduler:
        raise ValueError(f"scheduler = {scheduler!r} applies to backend 'dask', not 'loky'")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs = {jobs!r}: must be an integer >= 1")
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or \
            not math.isfinite(timeout_s) or timeout_s <= 0:
        raise ValueError(f"timeout = {timeout_s!r} s: must be a number > 0")
    start = time.perf_counter()
    store = ResultStore(out)
    try:
        cycles = check_study(study)
    except ValueError as exc:
        raise ValueError(f"study {study.name!r}: {exc}") from None
    units = build_units(study, cycles)
    summary = SweepSummary(total=len(units))
    store.root.mkdir(parents=True, exist_ok=True)
    with store.lock():
        store.clean_temporaries()
        files_before = len(store.files())
        statuses = store.statuses(quarantine=True)
        summary.quarantined = files_before - len(store.files())
        store.finish_compaction()
        _write_manifest(study, store)
        if retry_failed:
            again = {u.key for u in units
                     if u.key in statuses and statuses[u.key] not in _RETRY_KEEP}
            summary.retried = store.remove(again)
            statuses = {k: v for k, v in statuses.items() if k not in again}
        todo = []
        for unit in units:
            if unit.key in statuses:
                summary.skipped += 1
            elif unit.screen_status != "ok":
                store.write_row(run_unit(unit))
                summary.infeasible += 1
            else:
                todo.append(unit)
        bar = tqdm(total=len(todo), desc=f"sweep {study.name}", unit="run",
                   disable=not progress, smoothing=0.1)
        try:
            if todo:
                results = (_loky_results(todo, jobs) if backend == "loky"
                           else _dask_results(todo, scheduler, float(timeout_s)))
                for row in results:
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


def _write_manifest(study: Study, store: ResultStore) -> None:
    store.write_manifest({"name": study.name, "swept_fields": study.swept_fields,
                          "cycles": [c.label for c in study.cycles],
                          "strategies": list(study.strategies),
                          "soc_initial": study.soc_initial})
