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
