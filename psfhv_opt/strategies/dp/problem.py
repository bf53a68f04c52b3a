"""The PS-FHV DP problem: grids, per-step demand and terminal window (validated options).

State: flywheel SOC [-] on ``soc_grid`` equally spaced nodes in [soc_min, soc_max]; a fine
grid of at least 2001 nodes on the last ``endgame_steps`` steps, the end and (by default)
every step at rest. Controls per step: engine on at each of ``ratio_grid`` equally spaced
CVT ratios in [n_min, n_max]; engine off with regen_fraction 1 and 0; engine on with the
flywheel held at the engine speeds of :func:`psfhv_opt.powertrain.held_engine_speeds_rad_s`
(their ratios per step in ``held_ratios``; the next SOC is exactly 0, the grid's first
node when soc_min = 0). Terminal cost: a linear penalty outside the final-SOC window,
evaluated at the continuous final SOC.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.kernels import dp as kernels
from psfhv_opt.params import PSFHV
from psfhv_opt.strategies.dp.core import DEFAULT_BOUNDARY_POINTS, check_method
from psfhv_opt.strategies.dp.memory import check_memory

__all__ = [
    "DPProblem",
    "build_problem",
    "DEFAULT_SOC_GRID",
    "DEFAULT_RATIO_GRID",
    "DEFAULT_SOC_SPACING",
    "SWEEP_SOC_GRID",
    "DTYPES",
]

#: Default grids, chosen by the measured bias against 4801 nodes equally spaced in SOC
#: (studies/dp_grid_bias.py, psfhv_opt/data/dp_grid_bias.csv, docs/dp.md): 2001 nodes
#: equally spaced in flywheel speed are +0.11 % (UDDS), -0.00 % (HWFET), -0.04 % (WLTC),
#: within the 0.3 % asked (1601 such nodes are +0.39 % on UDDS; the former 2401 nodes
#: equally spaced in SOC +0.40 %). Halving the ratio spacing changes the fuel by < 0.3 %.
DEFAULT_SOC_GRID = 2001
DEFAULT_RATIO_GRID = 101
#: The default spacing of the SOC nodes: equally spaced in flywheel speed (docs/dp.md).
DEFAULT_SOC_SPACING = "speed"
#: The sweep's default SOC grid (with DEFAULT_SOC_SPACING): the coarsest measured count
#: within the 0.5 % asked on UDDS, HWFET and WLTC (+0.48 %, +0.03 %, -0.03 %; 901 nodes
#: are +0.51 % on UDDS, the former 301 nodes equally spaced in SOC +3.4 %).
SWEEP_SOC_GRID = 1001

DTYPES = {"float32": np.float32, "float64": np.float64}
#: Share of the final-SOC window the terminal cost treats as free: the optimum hugs the
#: window edge, and aiming inside it keeps round-off differences between the recursion
#: and the replay from landing just outside.
WINDOW_AIM = 0.98


@dataclass(frozen=True)
class DPProblem:
    """Grids, per-step demand and terminal window of one DP run (SI units, SOC in [-])."""

    params: PSFHV
    demand: pt.StepDemand
    grid_nodes: np.ndarray  # (S,) float64, the coarse grid, equally spaced in the state
    ratio_nodes: np.ndarray  # (R,) float64
    endgame_grid: np.ndarray  # the fine grid (steps at rest, the endgame and the end), state
    endgame_steps: int
    fine_steps: np.ndarray  # (n_steps + 1,) bool: the state of step k lives on the fine grid
    at_rest: np.ndarray  # (n_steps,) bool: the car stands still (no wheel torque)
    soc_final: float
    soc_final_tol: float
    soc_penalty_g: float  # [g per unit SOC] outside the window
    dtype: type
    held_ratios: np.ndarray  # (n_steps, H) float64: N [-] of the held candidates per step
    cost_to_go: str = "boundary"  # the representation (psfhv_opt.strategies.dp.cost_to_go)
    boundary_points: int = DEFAULT_BOUNDARY_POINTS  # stage points inside an edge cell
    # (n_steps, R) float64 [rad/s]: the starts from rest of the recursion's engine-on
    # candidates (at the ratio nodes in the working precision), None if no node is at rest
    start_speeds: np.ndarray | None = None
    #: the spacing of the grids, which is the DP's state: "uniform" (equally spaced in SOC,
    #: the state is the SOC) or "speed" (equally spaced in flywheel speed: the state is
    #: sqrt(SOC), the speed as a share of its maximum)
    state: str = "uniform"
    #: the held candidates' engine side of every step, per dtype (stages.held_tables)
    held_cache: dict = field(default_factory=dict, compare=False, repr=False)
    #: whether the numpy recursion evaluates only the engine-on candidates that may be a
    #: node's best (a fuel lower bound from the lever: the same values; stages.stage).
    #: Off by default: on this machine it evaluates a third of the candidates but takes
    #: as long (docs/dp.md, "Fewer candidates")
    prune_candidates: bool = False
    #: engine-on candidates on the grids and those evaluated (stages._sparse_on_part)
    evaluations: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n_steps(self) -> int:
        return self.demand.n_steps

    @property
    def n_candidates(self) -> int:
        return self.ratio_nodes.size + 2 + self.held_ratios.shape[1]

    def candidate_set(self, dtype=np.float64) -> pt.CandidateSet:
        """The step's candidates (:class:`powertrain.CandidateSet`) with the ratio nodes in
        ``dtype``: engine on at ``ratio_nodes``, engine off, held at the engine speeds of
        :func:`psfhv_opt.powertrain.held_engine_speeds_rad_s`."""
        return pt.CandidateSet.for_ratios(self.params, self.ratio_nodes.astype(dtype))

    def nodes_at(self, k: int) -> np.ndarray:
        """The grid of step k (0 .. n_steps), in the state (:meth:`to_soc`)."""
        return self.endgame_grid if self.fine_steps[k] else self.grid_nodes

    @property
    def soc_nodes(self) -> np.ndarray:
        """The coarse grid's SOC [-] (float64)."""
        return self.to_soc(self.grid_nodes)

    @property
    def endgame_nodes(self) -> np.ndarray:
        """The fine grid's SOC [-] (float64)."""
        return self.to_soc(self.endgame_grid)

    def to_soc(self, x):
        """SOC [-] at the DP state ``x`` (in its dtype)."""
        return kernels.state_to_soc(x, self.state)

    def to_state(self, soc):
        """The DP state at SOC [-] (in its dtype); -1, off every grid, below SOC 0."""
        return kernels.soc_to_state(soc, self.state)

    def terminal_cost_g(self, x):
        """Terminal cost [g] at the final state: linear penalty outside the final-SOC
        window."""
        return kernels.window_penalty_g(
            self.to_soc(np.asarray(x)), self.soc_final, self.window_half_width, self.soc_penalty_g
        )

    @property
    def window_half_width(self) -> float:
        """Half-width [-] of the final-SOC window the terminal cost treats as free."""
        return self.soc_final_tol * WINDOW_AIM


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} = {value!r}: must be an integer >= {minimum}")
    return int(value)


