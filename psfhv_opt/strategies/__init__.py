"""Energy-management strategies. Each module ``<name>.py`` defines

    solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, **options) -> Result

that neither reads files nor writes results, and whose Result comes from the forward
re-simulation :func:`psfhv_opt.simulation.simulate` through the shared model.
"""

from __future__ import annotations

import importlib

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.kinematics import check_design
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result

__all__ = ["STRATEGIES", "run_strategy"]

#: CLI name -> module in this package.
STRATEGIES = {
    "ecms": "ecms",
    "adaptive-ecms": "adaptive_ecms",
    "dp": "dp",
    "nlp": "nlp",
}


def run_strategy(name: str, params: PSFHV, cycle: DriveCycle, soc_initial: float,
                 **options) -> Result:
    """Run the strategy called ``name`` (see :data:`STRATEGIES`) and return its Result."""
    if name not in STRATEGIES:
        raise ValueError(f"strategy = {name!r}: allowed values are {', '.join(STRATEGIES)}")
    if not 0.0 <= soc_initial <= 1.0:
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    # the candidate sets assume every mode point is reachable (MODEL.md section 2)
    check_design(params.design)
    module = importlib.import_module(f"psfhv_opt.strategies.{STRATEGIES[name]}")
    return module.solve(params, cycle, soc_initial, **options)
