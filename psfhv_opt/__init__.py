"""psfhv-opt: optimal control and design-space sweeps for the power-split flywheel hybrid.

Model: Song, Kum, Kim, "Feasibility Analysis and Performance Evaluation of a Novel
Power-Split Flywheel Hybrid Vehicle", Energies 2018, 11, 1744.
"""

from importlib.metadata import PackageNotFoundError, version

from psfhv_opt.cycles import DriveCycle, load_cycle
from psfhv_opt.design_file import load_design, write_design
from psfhv_opt.params import PSFHV, default_params
from psfhv_opt.result import Result

try:
    __version__ = version("psfhv-opt")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"

__all__ = [
    "PSFHV",
    "DriveCycle",
    "Result",
    "default_params",
    "load_cycle",
    "load_design",
    "write_design",
    "__version__",
]
