"""The benchmark loop: controllers x designs x cycles, each row scored against DP.

Per (controller, design, cycle) one row (:data:`ROW_KEYS`): the run's status and, if it
stopped, the step and the cause; fuel [g]; the SOC trajectory's summary; the fuel at
equal final SOC (``dp-rerun``, :class:`~psfhv_opt.benchmark.reference.DPReference`) and
the gap to DP back to the initial SOC [%]; wall time [s]. ``verdict`` is

* ``ok``: the run went through;
* ``dead_end``: it stopped where DP is feasible from the same SOC;
* ``infeasible_for_dp_too``: it stopped, and so does DP (no strategy can follow);
* ``error``: the controller raised or answered no valid index.

With ``oracle=True`` each row that went through adds the ECMS oracle (its policy kind,
DP's policy on the same candidates and DP's ratios, :mod:`psfhv_opt.strategies.ecms_oracle`)
to the controller's own final SOC, at equal final SOC, and whether it bounds the controller.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

from psfhv_opt.benchmark.reference import DPReference
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies import ecms_oracle
from psfhv_opt.strategies.controlled import run_controller

__all__ = ["benchmark", "score_run", "flat_summary", "ROW_KEYS", "VERDICTS", "DP_OK"]

VERDICTS = ("ok", "dead_end", "infeasible_for_dp_too", "error")
#: DP statuses that count as "DP is feasible" (a coarse grid may miss its window by a
#: hair; the run still exists).
DP_OK = ("ok", "soc_window_missed")
ROW_KEYS = (
    "controller",
    "design",
    "cycle",
    "cycle_kind",
    "soc_initial",
    "verdict",
    "status",
    "infeasible_step",
    "message",
    "fuel_g",
    "soc_final",
    "soc_min",
    "soc_mean",
    "soc_max",
    "held_steps",
    "fuel_equal_soc_g",
    "soc_correction_method",
    "dp_status",
    "dp_fuel_g",
    "gap_to_dp_pct",
    "wall_s",
    "controller_s",
    "dp_wall_s",
)
_ORACLE_KEYS = (
    "oracle_status",
    "oracle_fuel_g",
    "oracle_soc_final",
    "oracle_fuel_equal_soc_g",
    "oracle_gap_to_dp_pct",
    "oracle_bounds",
)


def flat_summary(summary) -> dict:
    """A summary's top-level entries with its diagnostics beside them (plain values)."""
    out = {k: v for k, v in summary.items() if k != "diagnostics"}
    out.update({k: v for k, v in summary.get("diagnostics", {}).items() if k not in out})
    out["status"] = str(out.get("status", ""))
    return out


def _safe(name: str) -> str:
    """A file name for a cycle or design name."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _dp_summary(reference: DPReference, export: Path | None) -> tuple[str, float, float]:
    """DP's status, fuel [g] and wall time [s] (of the run itself, cached or not); the run
    is written to ``export`` (``.parquet`` + ``.json``) if given."""
    result = reference.reference()
    if export is not None:
        result.save(export)
    summary = result.summary
    return (
        str(summary["status"]),
        float(summary["fuel_g"]),
        float(summary.get("wall_s", math.nan)),
    )


def score_run(summary: dict, reference: DPReference, dp_status: str, dp_fuel_g: float) -> dict:
    """The verdict, the fuel at equal final SOC and the gap to DP of one run's summary.

    The gap is (fuel at equal final SOC - D(SOC_0 -> SOC_0)) / D(SOC_0 -> SOC_0), the
    ``dp-rerun`` correction of ``compare``. Where DP cannot bring the cycle back to its
    initial SOC (a short cycle that cannot recharge), the gap is taken against DP's run
    to the run's own final SOC instead, (fuel - D(SOC_0 -> SOC_f)) / D(SOC_0 -> SOC_f),
    and ``soc_correction_method`` says so."""
    status = str(summary.get("status"))
    out = {
        "verdict": "ok",
        "fuel_equal_soc_g": math.nan,
        "soc_correction_method": "",
        "gap_to_dp_pct": math.nan,
    }
    if status == "error":
        out["verdict"] = "error"
        return out
    if status != "ok":
        out["verdict"] = "dead_end" if dp_status in DP_OK else "infeasible_for_dp_too"
        return out
    fuel, soc_final = float(summary["fuel_g"]), float(summary["soc_final"])
    if math.isfinite(reference.dp_value_to_g(reference.soc_initial)):
        fixed = reference.correct(fuel, soc_final)
        out.update(
            fuel_equal_soc_g=fixed["fuel_equal_soc_g"],
            soc_correction_method=fixed["soc_correction_method"],
        )
        if math.isfinite(fixed["fuel_equal_soc_g"]):
            out["gap_to_dp_pct"] = 100.0 * (fixed["fuel_equal_soc_g"] / dp_fuel_g - 1.0)
        return out
    d_final = reference.dp_value_to_g(min(max(soc_final, 0.0), 1.0))
    if dp_status in DP_OK and math.isfinite(d_final) and d_final > 0.0:
        out.update(
            fuel_equal_soc_g=fuel,
            gap_to_dp_pct=100.0 * (fuel / d_final - 1.0),
            soc_correction_method="against DP to the run's final SOC (DP cannot "
            "return to the initial SOC)",
        )
    else:
        out["soc_correction_method"] = "none (DP infeasible at the run's final SOC)"
    return out


#: s [-] at which the SOC the oracle ends below the run's (inside DP's +-0.001 window)
#: is charged: DP's median costate at speed (docs/ecms.md).
ORACLE_SHORTFALL_S = 2.8


def _oracle(params, cycle, soc_initial, summary, dp_options: dict, row: dict) -> dict:
    """The policy oracle to the run's final SOC (DP's window +-0.001 around it), and
    whether it bounds the run: its fuel, charged for any SOC it ends below the run's at
    :data:`ORACLE_SHORTFALL_S`, is at most the run's."""
    soc_final = min(max(float(summary["soc_final"]), 0.0), 1.0)
    grids = {k: v for k, v in dp_options.items() if k in ("soc_grid", "ratio_grid", "soc_spacing")}
    s = flat_summary(
        ecms_oracle.solve(
            params,
            cycle,
            soc_initial,
            kind="policy",
            soc_final=soc_final,
            ratio_points=summary.get("ratio_points", 81) or 81,
            **grids,
        ).summary
    )
    out = {
        "oracle_status": s["status"],
        "oracle_fuel_g": s["fuel_g"],
        "oracle_soc_final": s["soc_final"],
        "oracle_fuel_equal_soc_g": math.nan,
        "oracle_gap_to_dp_pct": math.nan,
        "oracle_bounds": None,
    }
    if s["status"] != "ok":
        return out
    short = max(soc_final - float(s["soc_final"]), 0.0)
    g_per_soc = (
        ORACLE_SHORTFALL_S
        * params.flywheel.energy_max_j
        / params.fuel.lower_heating_value_j_per_kg
        * 1e3
    )
    at_run_soc = float(s["fuel_g"]) + short * g_per_soc
    out["oracle_bounds"] = bool(at_run_soc <= float(summary["fuel_g"]) + 1e-9)
    if math.isfinite(row.get("fuel_equal_soc_g") or math.nan):
        equal = at_run_soc + row["fuel_equal_soc_g"] - float(summary["fuel_g"])
        gap = row["gap_to_dp_pct"]
        out["oracle_fuel_equal_soc_g"] = equal
        if gap is not None and math.isfinite(gap):
            # the same denominator as the run's gap
            base = row["fuel_equal_soc_g"] / (1.0 + gap / 100.0)
            out["oracle_gap_to_dp_pct"] = 100.0 * (equal / base - 1.0)
    return out


