"""The controller protocol of ``psfhv-opt benchmark``: what a causal controller sees at a
step, and what it answers.

A controller is made by a **factory** ``factory(params) -> controller`` (``params`` the
design, :class:`~psfhv_opt.params.PSFHV`; a factory is named ``pkg.module:factory`` on
the command line). The harness makes a fresh controller for every run (one design, one
cycle, one initial SOC) and then

1. calls ``controller.reset(soc_initial)`` if the controller has a ``reset``;
2. at every step k, in step order, calls ``controller.choose(state, candidates) -> i``
   with the step's :class:`StepState` and its admissible :class:`Candidates`, and applies
   candidate ``i`` (an ``int`` in ``0 .. candidates.size - 1``);
3. stops the run with status ``infeasible`` at a step with no admissible candidate (the
   result names the step and the cause); a controller that raises, or answers anything
   but a valid index, ends the run with status ``error``.

The controller sees the present step only: its demand (mean speed and acceleration, from
the cycle's samples at k and k + 1, as a driver's pedal gives it), the SOC reached and the
previous CVT ratio. Nothing of the cycle ahead is passed, so every controller run through
the harness is causal unless it reads the future elsewhere (the ECMS oracle, a non-causal
diagnostic, is built with DP's cost-to-go for that reason).

The candidates are the shared candidate set of ECMS (docs/ecms.md): engine on at every
CVT ratio of the ratio grid, engine off with the flywheel taking all or none of a braking
torque, engine on with the flywheel held; those that the shared model says are feasible,
within the shift limit from the previous ratio, with the next SOC in [0, 1]. Their order
is the set's column order (engine on by ratio, engine off, held by engine speed).
"""

from __future__ import annotations

import importlib
from typing import Protocol, runtime_checkable

from psfhv_opt.strategies.controlled import MODES, Candidates, StepState

__all__ = ["StepState", "Candidates", "Controller", "MODES", "load_factory"]


@runtime_checkable
class Controller(Protocol):
    """A causal controller: ``choose`` returns the index of the candidate to apply."""

    def choose(self, state: StepState, candidates: Candidates) -> int: ...


def load_factory(spec: str):
    """The factory named by ``pkg.module:factory`` (imported); ValueError with one line
    if the module or the name is missing or the object is not callable."""
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ValueError(f"controller {spec!r}: expected 'pkg.module:factory'")
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ValueError(f"controller {spec!r}: expected 'pkg.module:factory'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"controller {spec!r}: cannot import {module_name!r} ({exc})") from None
    factory = module
    for part in attr.split("."):
        factory = getattr(factory, part, None)
        if factory is None:
            raise ValueError(f"controller {spec!r}: {module_name!r} has no {attr!r}")
    if not callable(factory):
        raise ValueError(f"controller {spec!r}: {attr!r} is not callable")
    return factory
