"""Direct-collocation NLP (CasADi + Ipopt) over the CVT ratio, its shift rate, the engine
torque and the flywheel SOC, for a fixed engine on/off schedule.

The drive cycle is transcribed on its own steps (1 s on the EPA cycles). Per step k:

* states: flywheel SOC ``soc`` [-] at the step boundaries, and the CVT ratio ``N_k`` [-],
  held over the step (the backward model's zero-order hold, as in
  :func:`psfhv_opt.simulation.simulate`);
* controls: the shift rate ``dn_k`` [1/s] with N_{k+1} = N_k + dt_k dn_k, the engine torque
  ``torque_e_k`` [N m] and, in engine-off braking, the share ``regen_k`` [-] the flywheel
  takes;
* dynamics: dSOC/dt and the fuel rate come from :func:`psfhv_opt.powertrain.evaluate_engine_on`
  and :func:`~psfhv_opt.powertrain.evaluate_engine_off` on CasADi symbols, stepped by
  explicit Euler (default: the exact discretisation of ``simulate``) or collocated by the
  trapezoidal rule, Hermite-Simpson or Radau IIA;
* the engine torque is not free in the quasi-static backward model: the lever fixes it from
  (N, SOC, demand). It is a control tied to the shared model by an equality path
  constraint, which turns the WOT and motoring limits into plain constraints on a variable.
* kinks: the loss model's |x| (e.g. |f1 w_c2|, which changes sign at N = N_fn) and the
  braking branch are not differentiable; each gets a per-step sign, fixed from the warm
  start, with a row that keeps the NLP on that side (an outer loop flips the signs the
  solution pushes against). Each mode's steps are mapped separately, so a step carries
  only its own mode's equations and rows.

The modules, kept apart as problem, transcription and solver (as dymos and rockit do):

* problem: :mod:`~.schedule` (the on/off schedule, the mode of each step, the regenerated
  share), :mod:`~.modes` (the modes: the shared-model evaluation of each, its path rows
  and variable bounds) and :mod:`~.recorder` (the namespace that gives each branch of the
  model a sign symbol);
* transcription: :mod:`~.collocation` (the decision-vector layout and the discretisation
  of the SOC dynamics per method), :mod:`~.branches` (the sign pattern read from the exact
  model, which kink rows to impose or flip, where the kink parameters sit) and
  :mod:`~.transcription` (one cycle's MX graph, :func:`cycle_graph`, also used by the
  co-design NLP; the cached :func:`build_transcription`, bounds and initial guess);
* solver: :mod:`~.ipopt` (one Ipopt solve and the branch-fixing loop, shared with the
  co-design NLP);
* :mod:`~.solve`: the strategy :func:`solve`, which orchestrates them and re-simulates.

The on/off schedule (and which steps brake) comes from DP (default) or ECMS, or any
Result passed as ``schedule``; its trajectory is the warm start. The solution is
re-simulated with :func:`~psfhv_opt.simulation.simulate` on the true model, and that is the
fuel the Result reports. See ``docs/nlp.md``.
"""

from psfhv_opt.strategies.nlp.collocation import METHODS
from psfhv_opt.strategies.nlp.modes import MODES
from psfhv_opt.strategies.nlp.solve import SCHEDULES, solve
from psfhv_opt.strategies.nlp.transcription import Transcription, build_transcription, cycle_graph

__all__ = [
    "METHODS",
    "MODES",
    "SCHEDULES",
    "Transcription",
    "build_transcription",
    "cycle_graph",
    "solve",
]