def benchmark(
    controllers: dict[str, Callable],
    designs: list[tuple[str, PSFHV]],
    cycles: list[tuple[str, DriveCycle]],
    *,
    soc_initial: float = 0.6,
    dp_options: dict | None = None,
    cache_dir: str | Path | None = None,
    export_dir: str | Path | None = None,
    oracle: bool = False,
    progress: bool = False,
    on_row=None,
) -> list[dict]:
    """One row per (controller, design, cycle) (see the module docstring).

    ``controllers`` maps a name to a factory ``factory(params) -> controller``;
    ``designs`` and ``cycles`` are (name, params) and (kind, cycle) pairs
    (:mod:`psfhv_opt.benchmark.suite`). DP runs on ``dp_options`` (its grid options; default
    its defaults) and is cached in ``cache_dir``; its reference run of each design and cycle
    (back to the initial SOC) is written to ``export_dir/<design>/<cycle>.parquet``.
    ``on_row(row)`` is called as each row is done (to write as it goes).
    """
    options = dict(dp_options or {})
    rows = []
    units = [(d, c) for d in designs for c in cycles]
    if progress:
        from tqdm.auto import tqdm

        units = tqdm(units, desc="benchmark", unit="cycle")
    for (design_name, params), (kind, cycle) in units:
        reference = DPReference(params, cycle, soc_initial, dp_options=options, cache_dir=cache_dir)
        export = (
            None
            if export_dir is None
            else Path(export_dir) / _safe(design_name) / f"{_safe(cycle.name)}.parquet"
        )
        dp_status, dp_fuel, dp_wall = _dp_summary(reference, export)
        for name, factory in controllers.items():
            start = time.perf_counter()
            try:
                controller = factory(params)
                summary = flat_summary(
                    run_controller(controller, params, cycle, soc_initial, name=name).summary
                )
            except Exception as exc:  # noqa: BLE001 - a controller that cannot be built is a row
                summary = {
                    "status": "error",
                    "fuel_g": math.nan,
                    "soc_final": math.nan,
                    "message": f"{type(exc).__name__}: {exc}".splitlines()[0],
                }
            row = {
                "controller": name,
                "design": design_name,
                "cycle": cycle.name,
                "cycle_kind": kind,
                "soc_initial": soc_initial,
                **{k: summary.get(k) for k in ROW_KEYS if k in summary},
                "dp_status": dp_status,
                "dp_fuel_g": dp_fuel,
                "dp_wall_s": dp_wall,
            }
            row.update(score_run(summary, reference, dp_status, dp_fuel))
            if oracle and row["verdict"] == "ok" and dp_status in DP_OK:
                row.update(_oracle(params, cycle, soc_initial, summary, options, row))
            row["wall_s"] = time.perf_counter() - start
            row = {k: row.get(k) for k in ROW_KEYS + (_ORACLE_KEYS if oracle else ())}
            rows.append(row)
            if on_row is not None:
                on_row(row)
    return rows
