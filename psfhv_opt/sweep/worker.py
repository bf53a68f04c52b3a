"""Running one work unit into its row, in the sweep's process or in a worker (loky or
dask): a failed unit is a row with status "error", never an exception."""

from __future__ import annotations

import functools
import math
import os
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from psfhv_opt.result import Status
from psfhv_opt.sweep.config import PERFORMANCE, CycleSpec
from psfhv_opt.sweep.keys import canonical_json, cycle_sha256
from psfhv_opt.sweep.units import METRIC_KEYS, WorkUnit
from psfhv_opt.sweep.validate import resolve_function

__all__ = ["run_unit", "base_row", "run_in_worker"]

_RESERVED = {"cycle", "strategy", "status", "message", "wall_s", "energy_mj"}


@functools.lru_cache(maxsize=16)
def _cycle(spec: CycleSpec):
    cycle = spec.load()
    return cycle, cycle_sha256(cycle)


def _resolve(strategy: str):
    if ":" not in strategy:
        from psfhv_opt.strategies import run_strategy

        return functools.partial(run_strategy, strategy)
    return resolve_function(strategy)


def _scalar(value):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    return None


def base_row(unit: WorkUnit) -> dict:
    from psfhv_opt import __version__

    row = {
        "key": unit.key,
        "design_id": unit.design_id,
        "design_set": unit.design_set,
        "cycle": unit.cycle.label,
        "cycle_sha256": unit.cycle_sha256,
        "strategy": unit.strategy,
        "settings_json": canonical_json(unit.settings),
        "overrides_json": canonical_json(unit.overrides),
        **unit.design_columns,
    }
    row.update({k: math.nan for k in METRIC_KEYS})
    row.update(
        status=unit.screen_status, message=unit.screen_message, wall_s=0.0, version=__version__
    )
    return row


def run_unit(unit: WorkUnit) -> dict:
    """Run one unit and return its row; never raises (failures become status 'error')."""
    row = base_row(unit)
    if unit.screen_status != "ok":
        return row
    start = time.perf_counter()
    if unit.strategy == PERFORMANCE:
        try:
            from psfhv_opt.performance import performance_metrics

            row.update(performance_metrics(unit.params, unit.soc_initial, **unit.settings))
        except Exception as exc:  # noqa: BLE001 - a failed unit is a result, the sweep goes on
            row.update(status=Status.ERROR.value, message=f"{type(exc).__name__}: {exc}")
        row["wall_s"] = time.perf_counter() - start
        return row
    try:
        cycle, content = _cycle(unit.cycle)
        if content != unit.cycle_sha256:  # edited since this process cached it: read again
            _cycle.cache_clear()
            cycle, content = _cycle(unit.cycle)
        if content != unit.cycle_sha256:
            raise ValueError(
                f"cycle {unit.cycle.label!r} changed on disk since the sweep "
                "started (its content hash differs); re-run the sweep"
            )
        solve = _resolve(unit.strategy)
        result = solve(unit.params, cycle, unit.soc_initial, progress=False, **unit.settings)
        summary = result.summary
        # a row is flat: the strategy's diagnostics sit beside the summary's columns
        for k, v in {**summary, **summary.get("diagnostics", {})}.items():
            if k in _RESERVED or _scalar(v) is None:
                continue
            row[k] = _scalar(v)
        energy = summary.get("energy_mj", {})
        row["energy_closure_residual_mj"] = float(energy.get("closure_residual", math.nan))
        status = summary.get("status")
        if status in tuple(Status):
            row.update(status=Status(status).value, message=str(summary.get("message", "")))
        else:
            row.update(
                status=Status.ERROR.value,
                message=f"{unit.strategy} returned the status {status!r}; a Result's "
                f"status is one of {', '.join(Status)}",
            )
    except Exception as exc:  # noqa: BLE001 - a failed unit is a result, the sweep goes on
        last = traceback.extract_tb(exc.__traceback__)[-1]
        row.update(
            status=Status.ERROR.value,
            message=f"{type(exc).__name__}: {exc} ({Path(last.filename).name}:{last.lineno})",
        )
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


def run_in_worker(unit: WorkUnit, parent_pid: int) -> dict:
    if os.getpid() != parent_pid:
        _watch_parent(parent_pid)
    return run_unit(unit)
