"""Figures: plot_result writes one readable PNG per figure; functions return their Axes."""

import matplotlib.pyplot as plt
import numpy as np
import pytest

from psfhv_opt import plotting
from psfhv_opt.strategies import ecms


@pytest.fixture(scope="module")
def short_result(params, udds):
    return ecms.solve(params, udds.head(150), 0.6, equivalence_factor=3.0)


def test_plot_result_writes_pngs(short_result, params, tmp_path):
    paths = plotting.plot_result(short_result, params, tmp_path / "figs")
    assert len(paths) == 4
    for path in paths:
        assert path.is_file()
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 10_000  # a blank canvas compresses far below this


def test_axes_carry_units_and_data(short_result, params):
    axes = plotting.plot_timeseries(short_result, params)
    labels = [ax.get_ylabel() for ax in axes]
    assert all("[" in label for label in labels if label != "mode")
    speed_line = axes[0].get_lines()[0]
    np.testing.assert_allclose(speed_line.get_ydata(), short_result.timeseries["speed_kmh"])
    plt.close(axes[0].figure)
    ax = plotting.plot_engine_map(short_result, params)
    assert "rpm" in ax.get_xlabel() and "N m" in ax.get_ylabel()
    plt.close(ax.figure)
    ax = plotting.plot_flywheel_speed(short_result, params)
    assert ax.get_legend() is not None
    plt.close(ax.figure)
    ax = plotting.plot_energy_breakdown(short_result)
    assert "MJ" in ax.get_xlabel()
    plt.close(ax.figure)


def test_comparison_draws_each_strategy_side_by_side(params, udds):
    from psfhv_opt.strategies import run_strategy

    cycle = udds.head(150)
    results = {
        "ecms": ecms.solve(params, cycle, 0.6, equivalence_factor=3.0),
        "dp": run_strategy(
            "dp", params, cycle, 0.6, soc_grid=51, ratio_grid=11, soc_final_tol=0.05
        ),
    }
    soc_ax, mode_ax, fuel_ax = plotting.plot_comparison(results)
    assert [line.get_label().split(":")[0] for line in soc_ax.get_lines()] == ["ecms", "dp"]
    for line, result in zip(fuel_ax.get_lines(), results.values()):
        # the cumulative fuel ends at the run's fuel
        assert line.get_ydata()[-1] == pytest.approx(result.summary["fuel_g"], rel=1e-9)
    assert [t.get_text() for t in mode_ax.get_yticklabels()] == ["ecms", "dp"]
    # every step of each run is one mode bar: the bars of a row cover that run's duration
    covered = {}
    for collection in mode_ax.collections:
        for bar in collection.get_paths():
            x, y = bar.vertices[:, 0], bar.vertices[:, 1]
            row = int(round(y.mean()))
            covered[row] = covered.get(row, 0.0) + x.max() - x.min()
    for row, result in enumerate(results.values()):
        assert covered[row] == pytest.approx(result.timeseries["dt_s"].sum())
    plt.close(soc_ax.figure)


def test_cli_compare_plot_writes_the_figure(tmp_path, capsys):
    from psfhv_opt.cli import main

    path = tmp_path / "head.csv"
    path.write_text(
        "time_s,speed_mps\n" + "".join(f"{t},{min(t, 60 - t, 8) / 2}\n" for t in range(61))
    )
    # exit 1: tuned ECMS cannot sustain the charge on this minute (its row is "failed")
    assert (
        main(
            [
                "compare",
                "--cycle",
                str(path),
                "--soc-grid",
                "51",
                "--ratio-grid",
                "11",
                "--plot",
                str(tmp_path / "figs"),
                "--quiet",
            ]
        )
        == 1
    )
    figure = tmp_path / "figs" / "compare_head.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 20_000
    assert f"wrote {figure}" in capsys.readouterr().err


def test_the_held_mode_and_the_flywheel_brake_are_drawn(params, tmp_path):
    """A run that brakes the flywheel to rest and holds it: the mode axis names the held
    mode, the power axis draws the brake's dissipation, the energy bars book it."""
    from psfhv_opt.cycles import DriveCycle
    from psfhv_opt.powertrain import Mode

    speed = np.array([0.0, 5.0, 10.0, 14.0, 17.0, 19.0, 20.0])
    cycle = DriveCycle("launch", np.arange(speed.size, dtype=float), speed, np.zeros(speed.size))
    result = ecms.solve(params, cycle, 0.03, equivalence_factor=2.5)
    frame = result.timeseries
    assert (frame["mode"] == Mode.ENGINE_DRIVE_HELD).any() and frame["pwr_fw_brake_w"].max() > 0
    axes = plotting.plot_timeseries(result, params)
    assert "flywheel brake (dissipated)" in [line.get_label() for line in axes[1].get_lines()]
    assert "engine drive held" in [label.get_text() for label in axes[2].get_yticklabels()]
    plt.close(axes[0].figure)
    ax = plotting.plot_energy_breakdown(result)
    labels = [label.get_text() for label in ax.get_yticklabels()]
    bar = ax.patches[labels.index("flywheel brake")]
    assert bar.get_width() == pytest.approx(result.summary["energy_mj"]["flywheel_brake"])
    assert bar.get_width() > 0
    plt.close(ax.figure)
