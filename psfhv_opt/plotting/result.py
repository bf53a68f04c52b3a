"""Figures of a Result, like the paper's Figs. 18-24 (matplotlib, Agg backend).

Each ``plot_*`` function draws on given Axes (or new ones) and returns them;
:func:`plot_result` writes the PNG set and returns the paths.
"""

from __future__ import annotations

from pathlib import Path

# No matplotlib.use() here: a library must not take the backend from a notebook. The CLI
# and the studies choose Agg; headless machines fall back to it by themselves.
import matplotlib.pyplot as plt
import numpy as np

from psfhv_opt import kinematics  # noqa: E402
from psfhv_opt.components import engine as engine_model  # noqa: E402
from psfhv_opt.params import PSFHV, RPM_TO_RAD_S  # noqa: E402
from psfhv_opt.powertrain import Mode  # noqa: E402
from psfhv_opt.result import ENERGY_SINKS, Result  # noqa: E402

__all__ = [
    "plot_timeseries",
    "plot_engine_map",
    "plot_flywheel_speed",
    "plot_energy_breakdown",
    "plot_result",
    "plot_comparison",
    "write_comparison",
]

_MODE_COLOURS = {
    Mode.STANDSTILL: "0.6",
    Mode.FLYWHEEL_DRIVE: "tab:green",
    Mode.REGEN: "tab:cyan",
    Mode.ASSIST: "tab:purple",
    Mode.ENGINE_DRIVE: "tab:orange",
    Mode.RECHARGE: "tab:red",
    Mode.ENGINE_BRAKING: "tab:brown",
    Mode.ENGINE_DRIVE_HELD: "tab:olive",
    Mode.STANDSTILL_CHARGE: "tab:pink",
}


def _label(mode: Mode) -> str:
    return mode.name.lower().replace("_", " ")


def _title(result: Result) -> str:
    s = result.summary
    economy = s.get("fuel_economy_km_per_l")
    economy_text = f"{economy:.1f} km/L" if economy and np.isfinite(economy) else "no fuel"
    return (
        f"{s.get('strategy', '?')} on {s.get('cycle', '?')}: {economy_text}, "
        f"SOC {100 * s.get('soc_initial', np.nan):.1f} -> {100 * s.get('soc_final', np.nan):.1f} %"
    )


