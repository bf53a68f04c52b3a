"""Energy-management strategies. Each strategy is a callable

    solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, **options) -> Result

that neither reads files nor writes results, and whose Result comes from the forward
re-simulation :func:`psfhv_opt.simulation.simulate` through the shared model.
:data:`STRATEGIES` names them; :func:`run_strategy` runs one by name.
"""

from __future__ import annotations

from psfhv_opt.cycles import DriveCycle, check_cycle_size
from psfhv_opt.kinematics import check_design
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.strategies import adaptive_ecms, dp, ecms, ecms_oracle, launch_reserve_ecms

__all__ = ["STRATEGIES", "run_strategy"]


def _nlp(params: PSFHV, cycle: DriveCycle, soc_initial: float, **options) -> Result:
    """:func:`psfhv_opt.strategies.nlp.solve`, imported on first use: it loads CasADi."""
    from psfhv_opt.strategies import nlp

    return nlp.solve(params, cycle, soc_initial, **options)


#: CLI name -> the strategy's solve callable.
STRATEGIES = {
    "ecms": ecms.solve,
    "adaptive-ecms": adaptive_ecms.solve,
    "launch-reserve-ecms": launch_reserve_ecms.solve,
    "ecms-oracle": ecms_oracle.solve,
    "dp": dp.solve,
    "nlp": _nlp,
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
    check_cycle_size(cycle)
    return STRATEGIES[name](params, cycle, soc_initial, **options)