def _check_range(name: str, value, lo: float, hi: float) -> float:
    if not isinstance(value, (int, float, np.floating)) or not lo <= float(value) <= hi:
        raise ValueError(f"{name} = {value!r}: allowed range is [{lo}, {hi}]")
    return float(value)


def build_problem(
    params: PSFHV,
    cycle: DriveCycle,
    soc_initial: float,
    *,
    soc_grid: int = DEFAULT_SOC_GRID,
    ratio_grid: int = DEFAULT_RATIO_GRID,
    soc_min: float = 0.0,
    soc_max: float = 1.0,
    soc_final: float | None = None,
    soc_final_tol: float = 1e-3,
    soc_penalty_g: float = 1e4,
    endgame_steps: int = 10,
    fine_at_rest: bool = True,
    dtype: str = "float32",
    cost_to_go: str = "boundary",
    boundary_points: int = DEFAULT_BOUNDARY_POINTS,
    soc_spacing: str = DEFAULT_SOC_SPACING,
    prune_candidates: bool = False,
) -> DPProblem:
    """Validate the options and set up the grids (see :func:`psfhv_opt.strategies.dp.solve`
    for their meaning)."""
    soc_grid = _check_int("soc_grid", soc_grid, 2)
    ratio_grid = _check_int("ratio_grid", ratio_grid, 2)
    soc_min = _check_range("soc_min", soc_min, 0.0, 1.0)
    soc_max = _check_range("soc_max", soc_max, 0.0, 1.0)
    if soc_min >= soc_max:
        raise ValueError(f"soc_min = {soc_min} must be below soc_max = {soc_max}")
    soc_initial = _check_range("soc_initial", soc_initial, soc_min, soc_max)
    soc_final = (
        soc_initial if soc_final is None else _check_range("soc_final", soc_final, soc_min, soc_max)
    )
    soc_final_tol = _check_range("soc_final_tol", soc_final_tol, 0.0, 1.0)
    soc_penalty_g = _check_range("soc_penalty_g", soc_penalty_g, 0.0, 1e12)
    endgame_steps = _check_int("endgame_steps", endgame_steps, 0)
    if dtype not in DTYPES:
        raise ValueError(f"dtype = {dtype!r}: allowed values are {', '.join(DTYPES)}")
    check_method(cost_to_go, boundary_points)
    state = soc_spacing
    design = params.design
    demand = pt.cycle_demand(params, cycle)
    dn_reach = design.dn_max_per_s * float(np.min(demand.dt_s))
    if dn_reach < design.n_max - design.n_min:
        raise ValueError(
            f"design.dn_max_per_s = {design.dn_max_per_s} with a {np.min(demand.dt_s):g} s step "
            f"reaches only dN = {dn_reach:g} < n_max - n_min = {design.n_max - design.n_min:g}; "
            "this DP treats N as a free control and needs dn_max_per_s * dt >= n_max - n_min"
        )
    if state not in kernels.STATES:
        raise ValueError(f"soc_spacing = {state!r}: allowed values are {', '.join(kernels.STATES)}")
    lo, hi = kernels.soc_to_state(np.array([soc_min, soc_max]), state)
    # Endgame grid: at most half the window per SOC spacing at the window, so that the
    # window holds >= 4 nodes.
    # (d SOC / d state a window's width above its upper end: the widest SOC spacing in the
    # window and the cell beyond it)
    dsoc_dx = float(
        kernels.soc_per_state(
            kernels.soc_to_state(min(soc_final + 2.0 * soc_final_tol, soc_max), state), state
        )
    )
    fine = max(soc_grid, int(np.ceil((hi - lo) * dsoc_dx / max(soc_final_tol / 2, 1e-6))) + 1)
    check_memory(cycle.n_steps, fine, ratio_grid, soc_grid=soc_grid, ratio_grid=ratio_grid)
    grid_nodes = np.linspace(lo, hi, soc_grid)
    endgame_grid = np.linspace(lo, hi, fine)
    endgame_steps = min(endgame_steps, demand.n_steps)
    at_rest = (demand.omega_c3_rad_s == 0) & (demand.torque_c3_nm == 0)
    fine_steps = np.zeros(demand.n_steps + 1, dtype=bool)
    fine_steps[demand.n_steps - endgame_steps :] = endgame_steps > 0
    if fine_at_rest:
        fine_steps[:-1] |= at_rest
    ratio_nodes = np.linspace(design.n_min, design.n_max, ratio_grid)
    candidates = pt.CandidateSet.for_ratios(params, ratio_nodes.astype(DTYPES[dtype]))
    omega_c3 = np.asarray(demand.omega_c3_rad_s)[:, None]
    held_ratios = candidates.held_ratios(params, omega_c3)
    start_speeds = None
    if soc_min <= pt.SOC_REST:
        # every step's at once (elementwise: the values of one step at a time)
        start_speeds = candidates.start_speeds(
            params,
            omega_c3,
            np.asarray(demand.torque_c3_nm)[:, None],
            np.asarray(demand.dt_s)[:, None],
        )
    return DPProblem(
        params=params,
        demand=demand,
        grid_nodes=grid_nodes,
        endgame_grid=endgame_grid,
        endgame_steps=endgame_steps,
        fine_steps=fine_steps,
        at_rest=at_rest,
        ratio_nodes=ratio_nodes,
        soc_final=soc_final,
        soc_final_tol=soc_final_tol,
        soc_penalty_g=soc_penalty_g,
        dtype=DTYPES[dtype],
        held_ratios=held_ratios,
        cost_to_go=cost_to_go,
        boundary_points=int(boundary_points),
        start_speeds=start_speeds,
        state=state,
        prune_candidates=bool(prune_candidates),
    )
