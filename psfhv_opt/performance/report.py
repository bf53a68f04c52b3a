"""Reports of the performance analyses: acceleration runs over initial SOC, the CLI's
JSON report and the per-design metrics of the sweeps."""

from __future__ import annotations

import math

import pandas as pd

from psfhv_opt.params import PSFHV
from psfhv_opt.performance.common import check_soc
from psfhv_opt.performance.drivability import gradeability, top_speed
from psfhv_opt.performance.launch import AccelerationRun, acceleration_run

__all__ = ["acceleration_sweep", "performance_report", "performance_metrics"]


def acceleration_sweep(
    params: PSFHV, socs=(0.0, 0.5, 1.0), progress: bool = False, **options
) -> tuple[pd.DataFrame, dict[float, AccelerationRun]]:
    """Run :func:`acceleration_run` for each initial SOC; returns (summary table, runs)."""
    socs = [float(s) for s in check_soc("socs", socs).ravel()]
    runs = {}
    iterator = socs
    if progress:
        from tqdm import tqdm

        iterator = tqdm(socs, desc="acceleration runs", unit="run")
    for soc in iterator:
        runs[soc] = acceleration_run(params, soc, **options)
    table = pd.DataFrame([run.summary for run in runs.values()])
    return table, runs


def performance_report(
    params: PSFHV,
    socs=(0.0, 0.5, 1.0),
    progress: bool = False,
    table: pd.DataFrame | None = None,
    **options,
) -> dict:
    """Top speed, gradeability at 15 km/h (min of the powertrain's steady grade and the tyre
    adhesion limit, and which one limits) and 0-100 / 0-160 km/h times (the CLI's JSON).

    ``table`` reuses an :func:`acceleration_sweep` table instead of running the sweep.
    Unbounded values (inf) are reported as None.
    """
    top = top_speed(params)
    grade = gradeability(params, 15.0)
    if table is None:
        table, _ = acceleration_sweep(params, socs, progress=progress, **options)
    fin = lambda x: x if x is None or math.isfinite(x) else None  # noqa: E731
    return {
        "top_speed_kmh": top["top_speed_kmh"],
        "top_speed": top,
        "gradeability_pct_at_15kmh": fin(grade["gradeability_pct"]),
        "gradeability_limited_by": grade["limited_by"],
        "gradeability": {
            key: fin(value) if isinstance(value, float) else value for key, value in grade.items()
        },
        "acceleration": [
            {
                "soc_initial": float(row.soc_initial),
                "t_0_100_s": row.t_0_100_s,
                "t_0_160_s": row.t_0_160_s,
                "status": row.status,
                "energy_residual_rel": float(row.energy_residual_rel),
            }
            for row in table.itertuples()
        ],
    }


def performance_metrics(
    params: PSFHV, soc_initial: float, *, dt_s: float = 0.05, progress: bool = False
) -> dict:
    """Per-design metrics for sweeps: 0-100 / 0-160 km/h [s] from ``soc_initial`` [-], top
    speed [km/h] and gradeability at 15 km/h [%] (min of steady powertrain and tyre
    adhesion), with status and message.

    The acceleration run uses a coarser ``dt_s`` than the analysis default (0.01 s) to stay
    cheap inside a sweep; never raises for a design that runs (failures become the status).
    """
    run = acceleration_run(params, soc_initial, dt_s=dt_s)
    top = top_speed(params)
    grade = gradeability(params, 15.0)
    fin = lambda x: math.nan if x is None or not math.isfinite(x) else float(x)  # noqa: E731
    return {
        "time_0_100_kmh_s": fin(run.summary["t_0_100_s"]),
        "time_0_160_kmh_s": fin(run.summary["t_0_160_s"]),
        "top_speed_kmh": fin(top["top_speed_kmh"]),
        "gradeability_pct_at_15kmh": fin(grade["gradeability_pct"]),
        "soc_initial": float(soc_initial),
        "status": run.summary["status"],
        "message": run.summary["message"],
    }
