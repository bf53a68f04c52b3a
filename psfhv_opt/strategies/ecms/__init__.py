"""Equivalent consumption minimisation (ECMS, paper Sec. 4.4, Eq. 33) over a drive cycle.

At each step ECMS picks, among the admissible candidates, the one with the least
equivalent power

    P_fuel + s * (P_fw + P_spin)   [W],

where P_fw + P_spin = -E_max dSOC/dt is the net power drawn from the flywheel and s [-] is
the equivalence factor. The modules, in the order a pass uses them:

* :mod:`~.candidates`: the candidate set (CVT ratio grid, engine off with and without
  regeneration), its evaluation through :mod:`psfhv_opt.powertrain`, admissibility;
* :mod:`~.step_loop`: the pass body, the least equivalent power step by step, for any
  candidate source (it also serves the comparison vehicles' ECMS);
* :mod:`~.exact` and :mod:`~.linearised`: the exact and the fast method of a pass;
* :mod:`~.passes`: :func:`run_pass`, one pass at a factor that is a float or a callable
  of (step, SOC, speed, acceleration), and its Result;
* :mod:`~.tuning`: the equivalence-factor search (one root-finder for every ECMS here);
* :mod:`~.trim`: the regeneration trim, a terminal correction when no s lands;
* :mod:`~.tuned`: tuned ECMS, the strategy ``ecms`` (:func:`solve`).

Adaptive ECMS (:mod:`psfhv_opt.strategies.adaptive_ecms`) is another law on
:func:`run_pass`. Every Result comes from :func:`psfhv_opt.simulation.simulate`
replaying the chosen decisions.
"""

from psfhv_opt.strategies.ecms.candidates import DEFAULT_RATIO_POINTS, decode, ratio_grid
from psfhv_opt.strategies.ecms.linearised import PassCache
from psfhv_opt.strategies.ecms.passes import (
    BLOCK_STEPS,
    METHODS,
    EcmsPass,
    factor_range,
    law_pass_result,
    pass_replay,
    pass_result,
    run_pass,
)
from psfhv_opt.strategies.ecms.tuned import solve
from psfhv_opt.strategies.ecms.tuning import DEFAULT_BRACKET, find_equivalence_factor

__all__ = [
    "solve",
    "run_pass",
    "pass_replay",
    "pass_result",
    "law_pass_result",
    "factor_range",
    "EcmsPass",
    "PassCache",
    "ratio_grid",
    "decode",
    "find_equivalence_factor",
    "DEFAULT_RATIO_POINTS",
    "DEFAULT_BRACKET",
    "METHODS",
    "BLOCK_STEPS",
]
