"""The two ways a sweep runs its units in parallel: joblib/loky processes on this machine,
or a dask.distributed cluster; each yields the rows as the units finish."""

from __future__ import annotations

import os

from psfhv_opt.sweep.units import WorkUnit
from psfhv_opt.sweep.worker import base_row, run_in_worker, run_unit

__all__ = ["BACKENDS", "DEFAULT_TIMEOUT_S", "SweepError", "loky_results", "dask_results"]

BACKENDS = ("loky", "dask")
#: dask: how long the sweep waits for a worker, or for any unit to finish [s].
DEFAULT_TIMEOUT_S = 600.0


class SweepError(ValueError):
    """A sweep cannot run or go on (no dask scheduler or worker, a stalled cluster)."""


def loky_results(units: list[WorkUnit], jobs: int):
    from joblib import Parallel, delayed, parallel_config

    parent = os.getpid()
    calls = (delayed(run_in_worker)(u, parent) for u in units)
    with parallel_config(backend="loky", n_jobs=jobs):
        yield from Parallel(return_as="generator_unordered", batch_size=1)(calls)


def dask_results(units: list[WorkUnit], scheduler: str, timeout_s: float):
    from psfhv_opt.extras import require_extra

    require_extra("dask")  # checked by run_sweep before anything is written
    from distributed import Client, wait

    connect_s = min(timeout_s, 30.0)
    try:
        client = Client(scheduler, timeout=connect_s)
    except (OSError, TimeoutError) as exc:
        raise SweepError(
            f"cannot reach the dask scheduler at {scheduler} within "
            f"{connect_s:g} s ({type(exc).__name__}); is `dask scheduler` "
            "running there?"
        ) from None
    with client:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except (TimeoutError, OSError):
            raise SweepError(
                f"no dask worker connected to {scheduler} within {timeout_s:g} s "
                f"(start one: dask worker {scheduler})"
            ) from None
        futures = {
            client.submit(run_unit, unit, key=f"psfhv-unit-{unit.key}", pure=False): unit
            for unit in units
        }
        pending = set(futures)
        while pending:
            try:
                done, pending = wait(pending, timeout=timeout_s, return_when="FIRST_COMPLETED")
            except TimeoutError:
                workers = len(client.scheduler_info().get("workers", {}))
                raise SweepError(
                    f"no unit finished within {timeout_s:g} s ({len(pending)} pending, "
                    f"{workers} dask worker(s) connected to {scheduler}); the rows written so "
                    "far are kept: re-run the sweep to resume (--timeout S waits longer)"
                ) from None
            for future in done:
                try:
                    yield future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the unit is a row
                    row = base_row(futures[future])
                    row.update(
                        status="error", message=f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
                    )
                    yield row
