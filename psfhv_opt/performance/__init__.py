"""Feasibility and performance analyses of the paper's Sec. 4.2-4.3.

* :mod:`~.torque_map`: :func:`max_output_torque`, the maximum transmission output torque
  over vehicle speed and flywheel SOC and the mode that delivers it (Eqs. 22-27,
  Figs. 13-14); :func:`load_torque_wheel_nm`, the road load on a grade (Eq. 28, Fig. 15);
* :mod:`~.drivability`: :func:`top_speed` and :func:`gradeability` (Sec. 4.3);
* :mod:`~.dynamics`: the Eq. 12 dynamics with the shared losses (:func:`launch_rates`)
  and the controls of the full-throttle policy;
* :mod:`~.launch`: :func:`acceleration_run`, full-throttle acceleration as a forward,
  time-stepped integration (Figs. 16-17);
* :mod:`~.report`: :func:`acceleration_sweep`, :func:`performance_report` (the CLI) and
  :func:`performance_metrics` (the sweeps).

Everything evaluates the shared physics of :mod:`psfhv_opt.powertrain`: the lever and
the losses (:func:`~psfhv_opt.powertrain.lever_state`), who supplies them
(:func:`~psfhv_opt.powertrain.node_supply`), the power columns
(:func:`~psfhv_opt.powertrain.lever_powers`) and the final drive. The figures are in
:mod:`psfhv_opt.plotting.performance`, which reads these results (this package does not
import plotting, nor matplotlib).
"""

from psfhv_opt.performance.common import Traction
from psfhv_opt.performance.drivability import gradeability, top_speed
from psfhv_opt.performance.dynamics import (
    LAUNCH_PHASES,
    launch_rates,
    max_power_speed_rad_s,
    traction_torque_c3_nm,
)
from psfhv_opt.performance.launch import AccelerationRun, acceleration_run, crossing_time_s
from psfhv_opt.performance.report import acceleration_sweep, performance_metrics, performance_report
from psfhv_opt.performance.torque_map import (
    MAP_MODES,
    load_torque_wheel_nm,
    max_output_torque,
    max_wheel_torque_steady_nm,
)

__all__ = [
    "Traction",
    "MAP_MODES",
    "max_output_torque",
    "load_torque_wheel_nm",
    "max_wheel_torque_steady_nm",
    "top_speed",
    "gradeability",
    "AccelerationRun",
    "acceleration_run",
    "crossing_time_s",
    "LAUNCH_PHASES",
    "launch_rates",
    "traction_torque_c3_nm",
    "max_power_speed_rad_s",
    "acceleration_sweep",
    "performance_report",
    "performance_metrics",
]
