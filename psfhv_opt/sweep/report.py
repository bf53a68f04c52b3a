"""The sweep report: ECMS-vs-DP gap per design, top designs, fuel-vs-acceleration Pareto front.

Written under ``<sweep dir>/report/``, from the rows of the current study only (the unit
keys the last sweep recorded in ``manifest.json``; rows of an earlier version of the
study, after an edited cycle, design file or option, are stale):

* ``stale_rows.csv``: the stale rows left out, if any (with a one-line warning).
* ``status_counts.csv``: rows per (strategy, status).
* ``gap.csv``: per design and cycle, the fuel of each strategy [g], the gap of ECMS to DP
  ``gap_pct = 100 (fuel_ecms - fuel_dp) / fuel_dp`` [%] and the final-SOC difference [-].
  Where a strategy's rows carry ``fuel_equal_soc_g`` (launch-reserve ECMS with its
  ``soc_correction`` option), the gap uses it and ``gap_basis`` names the method;
  otherwise ``gap_basis`` says the fuel is uncorrected and ``delta_soc_final`` shows by
  how much the final SOCs differ. Beside the gap: the DP grid of the row (``dp_grid``)
  and its measured bias on that cycle (``dp_grid_bias_pct`` [%], at the default design,
  against the 4801-node reference; :mod:`psfhv_opt.strategies.dp.grid_bias`), so that a
  gap is read against the error of the ruler that measured it.
* ``gap_vs_parameters.png``: that gap against each swept design parameter.
* ``gap_<strategy>.csv``, ``gap_vs_parameters_<strategy>.png``: the same for every other
  registered strategy of the sweep (``adaptive-ecms``, ``launch-reserve-ecms``,
  ``ecms-oracle``, ``nlp``: :data:`psfhv_opt.strategies.STRATEGIES`).
* ``fuel_vs_parameters.png``: fuel consumption [L/100 km] of each strategy against each parameter.
* ``top_designs.csv``: the designs ranked by the reference strategy's (DP if present) mean
  fuel consumption over the cycles, counting only designs that ran ``ok`` on every cycle.
* ``pareto.csv``, ``pareto.png``: when rows carry a 0-100 km/h time (column
  ``time_0_100_kmh_s``, from the ``performance`` rows or any ``module:function`` whose
  summary reports it),
  the designs that no other design beats in both fuel consumption and that time.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.params import DESIGN_PARAMETERS
from psfhv_opt.strategies.registry import REFERENCE, STRATEGIES
from psfhv_opt.sweep.config import PERFORMANCE
from psfhv_opt.sweep.store import ResultStore

__all__ = [
    "gap_table",
    "top_designs",
    "pareto_front",
    "write_report",
    "current_rows",
    "StaleRowsWarning",
    "ACCEL_COLUMN",
]


class StaleRowsWarning(UserWarning):
    """The store holds rows of an earlier version of the study; the report leaves them out."""


#: Performance column used for the Pareto front [s].
ACCEL_COLUMN = "time_0_100_kmh_s"


def _manifest(out: Path) -> dict:
    """The sweep's ``manifest.json`` ({} if there is none); ValueError naming the file if
    it is not a JSON object."""
    path = out / "manifest.json"
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(
            f"sweep manifest {str(path)!r} is not readable JSON "
            f"({str(exc).splitlines()[0]}); re-run psfhv-opt sweep on "
            f"{str(out)!r} to rewrite it"
        ) from None
    if (
        not isinstance(manifest, dict)
        or not isinstance(manifest.get("swept_fields", []), list)
        or not isinstance(manifest.get("unit_keys", []), list)
    ):
        raise ValueError(
            f"sweep manifest {str(path)!r}: not a manifest written by psfhv-opt "
            f"sweep; re-run psfhv-opt sweep on {str(out)!r} to rewrite it"
        )
    return manifest


def current_rows(table: pd.DataFrame, manifest: dict, out: Path) -> tuple:
    """(rows of the current study, stale rows): the current study's units are the keys the
    last sweep recorded (``unit_keys`` of the manifest); a row with another key is from an
    earlier version of the study (an edited cycle, design file or option) and is stale.

    Without recorded keys (a store of an earlier version) ValueError if the rows mix
    versions: a (design, cycle, strategy) with more than one row."""
    keys = manifest.get("unit_keys")
    if keys is None:
        repeated = table.duplicated(["design_id", "cycle", "strategy"], keep=False)
        if repeated.any():
            first = table[repeated].iloc[0]
            raise ValueError(
                f"sweep directory {str(out)!r} holds rows of more than one version of the "
                f"study ({int(repeated.sum())} rows share a design, cycle and strategy, e.g. "
                f"{first['strategy']} on {first['cycle']}), and its manifest does not say "
                "which is current; re-run psfhv-opt sweep on it to record the current study"
            )
        return table, table.iloc[:0]
    current = table["key"].isin(set(keys))
    return table[current], table[~current]


def _swept_fields(manifest: dict, table: pd.DataFrame) -> list[str]:
    names = manifest.get("swept_fields", [])
    numeric = []
    for name in names:
        if (
            name in table
            and pd.api.types.is_numeric_dtype(table[name])
            and table[name].nunique(dropna=True) > 1
        ):
            numeric.append(name)
    return numeric


def _design_frame(table: pd.DataFrame, fields: list[str]) -> pd.DataFrame:
    cols = ["design_id", "design_set"] + [f for f in fields if f in table]
    return table[cols].drop_duplicates("design_id").set_index("design_id")


def gap_table(
    table: pd.DataFrame, fields: list[str], strategy: str = "ecms", reference: str = "dp"
) -> pd.DataFrame:
    """Per (design, cycle): fuel of both strategies [g], gap [%], SOC difference [-]."""
    runs = table[table["strategy"].isin([strategy, reference])]
    if runs.empty:
        return pd.DataFrame()
    values = ["fuel_g", "fuel_l_per_100km", "soc_final", "status"]
    corrected = (
        "fuel_equal_soc_g" in runs
        and runs.loc[runs.strategy == strategy, "fuel_equal_soc_g"].notna().any()
    )
    if corrected:
        values += ["fuel_equal_soc_g", "soc_correction_method"]
    wide = runs.pivot_table(
        index=["design_id", "cycle"], columns="strategy", values=values, aggfunc="first"
    )
    wide.columns = [f"{value}_{strat}" for value, strat in wide.columns]
    wide = wide.reset_index()
    for col in (
        f"fuel_g_{strategy}",
        f"fuel_g_{reference}",
        f"soc_final_{strategy}",
        f"soc_final_{reference}",
        f"status_{strategy}",
        f"status_{reference}",
    ):
        if col not in wide:
            wide[col] = np.nan
    both_ok = (wide[f"status_{strategy}"] == "ok") & (wide[f"status_{reference}"] == "ok")
    fuel_s = pd.to_numeric(wide[f"fuel_g_{strategy}"], errors="coerce")
    fuel_r = pd.to_numeric(wide[f"fuel_g_{reference}"], errors="coerce")
    if corrected and f"fuel_equal_soc_g_{strategy}" in wide:
        fuel_s = pd.to_numeric(wide[f"fuel_equal_soc_g_{strategy}"], errors="coerce")
        wide["gap_basis"] = "at equal final SOC: " + wide[
            f"soc_correction_method_{strategy}"
        ].fillna("").astype(str)
    else:
        wide["gap_basis"] = "uncorrected fuel (see delta_soc_final)"
    wide["gap_pct"] = np.where(both_ok & (fuel_r > 0), 100.0 * (fuel_s - fuel_r) / fuel_r, np.nan)
    if reference == "dp":
        _add_dp_grid_bias(wide, runs)
    wide["delta_soc_final"] = np.where(
        both_ok,
        pd.to_numeric(wide[f"soc_final_{strategy}"], errors="coerce")
        - pd.to_numeric(wide[f"soc_final_{reference}"], errors="coerce"),
        np.nan,
    )
    designs = _design_frame(table, fields)
    return wide.join(designs, on="design_id")


def _add_dp_grid_bias(wide: pd.DataFrame, runs: pd.DataFrame) -> None:
    """Beside ``gap_pct``: the DP rows' grid (``dp_grid``: spacing, SOC x ratio nodes) and
    its measured bias on that cycle (``dp_grid_bias_pct`` [%], from the committed table of
    :mod:`psfhv_opt.strategies.dp.grid_bias`; empty where not measured), with
    ``dp_grid_bias_basis`` saying what it is."""
    from psfhv_opt.strategies.dp.grid_bias import BIAS_BASIS, measured_bias_pct

    dp_rows = runs[runs.strategy == "dp"].drop_duplicates(["design_id", "cycle"])
    columns = ("dp_soc_grid", "dp_ratio_grid", "dp_soc_node_spacing", "dp_backend")
    grid, bias = {}, {}
    for _, row in dp_rows.iterrows():
        key = (row["design_id"], row["cycle"])
        nodes, ratios = (
            pd.to_numeric(pd.Series([row.get(c)]), errors="coerce").iloc[0] for c in columns[:2]
        )
        # rows written before the spacing was recorded ran on nodes equally spaced in SOC
        spacing = row.get(columns[2]) if isinstance(row.get(columns[2]), str) else "uniform"
        if np.isfinite(nodes) and np.isfinite(ratios):
            grid[key] = f"{spacing} {int(nodes)} x {int(ratios)}"
            backend = row.get(columns[3]) if isinstance(row.get(columns[3]), str) else None
            bias[key] = measured_bias_pct(
                str(row["cycle"]), spacing, int(nodes), int(ratios), backend
            )
    keys = list(zip(wide["design_id"], wide["cycle"]))
    at = wide.columns.get_loc("gap_pct") + 1
    wide.insert(at, "dp_grid", [grid.get(key, "") for key in keys])
    wide.insert(
        at + 1, "dp_grid_bias_pct", [np.nan if bias.get(key) is None else bias[key] for key in keys]
    )
    wide.insert(at + 2, "dp_grid_bias_basis", BIAS_BASIS)


def top_designs(
    table: pd.DataFrame, fields: list[str], reference: str, n: int = 20
) -> pd.DataFrame:
    """Designs ranked by the reference strategy's mean fuel consumption [L/100 km]."""
    runs = table[table["strategy"] == reference]
    if runs.empty:
        return pd.DataFrame()
    cycles = sorted(runs["cycle"].unique())
    wide = runs.pivot_table(
        index="design_id", columns="cycle", values="fuel_l_per_100km", aggfunc="first"
    )
    ok = (
        runs.pivot_table(index="design_id", columns="cycle", values="status", aggfunc="first")
        .eq("ok")
        .reindex(columns=cycles, fill_value=False)
    )
    wide = wide.reindex(columns=cycles)[ok.all(axis=1).reindex(wide.index, fill_value=False)]
    wide.columns = [f"fuel_l_per_100km_{c}" for c in wide.columns]
    wide["fuel_l_per_100km_mean"] = wide.mean(axis=1)
    wide = wide.sort_values("fuel_l_per_100km_mean").head(n)
    wide.insert(0, "rank", np.arange(1, len(wide) + 1))
    return wide.join(_design_frame(table, fields)).reset_index()


