"""Component models: pure, vectorised functions with the unit in each name."""

from psfhv_opt.components import engine, flywheel, road_load, transmission

__all__ = ["engine", "flywheel", "road_load", "transmission"]
