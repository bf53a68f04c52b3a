"""Every strategy on one cycle, side by side, with the fuel gap to DP (what
``psfhv-opt compare`` reports). The comparison vehicles are in :mod:`psfhv_opt.vehicles.compare`.

The gap is taken at equal final SOC: a run that ends more than 0.001 away from its
initial SOC is corrected by DP's value of the difference (:mod:`psfhv_opt.soc_correction`),
and each row names the method (``soc_correction_method``) beside its uncorrected fuel."""

from __future__ import annotations

import time

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.kinematics import check_design
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status
from psfhv_opt.soc_correction import EqualSocCorrection
from psfhv_opt.strategies import REFERENCE, STRATEGIES, get_strategy, run_strategy

__all__ = ["COMPARE_STRATEGIES", "compare_rows"]

#: Strategies ``compare`` runs: every registered one, in registry order; the reference
#: (DP) gives the gap.
COMPARE_STRATEGIES = tuple(STRATEGIES)
_GRID_KEYS = ("soc_grid", "ratio_grid")  # DP's grids, which the SOC correction shares


_REUSABLE_KEYS = {*_GRID_KEYS, "workers", "progress"}  # DP options that keep its problem


def _shares_reference(dp_options: dict) -> bool:
    """Whether the reference run solves the problem a strategy on DP's grids would (only
    the grids, the worker count and the progress bar given): then its run and its
    cost-to-go are reused instead of run again."""
    return set(dp_options) <= _REUSABLE_KEYS


def _options(name: str, dp_options: dict, reference: Result | None, strategies) -> dict:
    """A strategy's options in the comparison: DP's options for the reference (keeping
    its cost-to-go where a later strategy reads it), the ones of the same names for a
    strategy that runs DP itself (with the reference's cost-to-go where it takes one),
    and the reference's Result as the schedule of a strategy that refines one (the NLP)."""
    if name == REFERENCE:
        options = dict(dp_options)
        if _shares_reference(dp_options) and any(
            "dp_values" in get_strategy(other).option_names for other in strategies
        ):
            options["keep_values"] = True
        return options
    spec = get_strategy(name)
    options = {}
    if spec.capabilities.needs_dp:
        options = {
            k: v for k, v in dp_options.items() if k in _GRID_KEYS and k in spec.option_names
        }
    if reference is None:
        return options
    if "schedule" in spec.option_names:
        options["schedule"] = reference  # refine DP's own schedule instead of re-running DP
    if "dp_values" in spec.option_names and reference.value_functions is not None:
        options["dp_values"] = reference.value_functions  # DP's backward pass, not a second
    return options


def _run_order(strategies) -> list:
    """The reference first (the others reuse its run), then the rest in the given order."""
    names = list(strategies)
    return [n for n in names if n == REFERENCE] + [n for n in names if n != REFERENCE]


def compare_rows(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    dp_options: dict | None = None,
    strategies=COMPARE_STRATEGIES,
    progress: bool = False,
    results: dict | None = None,
) -> list[dict]:
    """One row per strategy: fuel [g], km/L, final SOC [-], the fuel at equal final SOC
    [g] with its correction method, the gap to DP at equal final SOC [%], wall [s], status.

    DP runs first: the NLP refines its schedule and the ECMS oracle reads its cost-to-go
    (where only DP's grids are given; otherwise the oracle runs its own). A strategy that
    raises gets a row with status ``error`` and the exception's first line; a design
    outside the full-hybrid rule raises ValueError before any strategy runs. ``results``,
    if given, receives each strategy's Result by name (for the figures of
    ``compare --plot``).
    """
    check_design(params.design)
    rows = {}
    dp_result = None
    for name in _run_order(strategies):
        row = {
            "strategy": name,
            "status": Status.OK,
            "message": "",
            "fuel_g": None,
            "fuel_economy_km_per_l": None,
            "gap_to_dp_pct": None,
            "soc_final": None,
            "fuel_equal_soc_g": None,
            "soc_correction_method": None,
            "wall_s": None,
        }
        start = time.perf_counter()
        try:
            options = _options(name, dp_options or {}, dp_result, strategies)
            result = run_strategy(name, params, cycle, soc_initial, progress=progress, **options)
            summary = result.to_json_dict()
            if name == REFERENCE:
                dp_result = result
            if results is not None:
                results[name] = result
        except Exception as exc:  # noqa: BLE001 - a failing strategy is a row, not a crash
            row.update(status=Status.ERROR, message=f"{type(exc).__name__}: {exc}".splitlines()[0])
        else:
            row.update(
                {
                    key: summary.get(key)
                    for key in ("message", "fuel_g", "fuel_economy_km_per_l", "soc_final")
                }
            )
            row["status"] = result.status
            row["wall_s"] = summary.get("wall_s")
        if row["wall_s"] is None:
            row["wall_s"] = time.perf_counter() - start
        rows[name] = row
    if dp_result is not None:
        dp_result.value_functions = None  # tens of MB at the default grid: not kept
    rows = [rows[name] for name in strategies]
    reference = next(
        (r["fuel_g"] for r in rows if r["strategy"] == REFERENCE and r["status"] == Status.OK), None
    )
    correction = EqualSocCorrection(
        params,
        cycle,
        soc_initial,
        dp_options={k: v for k, v in (dp_options or {}).items() if k in _GRID_KEYS},
    )
    # the reference ran on the correction's grids (no option of it but the grids and the
    # worker count): it is the correction's D(SOC_0 -> SOC_0)
    if dp_result is not None and _shares_reference(dp_options or {}):
        correction.reuse(dp_result)
    for row in rows:
        if row["status"] != Status.OK or row["fuel_g"] is None or row["soc_final"] is None:
            continue
        if row["strategy"] == REFERENCE:  # the reference ends inside its own window
            row.update(
                fuel_equal_soc_g=row["fuel_g"],
                soc_correction_method="none (the reference, window +-0.001)",
            )
        else:
            fixed = correction.correct(row["fuel_g"], row["soc_final"])
            row.update(
                fuel_equal_soc_g=fixed["fuel_equal_soc_g"],
                soc_correction_method=fixed["soc_correction_method"],
            )
        equal = row["fuel_equal_soc_g"]
        if reference and equal is not None and equal == equal:
            row["gap_to_dp_pct"] = 100.0 * (equal - reference) / reference
    return rows
