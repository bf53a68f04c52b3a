"""Design-space sweeps: study configs, design sets, a resumable parquet store, joblib runs.

    study = load_study("studies/sweep_quick.toml")
    summary = run_sweep(study, "results/sweep_quick", jobs=2)
    table = read_results("results/sweep_quick")
    sweep_report("results/sweep_quick")

See docs/sweeps.md for the config format, the store layout and the report.
"""

from psfhv_opt.sweep.config import CycleSpec, Study, load_study, study_from_dict
from psfhv_opt.sweep.design_sets import DesignSet, apply_design, grid_designs, sample_designs
from psfhv_opt.sweep.runner import (
    BACKENDS,
    SweepError,
    SweepSummary,
    WorkUnit,
    build_units,
    check_study,
    run_sweep,
    run_unit,
    stable_hash,
)
from psfhv_opt.sweep.store import ResultStore, StoreLockedError, StoreWarning

__all__ = [
    "BACKENDS",
    "CycleSpec",
    "DesignSet",
    "ResultStore",
    "StoreLockedError",
    "StoreWarning",
    "Study",
    "SweepError",
    "SweepSummary",
    "WorkUnit",
    "apply_design",
    "build_units",
    "check_study",
    "grid_designs",
    "load_study",
    "read_results",
    "run_sweep",
    "run_unit",
    "sample_designs",
    "stable_hash",
    "study_from_dict",
    "sweep_report",
]


def read_results(out):
    """The stored rows of a sweep directory as one DataFrame (one row per key)."""
    return ResultStore(out).read()


def sweep_report(out, **options):
    """Write the report (CSV + PNG) of a sweep directory; see :mod:`psfhv_opt.sweep.report`."""
    from psfhv_opt.sweep.report import write_report

    return write_report(out, **options)
