"""Figures of the performance analyses: each writes a PNG."""

import numpy as np

from psfhv_opt import performance
from psfhv_opt.plotting import performance as figures


def test_figures_write_pngs(params, tmp_path):
    run = performance.acceleration_run(params, 0.5, speed_final_kmh=40.0, dt_s=0.05)
    table, _ = performance.acceleration_sweep(params, (0.0, 1.0), speed_final_kmh=40.0, dt_s=0.05)
    paths = [
        figures.plot_mode_map(
            params,
            tmp_path / "modes.png",
            speeds_kmh=np.linspace(5, 100, 6),
            socs=np.linspace(0, 1, 5),
        ),
        figures.plot_acceleration_traces({0.5: run}, tmp_path / "traces.png"),
        figures.plot_acceleration_times({"default": table}, tmp_path / "times.png"),
    ]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 10_000
