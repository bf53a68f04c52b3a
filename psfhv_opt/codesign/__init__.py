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

from psfhv_opt.codesign.config import CodesignConfig, config_from_dict, load_config
from psfhv_opt.codesign.outer import CodesignRun, best_run, run_codesign, run_starts
from psfhv_opt.codesign.sensitivity import fd_check_dp, fd_check_nlp, sensitivities
from psfhv_opt.codesign.space import DESIGN_FIELDS, DesignSpace
from psfhv_opt.codesign.verify import verify_design

__all__ = ["CodesignConfig", "CodesignRun", "DESIGN_FIELDS", "DesignSpace", "best_run",
           "config_from_dict", "fd_check_dp", "fd_check_nlp", "load_config", "run_codesign",
           "run_starts", "sensitivities", "verify_design"]
