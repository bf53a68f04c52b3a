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


def _options(name: str, dp_options: dict, reference: Result | None) -> dict:
    """A strategy's options in the comparison: DP's options for the reference, the ones
    of the same names for a strategy that runs DP itself, and the reference's Result as
    the schedule of a strategy that refines one (the NLP)."""
    if name == REFERENCE:
        return dict(dp_options)
    spec = get_strategy(name)
    options = {}
    if spec.capabilities.needs_dp:
        options = {
            k: v for k, v in dp_options.items() if k in _GRID_KEYS and k in spec.option_names
        }
    if "schedule" in spec.option_names and reference is not None:
        options["schedule"] = reference  # refine DP's own schedule instead of re-running DP
    return options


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

    The NLP refines DP's schedule when DP ran first. A strategy that raises gets a row
    with status ``error`` and the exception's first line; a design outside the full-hybrid
    rule raises ValueError before any strategy runs. ``results``, if given, receives each
    strategy's Result by name (for the figures of ``compare --plot``).
    """
    check_design(params.design)
    rows = []
    dp_result = None
    for name in strategies:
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
            options = _options(name, dp_options or {}, dp_result)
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
        rows.append(row)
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
    if dp_result is not None and set(dp_options or {}) <= {*_GRID_KEYS, "workers", "progress"}:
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
