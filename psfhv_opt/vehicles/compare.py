"""The four-vehicle comparison (paper Sec. 4.5, Figs. 25-27) on one set of model assumptions.

:func:`compare_vehicles` runs, for the conventional car, the parallel HEV, the
power-split HEV and the PS-FHV, UDDS and HWFET (optimal gear for the conventional car;
DP, with ECMS beside it, for the three hybrids) and the 0-100 / 60-120 km/h runs, and
returns one row per vehicle. :func:`plot_radar` and :func:`plot_losses` draw Figs. 27
and 26.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import PSFHV, default_params
from psfhv_opt.result import json_safe
from psfhv_opt.vehicles import make_vehicle
from psfhv_opt.vehicles.acceleration import acceleration_run, crossing_time_s
from psfhv_opt.vehicles.common import GLIDER_MASS_KG, LOSS_GROUPS
from psfhv_opt.vehicles.control import run

__all__ = [
    "compare_vehicles",
    "table_frame",
    "json_rows",
    "plot_radar",
    "plot_losses",
    "ROW_KEYS",
    "VEHICLE_ORDER",
    "PSFHV_SOC_INITIAL",
    "FIGURE_NAMES",
]

VEHICLE_ORDER = ("conventional", "parallel_hev", "power_split_hev", "psfhv")
LABELS = {
    "conventional": "Conventional",
    "parallel_hev": "Parallel HEV",
    "power_split_hev": "Power-split HEV",
    "psfhv": "PS-FHV",
}
#: Keys every row carries (the CLI contract).
ROW_KEYS = ("vehicle", "udds_km_per_l", "hwfet_km_per_l", "t_0_100_s", "t_60_120_s")
#: Flywheel SOC at the start of the PS-FHV's cycles and acceleration runs (Table 3: ~60 %).
PSFHV_SOC_INITIAL = 0.6
_CYCLES = ("UDDS", "HWFET")


#: The figures of ``compare-vehicles --plot``: the radar chart (Fig. 27), the loss bars (Fig. 26).
FIGURE_NAMES = ("compare_vehicles_radar.png", "compare_vehicles_losses.png")


def _cycles(quick: bool) -> dict:
    cycles = {name: load_cycle(name) for name in _CYCLES}
    if quick:
        cycles = {name: cycle.head(200.0) for name, cycle in cycles.items()}
    return cycles


def _psfhv_losses(summary: dict) -> dict:
    """Fig. 26 categories [MJ] of a PS-FHV Result summary (psfhv_opt.result)."""
    e = summary["energy_mj"]
    return {
        "engine": e["engine_loss"],
        "transmission": e["pgs_loss"] + e["cvt_loss"] + e["final_drive_loss"],
        "electric_machines": 0.0,
        "storage": e["spin_loss"],
        "brake": e["brake_heat"],
        "aux": e["aux"],
        "road": e["rolling"] + e["aero"] + e["grade"],
    }


def _hybrid_row(row: dict, cycle_key: str, dp: dict, ecms: dict) -> None:
    row[f"{cycle_key}_km_per_l"] = dp["fuel_economy_km_per_l"]
    row[f"{cycle_key}_status"] = dp["status"]
    row[f"{cycle_key}_soc_final"] = dp["soc_final"]
    row[f"{cycle_key}_ecms_km_per_l"] = ecms["fuel_economy_km_per_l"]
    row[f"{cycle_key}_ecms_status"] = ecms["status"]


def _psfhv_row(params: PSFHV, cycles: dict, quick: bool, progress: bool) -> dict:
    from psfhv_opt.strategies import run_strategy

    row = {
        "vehicle": "psfhv",
        "label": LABELS["psfhv"],
        "mass_kg": params.vehicle.mass_kg,
        "fuel_strategy": "dp",
        "losses_mj": {},
    }
    dp_options = {"soc_grid": 61, "ratio_grid": 21} if quick else {}
    for name, cycle in cycles.items():
        key = name.lower()
        dp = run_strategy(
            "dp", params, cycle, PSFHV_SOC_INITIAL, progress=progress, **dp_options
        ).summary
        ecms = run_strategy("ecms", params, cycle, PSFHV_SOC_INITIAL, progress=progress).summary
        _hybrid_row(row, key, dp, ecms)
        row["losses_mj"][key] = _psfhv_losses(dp)
    from psfhv_opt import performance

    accel = performance.acceleration_run(
        params, PSFHV_SOC_INITIAL, speed_final_kmh=125.0, dt_s=0.02 if quick else 0.01
    )
    trace = accel.timeseries
    row["t_0_100_s"] = accel.summary["t_0_100_s"]
    t_60 = crossing_time_s(trace["time_s"], trace["speed_kmh"], 60.0)
    t_120 = crossing_time_s(trace["time_s"], trace["speed_kmh"], 120.0)
    row["t_60_120_s"] = None if t_60 is None or t_120 is None else t_120 - t_60
    return row


def compare_vehicles(
    params: PSFHV | None = None,
    *,
    quick: bool = False,
    progress: bool = False,
    include_psfhv: bool = True,
) -> list[dict]:
    """One row per vehicle: km/L on UDDS and HWFET, 0-100 and 60-120 km/h times [s],
    mass [kg], losses by component [MJ] per cycle, and the ECMS figures beside DP.

    ``quick`` runs the first 200 s of each cycle on coarse grids (for tests).
    """
    params = default_params() if params is None else params
    cycles = _cycles(quick)
    rows = []
    for name in VEHICLE_ORDER[:3]:
        car = make_vehicle(name, params)
        row = {
            "vehicle": name,
            "label": LABELS[name],
            "mass_kg": car.mass_kg,
            "mass_breakdown_kg": car.mass_breakdown_kg,
            "losses_mj": {},
        }
        for cycle_name, cycle in cycles.items():
            key = cycle_name.lower()
            if car.battery is None:
                best = run(car, cycle, "optimal-gear").summary
                fixed = run(car, cycle, "fixed-shift").summary
                row[f"{key}_km_per_l"] = best["fuel_economy_km_per_l"]
                row[f"{key}_status"] = best["status"]
                row[f"{key}_fixed_shift_km_per_l"] = fixed["fuel_economy_km_per_l"]
                row["fuel_strategy"] = "optimal-gear"
                losses = best["losses_mj"]
            else:
                ecms = run(car, cycle, "ecms").summary
                dp = run(
                    car,
                    cycle,
                    "dp",
                    soc_grid=81 if quick else 201,
                    soc_correction_factor=ecms["diagnostics"]["equivalence_factor"],
                    progress=progress,
                ).summary
                _hybrid_row(row, key, dp, ecms)
                row["fuel_strategy"] = "dp"
                losses = dp["losses_mj"]
            row["losses_mj"][key] = losses
        accel = acceleration_run(car, dt_s=0.1 if quick else 0.05)
        row["t_0_100_s"], row["t_60_120_s"] = accel["t_0_100_s"], accel["t_60_120_s"]
        rows.append(row)
    if include_psfhv:
        psfhv = _psfhv_row(params, cycles, quick, progress)
        psfhv["mass_breakdown_kg"] = {
            "glider": GLIDER_MASS_KG,
            "rest": params.vehicle.mass_kg - GLIDER_MASS_KG,
        }
        rows.append(psfhv)
    base = rows[0]
    for row in rows:
        for key in ("udds_km_per_l", "hwfet_km_per_l"):
            row[f"{key}_vs_conventional"] = row[key] / base[key] if base[key] else None
        for key in ("t_0_100_s", "t_60_120_s"):
            ok = row[key] is not None and base[key] is not None
            # improvement as the paper's radar: time saved relative to the conventional car
            row[f"{key}_improvement"] = (base[key] / row[key] - 1.0) if ok else None
    return rows


def json_rows(rows: list[dict]) -> list[dict]:
    """The rows as plain JSON types; non-finite numbers become None."""
    return [json_safe(row) for row in rows]


def table_frame(rows: list[dict]) -> pd.DataFrame:
    """The comparison table (one row per vehicle, flat columns with units)."""
    columns = [
        "vehicle",
        "mass_kg",
        "fuel_strategy",
        "udds_km_per_l",
        "hwfet_km_per_l",
        "udds_ecms_km_per_l",
        "hwfet_ecms_km_per_l",
        "udds_fixed_shift_km_per_l",
        "hwfet_fixed_shift_km_per_l",
        "t_0_100_s",
        "t_60_120_s",
        "udds_km_per_l_vs_conventional",
        "hwfet_km_per_l_vs_conventional",
        "t_0_100_s_improvement",
        "t_60_120_s_improvement",
    ]
    frame = pd.DataFrame([{c: row.get(c) for c in columns} for row in rows])
    for row_i, row in enumerate(rows):
        for cycle, groups in row["losses_mj"].items():
            for group, value in groups.items():
                frame.loc[row_i, f"{cycle}_loss_{group}_mj"] = value
    return frame


def _pyplot():
    # no matplotlib.use() in the library: a notebook keeps its inline backend
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path) -> Path:
    """Write ``fig`` as a PNG at ``path`` (folders created) and close it."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_radar(rows: list[dict], path) -> Path:
    """Fig. 27: fuel economy and acceleration relative to the conventional car (= 1)."""
    plt = _pyplot()
    axes_names = ["UDDS km/L", "HWFET km/L", "0-100 km/h\n(1 / time)", "60-120 km/h\n(1 / time)"]
    keys = [
        "udds_km_per_l_vs_conventional",
        "hwfet_km_per_l_vs_conventional",
        "t_0_100_s_improvement",
        "t_60_120_s_improvement",
    ]
    angles = np.linspace(0, 2 * np.pi, len(keys), endpoint=False)
    fig, ax = plt.subplots(figsize=(6.5, 6.5), subplot_kw={"projection": "polar"})
    top = 1.0
    for row in rows:
        values = []
        for key in keys:
            v = row.get(key)
            v = np.nan if v is None else (v + 1.0 if key.endswith("improvement") else v)
            values.append(v)
        top = max(top, np.nanmax(values))
        closed = np.append(values, values[0])
        ax.plot(np.append(angles, angles[0]), closed, marker="o", label=row["label"])
    ax.set_xticks(angles)
    ax.set_xticklabels(axes_names)
    ax.set_ylim(0, np.ceil(top * 4) / 4 + 0.25)
    ax.set_rlabel_position(22)
    ax.set_title("Relative to the conventional car (= 1.0) [-]", pad=28)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2)
    return _save(plt, fig, path)


def plot_losses(rows: list[dict], path) -> Path:
    """Fig. 26: energy losses by component [MJ] per vehicle, UDDS and HWFET."""
    plt = _pyplot()
    groups = [g for g in LOSS_GROUPS if g != "road"]
    cycles = [c for c in ("udds", "hwfet") if all(c in r["losses_mj"] for r in rows)]
    fig, axes = plt.subplots(1, len(cycles), figsize=(6 * len(cycles), 4.8), squeeze=False)
    width = 0.8 / len(rows)
    for ax, cycle in zip(axes[0], cycles):
        x = np.arange(len(groups))
        for i, row in enumerate(rows):
            values = [row["losses_mj"][cycle].get(g, 0.0) for g in groups]
            ax.bar(x + (i - (len(rows) - 1) / 2) * width, values, width, label=row["label"])
        ax.set_xticks(x)
        ax.set_xticklabels([g.replace("_", "\n") for g in groups])
        ax.set_ylabel("energy lost over the cycle [MJ]")
        ax.set_title(f"{cycle.upper()}: losses by component")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend()
    return _save(plt, fig, path)
