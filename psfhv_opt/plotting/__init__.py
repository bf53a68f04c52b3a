"""Figures (matplotlib; the caller chooses the backend).

* :mod:`~psfhv_opt.plotting.result`: a drive-cycle Result, like the paper's Figs. 18-24
  (:func:`plot_result` writes the PNG set);
* :mod:`~psfhv_opt.plotting.performance`: the performance analyses, Figs. 13-17
  (:func:`~psfhv_opt.plotting.performance.write_figures`).
"""

from psfhv_opt.plotting.result import (plot_energy_breakdown, plot_engine_map,
                                       plot_flywheel_speed, plot_result, plot_timeseries)

__all__ = ["plot_timeseries", "plot_engine_map", "plot_flywheel_speed", "plot_energy_breakdown",
           "plot_result"]