def plot_timeseries(result: Result, params: PSFHV, axes=None):
    """Speed and SOC, powers, mode and CVT ratio against time (cf. Figs. 18-20)."""
    frame = result.timeseries
    if axes is None:
        _, axes = plt.subplots(
            4, 1, figsize=(11, 10), sharex=True, gridspec_kw={"height_ratios": [1.2, 1.2, 0.9, 1.0]}
        )
    t = frame["time_s"].to_numpy()
    ax = axes[0]
    ax.plot(t, frame["speed_kmh"], color="k", lw=1.0, label="vehicle speed")
    ax.set_ylabel("speed [km/h]")
    twin = ax.twinx()
    twin.plot(t, frame["soc_pct"], color="tab:blue", lw=1.0, label="flywheel SOC")
    twin.set_ylabel("SOC [%]", color="tab:blue")
    twin.set_ylim(0, 100)
    lines = ax.get_lines() + twin.get_lines()
    ax.legend(lines, [line.get_label() for line in lines], loc="upper right", fontsize=8)
    ax.set_title(_title(result), fontsize=10)

    ax = axes[1]
    ax.plot(t, frame["pwr_wheel_w"] / 1e3, color="k", lw=0.8, label="wheel")
    ax.plot(t, frame["pwr_engine_w"] / 1e3, color="tab:orange", lw=0.8, label="engine")
    ax.plot(t, frame["pwr_fw_w"] / 1e3, color="tab:green", lw=0.8, label="flywheel (out > 0)")
    if "pwr_fw_brake_w" in frame and frame["pwr_fw_brake_w"].to_numpy().any():
        # the flywheel brake's dissipation when the held mode is entered
        ax.plot(
            t,
            frame["pwr_fw_brake_w"] / 1e3,
            color="tab:olive",
            lw=0.8,
            ls="--",
            label="flywheel brake (dissipated)",
        )
    ax.axhline(0.0, color="0.7", lw=0.5)
    ax.set_ylabel("power [kW]")
    ax.legend(loc="upper right", fontsize=8, ncol=3)

    ax = axes[2]
    modes = frame["mode"].to_numpy()
    for mode in Mode:
        hit = modes == mode
        if hit.any():
            ax.scatter(t[hit], modes[hit], s=4, color=_MODE_COLOURS[mode], label=_label(mode))
    ax.set_yticks([int(m) for m in Mode])
    ax.set_yticklabels([_label(m) for m in Mode], fontsize=7)
    ax.set_ylim(-0.5, len(Mode) - 0.5)
    ax.set_ylabel("mode")
    ax.grid(axis="y", color="0.9")

    ax = axes[3]
    ax.plot(t, frame["n_ratio"], color="tab:blue", lw=0.8, label="CVT ratio N")
    n_en, n_fn = kinematics.mode_points(params.design.k1, params.design.k2, params.design.k3)
    ax.axhline(n_en, color="tab:green", ls="--", lw=0.8, label=f"N_en = {n_en:.3f}")
    ax.axhline(n_fn, color="tab:red", ls="--", lw=0.8, label=f"N_fn = {n_fn:.3f}")
    ax.set_ylim(params.design.n_min - 0.1, params.design.n_max + 0.1)
    ax.set_ylabel("CVT ratio N [-]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize=8, ncol=3)
    return axes


def plot_engine_map(result: Result, params: PSFHV, ax=None):
    """Engine operating points on BSFC contours with the WOT curve (cf. Fig. 21)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 6))
    eng = params.engine
    omega = np.linspace(eng.omega_idle_rad_s, eng.omega_max_rad_s, 200)
    wot = engine_model.wot_torque_nm(eng, omega)
    torque = np.linspace(2.0, float(wot.max()), 150)
    grid_w, grid_t = np.meshgrid(omega, torque)
    bsfc = engine_model.bsfc_g_kwh(eng, params.fuel, grid_w, grid_t)
    bsfc = np.where(grid_t <= engine_model.wot_torque_nm(eng, grid_w), bsfc, np.nan)
    rpm = omega / RPM_TO_RAD_S
    best = float(np.nanmin(bsfc))
    levels = np.unique(np.round(best * np.array([1.01, 1.03, 1.06, 1.1, 1.2, 1.35, 1.6, 2.0, 2.6])))
    contours = ax.contour(rpm, torque, bsfc, levels=levels, colors="0.45", linewidths=0.7)
    ax.clabel(contours, fmt="%.0f", fontsize=7)
    ax.plot(rpm, wot, color="k", lw=1.5, label="WOT torque")
    frame = result.timeseries
    on = frame["engine_on"].to_numpy(bool)
    if on.any():
        points = ax.scatter(
            frame["speed_e_rpm"][on],
            frame["torque_e_nm"][on],
            c=frame["pwr_fw_w"][on] / 1e3,
            cmap="viridis",
            s=10,
            label="operating points",
            zorder=3,
        )
        plt.colorbar(points, ax=ax, label="flywheel power, out > 0 [kW]")
    ax.set_xlabel("engine speed [rpm]")
    ax.set_ylabel("engine torque [N m]")
    ax.set_ylim(0, float(wot.max()) * 1.08)
    ax.set_title(
        f"Operating points on BSFC contours [g/kWh], min {best:.0f} g/kWh\n{_title(result)}",
        fontsize=9,
    )
    ax.legend(loc="lower right", fontsize=8)
    return ax


def plot_flywheel_speed(result: Result, params: PSFHV, ax=None):
    """Flywheel speed against vehicle speed, by mode, with the flywheel-only drive limit."""
    if ax is None:
        _, ax = plt.subplots(figsize=(10, 6))
    frame = result.timeseries
    design = params.design
    for mode in Mode:
        hit = frame["mode"].to_numpy() == mode
        if hit.any():
            ax.scatter(
                frame["speed_kmh"][hit],
                frame["speed_fw_rpm"][hit] / 1e3,
                s=6,
                color=_MODE_COLOURS[mode],
                label=_label(mode),
            )
    # Engine off needs f1(N_min) w_c2 >= f3 w_c3: below this line the engine must run.
    speed_kmh = np.linspace(0.0, max(float(frame["speed_kmh"].max()), 1.0) * 1.05, 50)
    f1, _, f3 = kinematics.lever_coefficients(design.k1, design.k2, design.k3, design.n_min)
    omega_c3 = design.k_fd * speed_kmh / 3.6 / params.vehicle.wheel_radius_m
    limit_rpm = design.k_fw * f3 * omega_c3 / f1 / RPM_TO_RAD_S
    ax.plot(
        speed_kmh,
        limit_rpm / 1e3,
        color="k",
        ls="--",
        lw=1.0,
        label="flywheel-only limit (N = N_min)",
    )
    ax.axhline(
        params.flywheel.speed_max_rpm / 1e3,
        color="0.4",
        ls=":",
        lw=1.0,
        label="flywheel speed limit",
    )
    ax.set_xlabel("vehicle speed [km/h]")
    ax.set_ylabel("flywheel speed [krpm]")
    ax.set_ylim(0, params.flywheel.speed_max_rpm / 1e3 * 1.05)
    ax.set_title(f"Flywheel speed against vehicle speed\n{_title(result)}", fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return ax


def plot_energy_breakdown(result: Result, ax=None):
    """Where the fuel energy went over the run [MJ] (cf. Figs. 22-24)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 5))
    energy = result.summary["energy_mj"]
    names = [*ENERGY_SINKS, "closure_residual"]
    values = [energy.get(name, 0.0) for name in names]
    colours = ["tab:red" if v < 0 else "tab:blue" for v in values]
    ax.barh([n.replace("_", " ") for n in names], values, color=colours)
    ax.axvline(0.0, color="k", lw=0.6)
    fuel = energy["fuel"]
    for y, v in enumerate(values):
        share = f"{100 * v / fuel:.1f} %" if fuel > 0 else ""
        ax.text(v, y, f" {v:.2f} MJ {share}", va="center", fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("energy [MJ]")
    ax.set_title(f"Fuel energy {fuel:.2f} MJ and where it went\n{_title(result)}", fontsize=9)
    ax.margins(x=0.25)
    return ax


_RESULT_FIGURES = ("timeseries", "engine_map", "flywheel_speed", "energy")


def _file_stem(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)


def result_figure_names(strategy: str, cycle: str) -> list[str]:
    """The file names :func:`plot_result` writes for a run of ``strategy`` on ``cycle``."""
    stem = _file_stem(f"{strategy}_{cycle}")
    return [f"{stem}_{name}.png" for name in _RESULT_FIGURES]


def comparison_figure_name(cycle: str) -> str:
    """The file name ``psfhv-opt compare --plot`` writes for ``cycle``."""
    return f"compare_{_file_stem(cycle)}.png"


def plot_result(result: Result, params: PSFHV, out_dir) -> list[Path]:
    """Write time series, engine map, flywheel speed and energy breakdown PNGs to out_dir
    (named by :func:`result_figure_names`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = result_figure_names(
        result.summary.get("strategy", "run"), result.summary.get("cycle", "cycle")
    )
    paths = []
    draws = (
        lambda: plot_timeseries(result, params),
        lambda: plot_engine_map(result, params),
        lambda: plot_flywheel_speed(result, params),
        lambda: plot_energy_breakdown(result),
    )
    for name, draw in zip(names, draws):
        axes = draw()
        figure = np.atleast_1d(axes)[0].figure
        figure.tight_layout()
        path = out / name
        figure.savefig(path, dpi=110)
        plt.close(figure)
        paths.append(path)
    return paths


def plot_comparison(results: dict[str, Result], axes=None):
    """Strategies side by side on one cycle: SOC [%] with the speed, the mode of each
    strategy as a band, and the cumulative fuel [g], against time (three Axes).

    ``results`` maps a strategy name to its Result, in legend order. A run that stopped
    early (infeasible) ends where it stopped.
    """
    if not results:
        raise ValueError("plot_comparison needs at least one Result")
    names = list(results)
    if axes is None:
        _, axes = plt.subplots(
            3,
            1,
            figsize=(11, 9),
            sharex=True,
            gridspec_kw={"height_ratios": [1.3, 0.25 * len(names) + 0.5, 1.1]},
        )
    colours = {name: f"C{i}" for i, name in enumerate(names)}
    first = next(iter(results.values())).timeseries
    ax = axes[0]
    speed = ax.twinx()
    speed.plot(first["time_s"], first["speed_kmh"], color="0.75", lw=0.8)
    speed.set_ylabel("vehicle speed [km/h]", color="0.5")
    ax.set_zorder(speed.get_zorder() + 1)
    ax.patch.set_visible(False)
    for name, result in results.items():
        frame = result.timeseries
        ax.plot(
            frame["time_s"],
            frame["soc_pct"],
            color=colours[name],
            lw=1.0,
            label=f"{name}: {_title(result).split(': ', 1)[1]}",
        )
    ax.set_ylim(0, 100)
    ax.set_ylabel("flywheel SOC [%]")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(
        f"Strategies on {next(iter(results.values())).summary.get('cycle', '?')}", fontsize=10
    )

    ax = axes[1]
    for row, (name, result) in enumerate(results.items()):
        frame = result.timeseries
        t = frame["time_s"].to_numpy()
        widths = frame["dt_s"].to_numpy()
        modes = frame["mode"].to_numpy()
        for mode in Mode:
            hit = modes == mode
            if hit.any():
                ax.broken_barh(
                    list(zip(t[hit], widths[hit])), (row - 0.4, 0.8), facecolors=_MODE_COLOURS[mode]
                )
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names, fontsize=8)
    ax.set_ylim(len(names) - 0.5, -0.5)
    handles = [plt.Rectangle((0, 0), 1, 1, color=_MODE_COLOURS[m]) for m in Mode]
    ax.legend(
        handles,
        [_label(m) for m in Mode],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=7,
        title="mode",
        title_fontsize=7,
    )

    ax = axes[2]
    for name, result in results.items():
        frame = result.timeseries
        fuel = np.cumsum(frame["fuel_rate_g_s"].to_numpy() * frame["dt_s"].to_numpy())
        ax.plot(frame["time_s"] + frame["dt_s"], fuel, color=colours[name], lw=1.0, label=name)
    ax.set_ylabel("cumulative fuel [g]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    return axes


def write_comparison(results: dict[str, Result], path) -> Path:
    """:func:`plot_comparison` written to ``path`` (PNG); returns the path."""
    axes = plot_comparison(results)
    figure = axes[0].figure
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