def pareto_front(points: pd.DataFrame, x: str, y: str) -> pd.DataFrame:
    """Rows of ``points`` not dominated in (x, y), both minimised, sorted by x."""
    pts = points.dropna(subset=[x, y]).sort_values([x, y], kind="stable")
    keep, best_y = [], np.inf
    for index, value in pts[y].items():
        if value < best_y:
            keep.append(index)
            best_y = value
    return pts.loc[keep]


def _axis_label(name: str) -> str:
    """A swept parameter with its unit (the registry's, for a design parameter)."""
    parameter = DESIGN_PARAMETERS.get(name)
    return f"{name} [{parameter.unit}]" if parameter is not None else name


def _param_grid(fields: list[str]):
    import matplotlib.pyplot as plt

    ncols = min(3, len(fields))
    nrows = int(np.ceil(len(fields) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.6 * nrows), squeeze=False)
    for ax in axes.flat[len(fields) :]:
        ax.set_visible(False)
    return fig, axes.flat


def _plot_gap(
    gap: pd.DataFrame, fields: list[str], path: Path, strategy: str = "ecms"
) -> Path | None:
    import matplotlib.pyplot as plt

    data = gap.dropna(subset=["gap_pct"])
    if data.empty or not fields:
        return None
    fig, axes = _param_grid(fields)
    for ax, name in zip(axes, fields):
        for cycle, group in data.groupby("cycle"):
            ax.scatter(group[name], group["gap_pct"], s=14, alpha=0.7, label=cycle)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel(_axis_label(name))
        ax.set_ylabel(f"{strategy} fuel above DP [%]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, title="cycle", title_fontsize=8)
    fig.suptitle(f"{strategy}-vs-DP fuel gap per design")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_fuel(table: pd.DataFrame, fields: list[str], path: Path) -> Path | None:
    import matplotlib.pyplot as plt

    data = table[table["status"] == "ok"]
    if data.empty or not fields:
        return None
    fig, axes = _param_grid(fields)
    for ax, name in zip(axes, fields):
        for (cycle, strategy), group in data.groupby(["cycle", "strategy"]):
            ax.scatter(
                group[name], group["fuel_l_per_100km"], s=12, alpha=0.6, label=f"{strategy} {cycle}"
            )
        ax.set_xlabel(_axis_label(name))
        ax.set_ylabel("fuel consumption [L/100 km]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Fuel consumption per design")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_pareto(points: pd.DataFrame, front: pd.DataFrame, reference: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    ax.scatter(
        points[ACCEL_COLUMN],
        points["fuel_l_per_100km_mean"],
        s=14,
        alpha=0.5,
        color="0.55",
        label="designs",
    )
    ax.plot(
        front[ACCEL_COLUMN],
        front["fuel_l_per_100km_mean"],
        "o-",
        color="C3",
        ms=5,
        label="Pareto front",
    )
    base = points[points["design_set"] == "base"]
    if not base.empty:
        ax.scatter(
            base[ACCEL_COLUMN],
            base["fuel_l_per_100km_mean"],
            marker="*",
            s=160,
            color="C0",
            zorder=5,
            label="paper design",
        )
    ax.set_xlabel("0-100 km/h time [s]")
    ax.set_ylabel(f"fuel consumption, mean over cycles ({reference}) [L/100 km]")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Fuel against acceleration")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(out: str | Path, top_n: int = 20) -> list[Path]:
    """Write the report files for the sweep stored in ``out``; returns their paths."""
    out = Path(out)
    if not out.is_dir():
        raise ValueError(
            f"sweep directory {str(out)!r} does not exist (run psfhv-opt sweep first)"
            if not out.exists()
            else f"sweep directory {str(out)!r} is not a directory"
        )
    manifest = _manifest(out)
    table = ResultStore(out).read()
    if table.empty or "strategy" not in table:
        raise ValueError(f"sweep directory {str(out)!r} holds no rows (run psfhv-opt sweep first)")
    table, stale = current_rows(table, manifest, out)
    if table.empty:
        raise ValueError(
            f"sweep directory {str(out)!r} holds no rows of its current study "
            f"({len(stale)} stale rows of an earlier version); run psfhv-opt "
            "sweep to compute them"
        )
    report = out / "report"
    report.mkdir(parents=True, exist_ok=True)
    written = []
    stale_csv = report / "stale_rows.csv"
    if len(stale):
        columns = [
            c
            for c in (
                "key",
                "design_id",
                "design_set",
                "cycle",
                "cycle_sha256",
                "strategy",
                "settings_json",
                "status",
            )
            if c in stale
        ]
        stale[columns].to_csv(stale_csv, index=False)
        written.append(stale_csv)
        warnings.warn(
            f"{len(stale)} stored rows are of an earlier version of the study (an "
            "edited cycle, design file or option) and are left out of the report: "
            f"listed in {stale_csv}",
            StaleRowsWarning,
            stacklevel=2,
        )
    else:
        stale_csv.unlink(missing_ok=True)
    fields = _swept_fields(manifest, table)
    # the performance rows carry no fuel, so they cannot be the fuel reference
    strategies = [s for s in table["strategy"].unique() if s != PERFORMANCE]
    reference = REFERENCE if REFERENCE in strategies else (strategies[0] if strategies else "")
    counts = table.groupby(["strategy", "status"]).size().rename("rows").reset_index()
    counts.to_csv(report / "status_counts.csv", index=False)
    written.append(report / "status_counts.csv")
    # a gap table for every registered strategy of the sweep against the reference (DP);
    # tuned ECMS keeps the unsuffixed names
    for other in (s for s in STRATEGIES if s != REFERENCE and s in strategies):
        if REFERENCE not in strategies:
            break
        suffix = "" if other == "ecms" else f"_{other}"
        gap = gap_table(table, fields, strategy=other, reference=REFERENCE)
        gap.to_csv(report / f"gap{suffix}.csv", index=False)
        written.append(report / f"gap{suffix}.csv")
        png = _plot_gap(gap, fields, report / f"gap_vs_parameters{suffix}.png", other)
        written += [png] if png else []
    png = _plot_fuel(table, fields, report / "fuel_vs_parameters.png")
    written += [png] if png else []
    if reference:
        top = top_designs(table, fields, reference, top_n)
        top.to_csv(report / "top_designs.csv", index=False)
        written.append(report / "top_designs.csv")
        perf = (
            table[table["status"] == "ok"].dropna(subset=[ACCEL_COLUMN])
            if ACCEL_COLUMN in table
            else pd.DataFrame()
        )
        if not perf.empty:
            ranked = top_designs(table, fields, reference, n=len(table))
            accel = perf.groupby("design_id")[ACCEL_COLUMN].first().reset_index()
            points = ranked.merge(accel, on="design_id")
            front = pareto_front(points, ACCEL_COLUMN, "fuel_l_per_100km_mean")
            front.to_csv(report / "pareto.csv", index=False)
            written.append(report / "pareto.csv")
            written.append(_plot_pareto(points, front, reference, report / "pareto.png"))
    return written
