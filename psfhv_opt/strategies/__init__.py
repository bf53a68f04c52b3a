"""Energy-management strategies. Each strategy is a callable

    solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *, <options>) -> Result

that neither reads files nor writes results, and whose Result comes from the replay
through the shared model (:func:`psfhv_opt.simulation.replay`). The registry
(:mod:`psfhv_opt.strategies.registry`) names them, with their capabilities and options:
:data:`STRATEGIES`; :func:`run_strategy` runs one by name.
"""

from __future__ import annotations

from psfhv_opt.strategies.registry import (
    REFERENCE,
    STRATEGIES,
    Capabilities,
    StrategySpec,
    get_strategy,
    run_strategy,
    strategy_names,
)

__all__ = [
    "STRATEGIES",
    "REFERENCE",
    "Capabilities",
    "StrategySpec",
    "get_strategy",
    "run_strategy",
    "strategy_names",
]
