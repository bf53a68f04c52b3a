"""``psfhv-opt benchmark``: causal controllers through the shared model, scored against DP.

* :mod:`~.protocol`: what a controller sees and answers (:class:`StepState`,
  :class:`Candidates`, ``factory(params) -> controller``, ``choose``);
* :mod:`~.controllers`: the built-in causal strategies as controllers;
* :mod:`~.suite`: the cycle sets (standard, real-world, random) and the designs files;
* :mod:`~.reference`: DP's reference runs, cached, and the equal-SOC correction;
* :mod:`~.runner`: the loop over controllers, designs and cycles, one scored row each;
* :mod:`~.report`: the table, JSON and figure.

The step loop itself is :func:`psfhv_opt.strategies.controlled.run_controller`.
"""

from psfhv_opt.benchmark.protocol import Candidates, Controller, StepState, load_factory
from psfhv_opt.benchmark.report import summarise, write_report
from psfhv_opt.benchmark.runner import ROW_KEYS, VERDICTS, benchmark
from psfhv_opt.benchmark.suite import cycle_set, load_designs
from psfhv_opt.strategies.controlled import run_controller

__all__ = [
    "benchmark",
    "run_controller",
    "cycle_set",
    "load_designs",
    "write_report",
    "summarise",
    "load_factory",
    "StepState",
    "Candidates",
    "Controller",
    "ROW_KEYS",
    "VERDICTS",
]
