"""The paper's comparison vehicles (Sec. 4.5, Appendix B) on the PS-FHV's own footing.

Each shares the PS-FHV's glider, road load, engine (WOT curve, fuel map) and fuel; only
the drivetrain differs. ``VEHICLES`` maps a name to its model class.
"""

from psfhv_opt.vehicles.conventional import ConventionalCar
from psfhv_opt.vehicles.parallel_hev import ParallelHEV
from psfhv_opt.vehicles.power_split_hev import PowerSplitHEV

__all__ = ["VEHICLES", "ConventionalCar", "ParallelHEV", "PowerSplitHEV", "make_vehicle"]

VEHICLES = {
    "conventional": ConventionalCar,
    "parallel_hev": ParallelHEV,
    "power_split_hev": PowerSplitHEV,
}


def make_vehicle(name: str, params=None):
    """The comparison vehicle ``name`` built on ``params`` (default: the paper's PS-FHV)."""
    if name not in VEHICLES:
        raise ValueError(f"vehicle = {name!r}: allowed values are {', '.join(VEHICLES)}")
    return VEHICLES[name]() if params is None else VEHICLES[name](base=params)
