"""Sweep execution: validate a study, take the store's lock, screen designs, build the
keyed work units, run them through joblib/loky or dask, and store one row per unit.

A work unit is (design, cycle, strategy) (:mod:`psfhv_opt.sweep.units`, keyed by
:mod:`psfhv_opt.sweep.keys`). It runs :func:`psfhv_opt.strategies.run_strategy` (or a
``module:function`` with the same signature) and becomes one row
(:mod:`psfhv_opt.sweep.worker`); the study is checked first
(:mod:`psfhv_opt.sweep.validate`) and the units run in parallel through
:mod:`psfhv_opt.sweep.backends`. The names of those modules are importable from here too.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

from psfhv_opt.sweep.backends import (
    BACKENDS,
    DEFAULT_TIMEOUT_S,
    SweepError,
    dask_results,
    loky_results,
)
from psfhv_opt.sweep.config import Study
from psfhv_opt.sweep.keys import canonical_json, cycle_sha256, file_sha256, stable_hash
from psfhv_opt.sweep.store import ResultStore
from psfhv_opt.sweep.units import (
    DESIGN_FIELDS,
    METRIC_KEYS,
    PERFORMANCE_KEYS,
    WorkUnit,
    build_units,
    design_rows,
    schema_columns,
    screen,
)
from psfhv_opt.sweep.validate import check_study
from psfhv_opt.sweep.worker import run_unit

__all__ = [
    "WorkUnit",
    "SweepSummary",
    "SweepError",
    "canonical_json",
    "stable_hash",
    "design_rows",
    "build_units",
    "check_study",
    "cycle_sha256",
    "file_sha256",
    "run_unit",
    "run_sweep",
    "schema_columns",
    "screen",
    "METRIC_KEYS",
    "PERFORMANCE_KEYS",
    "DESIGN_FIELDS",
    "BACKENDS",
    "DEFAULT_TIMEOUT_S",
]

_RETRY_KEEP = ("ok", "infeasible_design")  # statuses --retry-failed leaves alone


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
    not_ok: int = 0  # units of the study whose stored status is neither ok nor screened out
    wall_s: float = 0.0

    def line(self) -> str:
        extra = "".join(
            f", {name} {n}"
            for name, n in (("retried", self.retried), ("quarantined files", self.quarantined))
            if n
        )
        return (
            f"{self.total} units: done {self.done}, skipped {self.skipped}, "
            f"failed {self.failed}, infeasible {self.infeasible}{extra} "
            f"({self.wall_s:.1f} s)"
        )


def run_sweep(
    study: Study,
    out: str | Path,
    jobs: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
    progress: bool = True,
    compact: bool = True,
    retry_failed: bool = False,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    on_checked=None,
) -> SweepSummary:
    """Run every unit of ``study`` that ``out`` does not hold yet; returns the counts.

    The study is validated first (:func:`check_study`), then the store's single-writer
    lock is taken (:class:`~psfhv_opt.sweep.store.StoreLockedError` if another sweep has
    it), invalid store files are quarantined and the units run. ``retry_failed`` runs
    again the stored units whose status is neither ``ok`` nor ``infeasible_design``.
    ``timeout_s`` [s] (dask only) bounds the wait for a worker and for each next result.
    ``on_checked()``, if given, is called once the study has passed its checks, before the
    store directory is created (the CLI prints the warnings it held then).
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
    if (
        isinstance(timeout_s, bool)
        or not isinstance(timeout_s, (int, float))
        or not math.isfinite(timeout_s)
        or timeout_s <= 0
    ):
        raise ValueError(f"timeout = {timeout_s!r} s: must be a number > 0")
    if backend == "dask":
        from psfhv_opt.extras import require_extra

        require_extra("dask")  # before anything is written
    start = time.perf_counter()
    store = ResultStore(out)
    try:
        cycles = check_study(study)
    except ValueError as exc:
        raise ValueError(f"study {study.name!r}: {exc}") from None
    units = build_units(study, cycles)
    if on_checked is not None:
        on_checked()
    summary = SweepSummary(total=len(units))
    store.root.mkdir(parents=True, exist_ok=True)
    with store.lock():
        store.clean_temporaries()
        files_before = len(store.files())
        statuses = store.statuses(quarantine=True)
        summary.quarantined = files_before - len(store.files())
        store.finish_compaction()
        _write_manifest(study, store, units)
        if retry_failed:
            again = {
                u.key for u in units if u.key in statuses and statuses[u.key] not in _RETRY_KEEP
            }
            summary.retried = store.remove(again)
            statuses = {k: v for k, v in statuses.items() if k not in again}
        todo = []
        for unit in units:
            if unit.key in statuses:
                summary.skipped += 1
                summary.not_ok += statuses[unit.key] not in _RETRY_KEEP
            elif unit.screen_status != "ok":
                store.write_row(run_unit(unit))
                summary.infeasible += 1
            else:
                todo.append(unit)
        bar = tqdm(
            total=len(todo),
            desc=f"sweep {study.name}",
            unit="run",
            disable=not progress,
            smoothing=0.1,
        )
        try:
            if todo:
                results = (
                    loky_results(todo, jobs)
                    if backend == "loky"
                    else dask_results(todo, scheduler, float(timeout_s))
                )
                for row in results:
                    store.write_row(row)
                    if row["status"] == "ok":
                        summary.done += 1
                    else:
                        summary.failed += 1
                        summary.not_ok += 1
                    bar.update(1)
                    bar.set_postfix(failed=summary.failed, refresh=False)
        finally:
            bar.close()
        if compact:
            store.compact()
    summary.wall_s = time.perf_counter() - start
    return summary


def _write_manifest(study: Study, store: ResultStore, units: list[WorkUnit]) -> None:
    # unit_keys: the current study's units, so that the report leaves out stale rows
    store.write_manifest(
        {
            "name": study.name,
            "swept_fields": study.swept_fields,
            "cycles": [c.label for c in study.cycles],
            "strategies": list(study.strategies),
            "soc_initial": study.soc_initial,
            "unit_keys": sorted(u.key for u in units),
        }
    )
