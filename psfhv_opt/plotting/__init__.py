"""Figures (matplotlib; the caller chooses the backend).

* :mod:`~psfhv_opt.plotting.result`: a drive-cycle Result, like the paper's Figs. 18-24
  (:func:`plot_result` writes the PNG set), and strategies side by side
  (:func:`plot_comparison`, :func:`write_comparison`);
* :mod:`~psfhv_opt.plotting.performance`: the performance analyses, Figs. 13-17
  (:func:`~psfhv_opt.plotting.performance.write_figures`).
"""

from psfhv_opt.plotting.result import (
    plot_comparison,
    plot_energy_breakdown,
    plot_engine_map,
    plot_flywheel_speed,
    plot_result,
    plot_timeseries,
    write_comparison,
)

__all__ = [
    "plot_timeseries",
    "plot_engine_map",
    "plot_flywheel_speed",
    "plot_energy_breakdown",
    "plot_result",
    "plot_comparison",
    "write_comparison",
]
