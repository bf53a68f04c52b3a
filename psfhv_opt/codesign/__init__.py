"""Gradient-based co-design of the PS-FHV: the gear ratios, the final drive, the flywheel
reduction and size optimised together with the control of every cycle of the objective,
under the paper's performance floor; and the fuel sensitivities to each of them.

* :mod:`~.space`: the design vector (free fields, bounds, scaling);
* :mod:`~.config`: the TOML config (bounds, cycles and weights, constraints, outer loop);
* :mod:`~.constraints`: the lever screen and the steady points (top speed, gradeability)
  as NLP rows through the shared model;
* :mod:`~.launch`: the 0-100 km/h launch as a phase of the NLP;
* :mod:`~.problem`: one round's NLP (design + controls of every cycle, all at once);
* :mod:`~.outer`: the rounds (DP schedule at the current design -> NLP -> new design);
* :mod:`~.sensitivity`: dFuel/dtheta by the envelope theorem, and its finite-difference
  checks;
* :mod:`~.verify`: DP on a fine grid and the performance analyses at a design;
* :mod:`~.report`: the JSON summary, the design file and the figures.

See ``docs/codesign.md``.
"""

from __future__ import annotations

import importlib

# Names resolve on first use (PEP 562), so that importing the CLI module
# psfhv_opt.codesign.cli does not load CasADi and the solvers for every command.
_HOMES = {
    "CodesignConfig": "config",
    "config_from_dict": "config",
    "load_config": "config",
    "CodesignRun": "outer",
    "best_run": "outer",
    "run_codesign": "outer",
    "run_starts": "outer",
    "fd_check_dp": "sensitivity",
    "fd_check_nlp": "sensitivity",
    "sensitivities": "sensitivity",
    "DESIGN_FIELDS": "space",
    "DesignSpace": "space",
    "verify_design": "verify",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module 'psfhv_opt.codesign' has no attribute {name!r}")
    return getattr(importlib.import_module(f"psfhv_opt.codesign.{_HOMES[name]}"), name)
