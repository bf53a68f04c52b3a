"""The backward, quasi-static PS-FHV model (MODEL.md section 4), written once.

Every function here takes the array namespace ``xp`` (:mod:`psfhv_opt.backend`, default
numpy): numpy arrays (many candidates at once, for ECMS and DP) or CasADi symbols (the
NLP). Inputs broadcast against each other. The design ratios (k1, k2, k3, k_fd, k_fw) and
the flywheel inertia may be CasADi symbols too (:meth:`psfhv_opt.params.PSFHV.symbolic`).
The lean functions (``*_rates*``) and :func:`evaluate` are numpy only.

Sign and loss conventions (docs/model.md):

* ``tau_nm`` is the internal torque on ring 3; the output gets f3*tau, the engine node
  supplies f2*tau and the flywheel node f1*tau (lossless lever).
* Transmission losses are ``|tau| * L(N, speeds)``: (1 - eta_pgs) times the lever
  throughput (half the sum of absolute port powers) plus (1 - eta_cvt(N)) times the power
  through the CVT, |tau * N * omega_r| (``loss_model="throughput"``), or the paper's
  lumped (1 - eta_pgs eta_cvt) |P_out| (``loss_model="lumped"``). They are always >= 0 and
  are supplied by the engine when it runs, by the flywheel when the engine is off.
* The final drive multiplies power by eta_fd when it flows to the wheels and divides by it
  when it flows back.
* The 700 W auxiliary load is drawn from the engine when it runs and from the flywheel
  when the engine is off.
* Friction brakes take, in braking, what the powertrain does not: with the engine off the
  flywheel takes ``regen_fraction`` of the braking torque; with the engine on the
  transmission regenerates down to the engine's fuel-cut (motoring) torque.
* Flywheel: dE/dt = -(pwr_fw_w + pwr_spin_w + pwr_fw_brake_w), evaluated at the start of
  each step; a free flywheel at rest at the mean speed of a start from rest; the flywheel
  brake dissipates the rotor's energy when the held mode is entered.

The modules:

* :mod:`~.demand`: the wheel demand through the final drive (:func:`cycle_demand`);
* :mod:`~.lever`: the lever at given speeds, the losses, who supplies them
  (:func:`node_supply`) and the power columns (:func:`lever_powers`, :data:`POWER_KEYS`);
* :mod:`~.engine_on` and :mod:`~.engine_off`: the two evaluations, full and lean, and
  the start of a free flywheel from rest;
* :mod:`~.held`: engine drive with the flywheel held (Eq. 17), the flywheel brake that
  gets the car into it;
* :mod:`~.candidates`: the candidate set of a step (:class:`CandidateSet`: engine off,
  engine on over the ratio nodes, held at its engine speeds, start from rest), evaluated
  on any namespace and decoded; the mode dispatch (:func:`free_flywheel_speed`,
  :func:`decision_rates`);
* :mod:`~.modes`: the :class:`Mode` codes and :func:`evaluate` of decisions.
"""

from psfhv_opt.powertrain.demand import (
    StepDemand,
    cycle_demand,
    final_drive_demand,
    omega_c2_rad_s_from_soc,
    ring_torque_demand_nm,
    vehicle_speed_mps,
    wheel_demand,
    wheel_torque_nm,
)
from psfhv_opt.powertrain.engine_off import engine_off_rates, evaluate_engine_off
from psfhv_opt.powertrain.engine_on import (
    engine_on_rates,
    engine_on_rates_feasible,
    evaluate_engine_on,
    omega_c2_from_rest_rad_s,
)
from psfhv_opt.powertrain.candidates import (
    REGEN_FRACTIONS,
    CandidateSet,
    Part,
    decision_rates,
    free_flywheel_speed,
)
from psfhv_opt.powertrain.held import (
    HELD_SPEED_POINTS,
    SOC_REST,
    evaluate_held,
    flywheel_brake,
    flywheel_brake_ok,
    flywheel_brake_w,
    held_engine_speeds_rad_s,
    held_rates_feasible,
    held_ratio,
)
from psfhv_opt.powertrain.lever import (
    POWER_KEYS,
    NodeSupply,
    engine_off_lever_state,
    lever_powers,
    lever_state,
    node_supply,
    ring_torque_at_engine_power_nm,
    ring_torque_at_flywheel_power_nm,
    spin_loss_w,
    transmission_loss_per_torque,
)
from psfhv_opt.powertrain.modes import Mode, classify_mode, evaluate

__all__ = [
    "Mode",
    "StepDemand",
    "wheel_demand",
    "final_drive_demand",
    "cycle_demand",
    "ring_torque_demand_nm",
    "omega_c2_rad_s_from_soc",
    "evaluate_engine_on",
    "engine_on_rates",
    "engine_on_rates_feasible",
    "evaluate_engine_off",
    "engine_off_rates",
    "transmission_loss_per_torque",
    "lever_state",
    "engine_off_lever_state",
    "NodeSupply",
    "node_supply",
    "ring_torque_at_engine_power_nm",
    "ring_torque_at_flywheel_power_nm",
    "lever_powers",
    "wheel_torque_nm",
    "vehicle_speed_mps",
    "spin_loss_w",
    "evaluate",
    "classify_mode",
    "POWER_KEYS",
    "SOC_REST",
    "HELD_SPEED_POINTS",
    "held_engine_speeds_rad_s",
    "held_ratio",
    "evaluate_held",
    "held_rates_feasible",
    "flywheel_brake_w",
    "flywheel_brake_ok",
    "omega_c2_from_rest_rad_s",
    "flywheel_brake",
    "REGEN_FRACTIONS",
    "CandidateSet",
    "Part",
    "free_flywheel_speed",
    "decision_rates",
]
