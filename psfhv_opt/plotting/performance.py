"""Figures of the performance analyses (paper Figs. 13-17), matplotlib.

Each ``plot_*`` function writes one PNG and returns its path; :func:`write_figures`
writes the five.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from psfhv_opt.params import PSFHV
from psfhv_opt.performance import MAP_MODES, Traction, max_output_torque, top_speed
from psfhv_opt.performance.common import MPS_PER_KMH
from psfhv_opt.performance.torque_map import load_torque_wheel_nm, max_wheel_torque_steady_nm

__all__ = [
    "plot_torque_map",
    "plot_mode_map",
    "plot_load_curves",
    "plot_acceleration_traces",
    "plot_acceleration_times",
    "write_figures",
]


def plot_torque_map(
    params: PSFHV, path, speeds_kmh=None, socs=None, traction: Traction | None = None
):
    """Fig. 13: maximum wheel torque over speed and SOC (log colour) and selected SOC curves."""
    from matplotlib.colors import LogNorm

    traction = traction or Traction()
    speeds_kmh = np.linspace(2.0, 240.0, 120) if speeds_kmh is None else np.asarray(speeds_kmh)
    socs = np.linspace(0.0, 1.0, 41) if socs is None else np.asarray(socs)
    tmap = max_output_torque(params, speeds_kmh[:, None] * MPS_PER_KMH, socs[None, :])
    torque = np.where(tmap["torque_wheel_max_nm"] > 0, tmap["torque_wheel_max_nm"], np.nan)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.8))
    mesh = ax0.pcolormesh(
        speeds_kmh,
        socs * 100,
        torque.T,
        shading="auto",
        cmap="viridis",
        norm=LogNorm(vmin=max(np.nanmin(torque), 100.0), vmax=np.nanmax(torque)),
    )
    fig.colorbar(mesh, ax=ax0, label="maximum wheel torque [N m] (log scale)")
    limit_nm = traction.force_max_n(params) * params.vehicle.wheel_radius_m
    contour = ax0.contour(
        speeds_kmh, socs * 100, torque.T, levels=[limit_nm], colors="w", linestyles="--"
    )
    ax0.clabel(contour, fmt={limit_nm: "tyre limit"}, fontsize=8)
    ax0.set(
        xlabel="vehicle speed [km/h]",
        ylabel="flywheel SOC [%]",
        title="Max. transmission output torque (Eq. 27)",
    )
    for soc in (0.0, 0.25, 0.5, 0.75, 1.0):
        row = max_output_torque(params, speeds_kmh * MPS_PER_KMH, soc)["torque_wheel_max_nm"]
        ax1.plot(speeds_kmh, np.where(row > 0, row, np.nan), label=f"SOC {soc:.0%}")
    ax1.axhline(limit_nm, color="k", ls="--", lw=1, label="tyre adhesion limit")
    ax1.set_yscale("log")
    ax1.set(
        xlabel="vehicle speed [km/h]",
        ylabel="maximum wheel torque [N m]",
        title="Torque curves by SOC",
    )
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_mode_map(params: PSFHV, path, speeds_kmh=None, socs=None):
    """Fig. 14: the mode that delivers the maximum torque over speed and SOC."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    speeds_kmh = np.linspace(2.0, 240.0, 120) if speeds_kmh is None else np.asarray(speeds_kmh)
    socs = np.linspace(0.0, 1.0, 41) if socs is None else np.asarray(socs)
    tmap = max_output_torque(params, speeds_kmh[:, None] * MPS_PER_KMH, socs[None, :])
    colors = ["#dddddd", "#1f77b4", "#2ca02c", "#d62728", "#ff7f0e"]
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    ax.pcolormesh(
        speeds_kmh,
        socs * 100,
        tmap["mode"].T,
        shading="auto",
        cmap=ListedColormap(colors),
        norm=BoundaryNorm(np.arange(-0.5, 5.5), 5),
    )
    present = np.unique(tmap["mode"])
    ax.legend(
        handles=[Patch(color=colors[m], label=MAP_MODES[m].replace("_", " ")) for m in present],
        loc="upper right",
        fontsize=8,
        framealpha=0.9,
    )
    ax.set(
        xlabel="vehicle speed [km/h]",
        ylabel="flywheel SOC [%]",
        title="Mode delivering the maximum output torque (Fig. 14)",
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_load_curves(
    params: PSFHV,
    path,
    grades_percent=(0, 10, 20, 30, 40, 50, 60),
    traction: Traction | None = None,
):
    """Fig. 15: road-load torque for several grades against the SOC-0 maximum wheel torque."""
    traction = traction or Traction()
    speeds_kmh = np.linspace(1.0, 250.0, 250)
    speeds = speeds_kmh * MPS_PER_KMH
    fig, ax = plt.subplots(figsize=(10, 5))
    steady = max_wheel_torque_steady_nm(params, speeds, n_points=801)
    ax.plot(
        speeds_kmh,
        np.where(steady > 0, steady, np.nan),
        "k",
        lw=2.2,
        label="PS-FHV max. wheel torque, SOC 0 %",
    )
    cmap = plt.get_cmap("viridis")
    for i, grade in enumerate(grades_percent):
        ax.plot(
            speeds_kmh,
            load_torque_wheel_nm(params, speeds, grade),
            color=cmap(i / max(len(grades_percent) - 1, 1)),
            lw=1.2,
            label=f"load, {grade} % grade",
        )
    limit_nm = traction.force_max_n(params) * params.vehicle.wheel_radius_m
    ax.axhline(limit_nm, color="gray", ls="--", lw=1, label="tyre adhesion limit (level)")
    top = top_speed(params)["top_speed_kmh"]
    ax.axvline(top, color="r", ls=":", lw=1, label=f"top speed {top:.0f} km/h")
    ax.axvline(15.0, color="b", ls=":", lw=1, label="15 km/h (gradeability)")
    ax.set(
        xlabel="vehicle speed [km/h]",
        ylabel="wheel torque [N m]",
        title="Load torque and PS-FHV output (Fig. 15)",
        ylim=(0, 1.15 * np.nanmax(steady)),
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=1, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_acceleration_traces(runs: dict, path):
    """Fig. 16: speed, flywheel speed, engine speed, CVT ratio and mode against time."""
    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    phase_codes = {"flywheel_drive": 0, "assist": 1, "engine_only": 2}
    columns = (
        ("speed_kmh", "vehicle speed [km/h]"),
        ("speed_fw_rpm", "flywheel speed [rpm]"),
        ("speed_e_rpm", "engine speed [rpm]"),
        ("n_ratio", "CVT ratio N [-]"),
    )
    for soc, run in runs.items():
        frame = run.timeseries
        label = f"initial SOC {soc:.0%}"
        for ax, (column, ylabel) in zip(axes, columns):
            ax.plot(frame["time_s"], frame[column], label=label)
            ax.set_ylabel(ylabel)
        axes[4].step(frame["time_s"], frame["phase"].map(phase_codes), where="post", label=label)
    axes[4].set_yticks(list(phase_codes.values()), [k.replace("_", " ") for k in phase_codes])
    axes[4].set_ylabel("mode")
    axes[4].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Full-throttle acceleration (Fig. 16)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_acceleration_times(tables: dict, path):
    """Fig. 17: 0-100 and 0-160 km/h times against initial SOC; one table per label."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = ["-", "--", ":"]
    for i, (label, table) in enumerate(tables.items()):
        ls = styles[i % len(styles)]
        ax.plot(
            table["soc_initial"] * 100,
            table["t_0_100_s"],
            "o" + ls,
            color="C0",
            label=f"0-100 km/h, {label}",
        )
        ax.plot(
            table["soc_initial"] * 100,
            table["t_0_160_s"],
            "s" + ls,
            color="C3",
            label=f"0-160 km/h, {label}",
        )
    ax.set(
        xlabel="initial flywheel SOC [%]",
        ylabel="time [s]",
        title="Acceleration time against initial SOC (Fig. 17)",
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


#: The files :func:`write_figures` writes.
FIGURE_NAMES = (
    "torque_map.png",
    "mode_map.png",
    "load_curves.png",
    "acceleration_traces.png",
    "acceleration_times.png",
)


def write_figures(params: PSFHV, outdir, runs: dict, tables: dict) -> list:
    """Write the five figures of the performance analysis (:data:`FIGURE_NAMES`) into
    ``outdir``; returns paths."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    torque, modes, load, traces, times = (outdir / name for name in FIGURE_NAMES)
    return [
        plot_torque_map(params, torque),
        plot_mode_map(params, modes),
        plot_load_curves(params, load),
        plot_acceleration_traces(runs, traces),
        plot_acceleration_times(tables, times),
    ]
