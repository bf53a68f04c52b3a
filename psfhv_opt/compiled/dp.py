"""The DP recursion of :mod:`psfhv_opt.strategies.dp`, compiled by JAX.

The same problem (:class:`~psfhv_opt.strategies.dp.DPProblem`: grids in the DP's state,
fine steps at rest and at the end, the candidate set, BIG for infeasible, the exact
terminal cost) and the same arithmetic: the candidate set of :mod:`psfhv_opt.powertrain`
and the kernels of :mod:`psfhv_opt.kernels.dp` under ``jax.jit``:

* :func:`backward` is one ``jax.lax.scan`` over the steps, from the last; each step is a
  branch of ``jax.lax.switch`` chosen by its kind (its grid, the next step's grid, at
  rest, last; or padding), so one compiled program runs the whole cycle. The cost-to-go
  between the nodes is the linear one or the boundary method's monotone cubic
  (``cost_to_go``); the boundary method's search for the edge of the feasible set inside
  a cell is not compiled (an edge budget of 0 cells): the scan flags every step whose
  cost-to-go has a node without a feasible path, and the caller takes the numpy path
  there. The cost-to-go of every step is kept on the fine grid's length (coarse steps use
  the first ``soc_grid`` entries). The stage of a coarse moving step is evaluated one
  iteration ahead and reaches the recursion through the loop carry; steps at rest (one
  evaluation per step length, their demand is the same, as in the numpy recursion) and
  the endgame's moving steps on the fine grid are evaluated before the scan. Every
  candidate is evaluated (no pruning): infeasible ones cost BIG, so the row minima are
  the numpy recursion's.
* :func:`forward` is a second ``lax.scan``: at each step the candidate with the least
  stage fuel + cost-to-go at the actual SOC, in float64.

**One program for many runs.** The design ratios and the flywheel inertia, the demand,
the step lengths, the terminal window and the kinds of the steps are inputs of the
compiled program, not constants; the cycle is padded to a multiple of
:data:`STEP_BUCKET` steps (padding steps change nothing), so one compilation serves
every design with the same static part (:func:`~psfhv_opt.compiled.model.static_base`),
grids and bucket, and :func:`backward_designs` maps the recursion over a batch of designs
with ``jax.vmap``. The programs are kept on disk between processes
(:func:`psfhv_opt.compiled.enable_cache`).

Agreement with the numpy recursion (tests/compiled/test_dp.py): with ``dtype="float64"``
the cost-to-go to 1e-9 relative, the same decisions except at exact ties, the replayed
fuel to 1e-9; with float32 (the DP's default) the rounding of XLA's own log, power and
fused arithmetic differs from numpy's (docs/assumptions.md, "Compiled path").
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.compiled import enable_cache, model, require_jax, run_program
from psfhv_opt.components.road_load import grade_angle_rad, road_demand
from psfhv_opt.powertrain.engine_on import fuel_bound_applies, fuel_bound_holds
from psfhv_opt.kernels import dp as kernels
from psfhv_opt.kernels.dp import BIG
from psfhv_opt.params import PSFHV

jax, jnp = require_jax()
XP = model.XP

__all__ = [
    "STEP_BUCKET",
    "PRUNE_CHUNK",
    "PRUNE_BUCKETS",
    "KINDS",
    "kinds_of",
    "Layout",
    "PruneStats",
    "layout",
    "wheel_inputs",
    "backward",
    "backward_designs",
    "forward",
    "forward_decisions",
    "stage_function",
]

#: The cycle's steps are padded to a multiple of this, so that cycles of other lengths
#: reuse one compiled program (padding steps cost a loop iteration each).
STEP_BUCKET = 512
#: Ratio nodes per chunk of the pruned scan (``Layout.prune``): the bound test keeps or
#: drops whole chunks of neighbouring ratios of a node.
PRUNE_CHUNK = 8
#: Node budgets of a chunk in the pruned scan, as shares of the nodes: each chunk of ratio
#: nodes evaluates its surviving nodes in the smallest budget that holds them, all nodes
#: where none does (the fallback, counted) and none where none survives.
PRUNE_BUCKETS = (1 / 16, 1 / 8, 1 / 4, 1 / 2)
#: Every kind of step: (grid of step k is fine, grid of step k + 1 is fine, at rest, last
#: step). A program carries every kind its problem's options allow (:func:`kinds_of`),
#: whatever its cycle holds, so that other cycles reuse it; padding steps come last.
KINDS = tuple(itertools.product((False, True), repeat=4))


def kinds_of(fine_at_rest: bool, endgame: bool) -> tuple:
    """The kinds of step that problems with these options can have: with ``fine_at_rest``
    the steps at rest are on the fine grid; other steps on the fine grid are the endgame's,
    which runs to the end; with an ``endgame`` the last step ends on the fine grid, else
    on the coarse one."""
    out = []
    for fine, fine_next, at_rest, last in KINDS:
        if fine_at_rest and at_rest and not fine:
            continue
        if fine and not at_rest and not (endgame and fine_next):
            continue
        if last and fine_next != endgame:
            continue
        if last and endgame and not fine:
            continue
        out.append((fine, fine_next, at_rest, last))
    return tuple(out)


@dataclass(frozen=True)
class Layout:
    """The static part of a compiled DP: everything that is not an input of the program
    (the design values, the demand, the terminal window and the kinds of the steps are).

    ``rest_fine`` says, per distinct step length at rest (:attr:`Steps.rest_dt_s`),
    whether those steps live on the fine grid; ``fine_moving`` is the number of moving
    steps on the fine grid (the endgame's) the program has room for.
    """

    base: PSFHV
    soc_grid: int
    fine_grid: int
    ratio_grid: int
    state_min: float  # the grids' range in the DP's state (DPProblem.to_soc)
    state_max: float
    state: str  # the DP's state: "uniform" (SOC) or "speed" (sqrt(SOC))
    cost_to_go: str  # "linear" or "boundary" (the monotone cubic on whole cells)
    dtype: str
    steps: int  # the padded number of steps (a multiple of STEP_BUCKET)
    rest_fine: tuple
    fine_moving: int
    kinds: tuple  # kinds_of(...): the branches of the program; padding is len(kinds)
    prune: bool = False  # coarse moving steps that do not brake evaluate the survivors only
    prune_buckets: tuple = PRUNE_BUCKETS  # node budgets of a chunk, shares of the nodes

    @property
    def prune_chunks(self) -> int:
        """Chunks of :data:`PRUNE_CHUNK` ratio nodes per node (the last one padded)."""
        return -(-self.ratio_grid // PRUNE_CHUNK)

    @property
    def prune_sizes(self) -> tuple:
        """The node budgets of a chunk (``prune_buckets`` of the coarse grid's nodes),
        ascending, each below the number of nodes."""
        sizes = {max(1, int(np.ceil(b * self.soc_grid))) for b in self.prune_buckets}
        return tuple(sorted(size for size in sizes if size < self.soc_grid))

    def rest_rows(self, dtype) -> int:
        """Leading nodes of the coarse grid with the flywheel at rest (SOC <= SOC_REST in
        ``dtype``): they start from rest, which the bound does not cover."""
        soc = kernels.state_to_soc(self.grid(False).astype(dtype), self.state)
        return int(np.count_nonzero(soc <= pt.SOC_REST))

    def grid(self, fine: bool) -> np.ndarray:
        """The coarse or the fine grid in the state (float64), as the numpy problem builds
        it."""
        count = self.fine_grid if fine else self.soc_grid
        return np.linspace(self.state_min, self.state_max, count)

    def ratio_grid_nodes(self) -> np.ndarray:
        """The CVT ratio candidates [-] (float64)."""
        design = self.base.design
        return np.linspace(design.n_min, design.n_max, self.ratio_grid)

    def nodes(self, fine: bool, dtype) -> jnp.ndarray:
        return jnp.asarray(self.grid(fine).astype(dtype))

    def ratio_nodes(self, dtype) -> jnp.ndarray:
        return jnp.asarray(self.ratio_grid_nodes().astype(dtype))

    def terminal_cost_g(self, x, window):
        """The numpy recursion's terminal cost [g] at the final state: linear penalty
        outside the window ``window`` = (final SOC [-], half-width [-], penalty [g])."""
        soc_final, half_width, penalty = window
        return kernels.window_penalty_g(
            kernels.state_to_soc(x, self.state), soc_final, half_width, penalty, xp=XP
        )

    def between_nodes(self, values):
        """What the cost-to-go between the nodes of one step's node ``values`` needs: the
        values themselves (linear), or the boundary method's monotone cubic on the whole
        cells, its four coefficients per cell side by side (S, 4) (one gather per state),
        in float64 from the node values and stored in their dtype, as the numpy
        BoundaryCostToGo keeps them. Computed once per step on the fine grid's length (a
        coarse grid's values padded with BIG give its cells). The cells' feasible
        weights are not needed here: a cell with an infeasible lower node holds BIG, and
        one with only its lower node feasible (an edge) makes the caller fall back."""
        if self.cost_to_go == "linear":
            return values
        a, b, c, d, _, _ = kernels.cubic_cells(values.astype(jnp.float64), xp=XP)
        return jnp.stack([a, b, c, d], axis=-1).astype(values.dtype)

    def to_go(self, cells, index, weight, dtype=None):
        """The cost-to-go at located states from :meth:`between_nodes`' ``cells``, in
        ``dtype`` (default their dtype)."""
        if self.cost_to_go == "linear":
            return kernels.interpolate(cells, index, weight, dtype, xp=XP)
        coef = jnp.take(cells, index, axis=0, mode="clip")
        if dtype is not None:
            coef = coef.astype(dtype)
        a, b, c, d = (coef[..., i] for i in range(4))
        return a + weight * (b + weight * (c + weight * d))

    def candidates(self, dtype) -> pt.CandidateSet:
        """The candidate set on the ratio nodes in ``dtype``."""
        return model.candidate_set(self.base, self.ratio_nodes(dtype))


@dataclass(frozen=True)
class Steps:
    """The inputs of a compiled DP that describe its steps, padded to ``Layout.steps``
    (numpy): each step's kind (an index into ``Layout.kinds``, padding
    ``len(Layout.kinds)``), its row in the table of stages at rest or on the fine grid (0 for
    coarse moving steps), whether it is a coarse moving step; the moving steps on the
    fine grid (padded with step 0); the distinct step lengths [s] at rest (padded with
    1 s); the terminal window (final SOC [-], half-width [-], penalty [g per unit SOC])."""

    n_steps: int
    kind_index: np.ndarray
    table_index: np.ndarray
    coarse_moving: np.ndarray
    fine_moving: np.ndarray
    rest_dt_s: np.ndarray
    window: np.ndarray


def layout(problem) -> tuple[Layout, Steps]:
    """The :class:`Layout` of a :class:`~psfhv_opt.strategies.dp.DPProblem` and its
    :class:`Steps`."""
    model.check_supported(problem.params)
    n, fine, rest, dt = problem.n_steps, problem.fine_steps, problem.at_rest, problem.demand.dt_s
    padded = STEP_BUCKET * -(-n // STEP_BUCKET)
    endgame = bool(fine[n])
    fine_at_rest = bool(np.all(np.asarray(fine[:n])[np.asarray(rest, dtype=bool)]))
    kinds = kinds_of(fine_at_rest, endgame)
    step_kinds = [(bool(fine[k]), bool(fine[k + 1]), bool(rest[k]), k == n - 1) for k in range(n)]
    if not set(step_kinds) <= set(kinds):  # a problem built by hand: its own kinds
        kinds = tuple(sorted(set(kinds) | set(step_kinds)))
    kind_index = np.full(padded, len(kinds), dtype=np.int32)
    kind_index[:n] = [kinds.index(kind) for kind in step_kinds]
    step_rest = [(float(dt[k]), bool(fine[k])) if rest[k] else None for k in range(n)]
    rest_keys = sorted({key for key in step_rest if key is not None}) or [(1.0, True)]
    fine_moving = [k for k in range(n) if fine[k] and not rest[k]]
    room = max(1, int(problem.endgame_steps), len(fine_moving))
    spec = Layout(
        base=model.static_base(problem.params),
        soc_grid=int(problem.grid_nodes.size),
        fine_grid=int(problem.endgame_grid.size),
        ratio_grid=int(problem.ratio_nodes.size),
        state_min=float(problem.grid_nodes[0]),
        state_max=float(problem.grid_nodes[-1]),
        state=problem.state,
        cost_to_go=problem.cost_to_go,
        dtype=np.dtype(problem.dtype).name,
        steps=padded,
        rest_fine=tuple(f for _, f in rest_keys),
        fine_moving=room,
        kinds=kinds,
        prune=bool(problem.prune_candidates) and fuel_bound_holds(problem.params),
        prune_buckets=PRUNE_BUCKETS,
    )
    for name, got, want in (
        ("grid_nodes", spec.grid(False), problem.grid_nodes),
        ("endgame_grid", spec.grid(True), problem.endgame_grid),
        ("ratio_nodes", spec.ratio_grid_nodes(), problem.ratio_nodes),
    ):
        if not np.array_equal(got, want):
            raise ValueError(
                f"DPProblem.{name}: the compiled DP supports equally spaced grids "
                "only; use the numpy path"
            )
    table_index = np.zeros(padded, dtype=np.int32)
    for k in range(n):
        if rest[k]:
            table_index[k] = rest_keys.index(step_rest[k])
        elif fine[k]:
            table_index[k] = fine_moving.index(k)
    coarse_moving = np.zeros(padded, dtype=bool)
    coarse_moving[:n] = ~np.asarray(fine[:n], dtype=bool) & ~np.asarray(rest, dtype=bool)
    fine_index = np.zeros(room, dtype=np.int32)
    fine_index[: len(fine_moving)] = fine_moving
    window = np.array([problem.soc_final, problem.window_half_width, problem.soc_penalty_g])
    return spec, Steps(
        n,
        kind_index,
        table_index,
        coarse_moving,
        fine_index,
        np.array([dt_s for dt_s, _ in rest_keys]),
        window,
    )


def wheel_inputs(
    params: PSFHV, cycle, steps: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step wheel speed [rad/s], wheel torque [N m] and step length [s] (float64): the
    design-independent demand; the compiled programs apply the final drive themselves.
    ``steps`` pads them (at rest, 1 s steps) to that many."""
    road = road_demand(
        params.vehicle,
        cycle.step_speed_mps,
        cycle.step_accel_mps2,
        grade_angle_rad(cycle.step_grade_percent),
    )
    shape = np.shape(cycle.step_speed_mps)
    full = lambda x: np.broadcast_to(np.asarray(x, dtype=float), shape).copy()  # noqa: E731
    out = full(road.omega_wheel_rad_s), full(road.torque_wheel_nm), full(cycle.dt_s)
    if steps is None:
        return out
    pad = steps - shape[0]
    return tuple(np.concatenate([a, np.full(pad, fill)]) for a, fill in zip(out, (0.0, 0.0, 1.0)))


def _locate(spec: Layout, fine: bool, x, dtype):
    """In-grid mask, lower node index and weight of the states ``x`` on the coarse or fine
    grid (:func:`psfhv_opt.kernels.dp.locate`)."""
    return kernels.locate(spec.grid(fine), x, dtype)


def _stage(
    spec: Layout,
    params,
    fine: bool,
    at_rest: bool,
    omega_c3,
    torque_c3,
    dt_s,
    n_held,
    omega_c2_start,
    dtype,
    with_on: bool = True,
):
    """Stage data of one step on its grid: per part of the candidate set (engine on at
    every ratio node, engine off with regen 1 and 0, engine on with the flywheel held at
    the step's held ratios ``n_held`` (H,)) the fuel [g] (BIG where infeasible) and the
    next state (of the next SOC, :func:`psfhv_opt.kernels.dp.soc_to_state`).
    ``omega_c2_start`` (R,) [rad/s]: the start from rest per ratio node, read at SOC 0.

    The held candidates all end at rest (state 0 exactly, as in
    :func:`psfhv_opt.strategies.dp.stages.held_part`) from every SOC the flywheel brake can
    stop, with a fuel that does not depend on the SOC: they are one column here, the
    least-fuel held ratio of the step (the same row minima as every ratio). At rest only
    the least-fuel feasible ratio is kept (tau = 0, so every ratio gives the same next
    SOC), as in the numpy recursion; with standstill charging (A16) the ratios give
    different next SOCs, and all are kept. Without ``with_on`` the engine-on part is BIG
    (a pruned step evaluates it in the recursion, :func:`_pruned_on_min`).
    """
    nodes = spec.nodes(fine, dtype)[:, None]
    soc = kernels.state_to_soc(nodes, spec.state)
    big = dtype(BIG)
    cset = spec.candidates(dtype)
    if with_on:
        on = cset.engine_on(params, omega_c3, torque_c3, soc, omega_c2_start[None, :], xp=XP)
        feasible = on.feasible
        fuel, soc_next = on.fuel_rate_g_s * dt_s, soc + on.soc_rate_per_s * dt_s
    else:
        feasible = jnp.zeros((soc.shape[0], spec.ratio_grid), bool)
        fuel = soc_next = jnp.zeros((soc.shape[0], spec.ratio_grid), dtype)
    if at_rest and not spec.base.vehicle.standstill_charging:
        best = jnp.argmin(jnp.where(feasible, fuel, big), axis=-1)[:, None]
        feasible, fuel, soc_next = (
            jnp.take_along_axis(a, best, axis=-1) for a in (feasible, fuel, soc_next)
        )
    off = cset.engine_off(params, omega_c3, torque_c3, soc, xp=XP)
    off_next = soc + off.soc_rate_per_s * dt_s
    off_fuel = jnp.where(jnp.broadcast_to(off.feasible, off_next.shape), dtype(0.0), big)
    held_fuel, _, engine_ok = cset.held_engine(params, omega_c3, torque_c3, n_held, xp=XP)
    held_best = jnp.min(jnp.where(engine_ok, held_fuel * dt_s, big))
    brake_ok, _ = pt.flywheel_brake(params, soc, dt_s, xp=XP)
    held_cost = jnp.where(brake_ok, held_best, big)
    state = lambda x: kernels.soc_to_state(x, spec.state, xp=XP)  # noqa: E731
    return (
        jnp.where(feasible, fuel, big),
        state(soc_next),
        off_fuel,
        state(off_next),
        held_cost,
        jnp.zeros(held_cost.shape, dtype),
    )


def _step_inputs(spec: Layout, params64, omega_c3, torque_c3, dt_s, dtype):
    """The held ratios (..., H) and the starts from rest (..., R) of steps with carrier-3
    speed, torque and length as given (scalars or (..., 1)): in float64, at the ratio
    nodes of the working precision, then cast to it (as DPProblem.held_ratios and
    DPProblem.start_speeds)."""
    cset = model.candidate_set(params64, spec.ratio_nodes(dtype).astype(jnp.float64))
    held_n = cset.held_ratios(params64, omega_c3, xp=XP).astype(dtype)
    start = cset.start_speeds(params64, omega_c3, torque_c3, dt_s, xp=XP).astype(dtype)
    return held_n, start


def _pad_rows(stage, rows: int):
    return tuple(jnp.pad(a, ((0, rows - a.shape[0]), (0, 0)), constant_values=BIG) for a in stage)


def _tables(spec: Layout, params, params64, fine_inputs, rest_dt_s, dtype):
    """Stages that do not change along the cycle or are few, evaluated before the scan:
    per step length at rest the stage at rest, and the stage of every moving step on the
    fine grid (the endgame); padded to the fine grid's rows. Both are materialised
    arrays, so the recursion's gathers read their indices from memory."""
    rest = []
    for i, fine in enumerate(spec.rest_fine):
        dt = rest_dt_s[i]
        extra = _step_inputs(spec, params64, 0.0, 0.0, dt, dtype)
        rest.append(
            _pad_rows(
                _stage(spec, params, fine, True, 0.0, 0.0, dt.astype(dtype), *extra, dtype),
                spec.fine_grid,
            )
        )
    rest = tuple(jnp.stack(parts) for parts in zip(*rest))
    moving_fine = jax.vmap(
        lambda w3, t3, dt, n_held, start: _stage(
            spec, params, True, False, w3, t3, dt, n_held, start, dtype
        )
    )(*fine_inputs)
    return rest, moving_fine


def _cell_minima(spec: Layout, cells):
    """The least cost-to-go of each cell of :meth:`Layout.between_nodes`' ``cells`` (its
    two ends: the cubic is monotone on every cell, :func:`psfhv_opt.kernels.dp.cell_minima`;
    the linear one too), BIG where infeasible."""
    if spec.cost_to_go == "linear":
        upper = jnp.concatenate([cells[1:], cells[-1:]])
        return jnp.minimum(cells, upper)
    a = cells[:, 0]
    return jnp.minimum(a, a + cells[:, 1] + cells[:, 2] + cells[:, 3])


def _range_minimum(values, lo, hi):
    """min(values[lo .. hi]) for index arrays lo <= hi (a sparse table: two gathers per
    query)."""
    n = values.shape[0]
    levels = [values]
    while 2 ** len(levels) <= n:
        half = 2 ** (len(levels) - 1)
        prev = levels[-1]
        levels.append(jnp.minimum(prev, jnp.concatenate([prev[half:], prev[-half:]])))
    table = jnp.stack(levels).reshape(-1)
    level = 31 - jax.lax.clz(hi - lo + 1)
    return jnp.minimum(
        jnp.take(table, level * n + lo), jnp.take(table, level * n + hi + 1 - (1 << level))
    )


def _on_row_minima(spec: Layout, fine_next: bool, cells_next, fuel, x_next, dtype):
    """The least engine-on total (stage fuel [g] + cost-to-go) of each row of candidates
    with ``fuel`` (BIG where infeasible) and next states ``x_next``."""
    # materialised before the gathers: XLA must not fuse the model into them
    fuel, x_next = jax.lax.optimization_barrier((fuel, x_next))
    inside, index, weight = _locate(spec, fine_next, x_next, dtype)
    total = jnp.where(inside, fuel, dtype(BIG)) + spec.to_go(cells_next, index, weight)
    return jnp.min(total, axis=-1)


def _pruned_on_min(spec: Layout, params, fine_next: bool, cells_next, reached, demand, dtype):
    """The engine-on part of a coarse moving step that does not brake, from the candidates
    that may still be a node's best: per node the least engine-on total [g] (BIG where
    none), whether a chunk fell back to every node, the surviving (node, chunk) pairs and
    the engine-on candidates evaluated.

    The test is the numpy recursion's (:func:`psfhv_opt.strategies.dp.stages.
    _bounded_candidates`) on chunks of :data:`PRUNE_CHUNK` ratios: the fuel lower bound of
    :meth:`~psfhv_opt.powertrain.CandidateSet.engine_on_bound` (the same physics, traced)
    plus the least cost-to-go over the cells the chunk's next states reach (one cell
    wider on each side, for rounding) is a lower bound of every total in the chunk; a
    chunk whose bound cannot tie ``reached`` (S,) [g] (the other parts' least totals) or
    the exact total of the node's most promising candidate
    (:func:`psfhv_opt.kernels.dp.may_reach`) holds no node's best. Each chunk then
    evaluates its surviving nodes exactly, in the smallest of the static budgets
    :attr:`Layout.prune_sizes` that holds them (every node where none does); the nodes at
    rest (a start from rest) are evaluated whole."""
    w3, t3, dt, start = demand
    big = dtype(BIG)
    rows, chunks, width = spec.soc_grid, spec.prune_chunks, PRUNE_CHUNK
    count_next = spec.fine_grid if fine_next else spec.soc_grid
    cells = cells_next[:count_next]
    state = lambda x: kernels.soc_to_state(x, spec.state, xp=XP)  # noqa: E731
    soc = kernels.state_to_soc(spec.nodes(False, dtype)[:, None], spec.state)
    ratio = spec.ratio_nodes(dtype)
    padded = jnp.concatenate([ratio, jnp.full(chunks * width - ratio.size, ratio[-1])])
    cset = spec.candidates(dtype)
    soc_rate, fuel_lower = cset.engine_on_bound(params, w3, t3, soc, xp=XP)
    fill = ((0, 0), (0, chunks * width - ratio.size))
    lower = jnp.pad(fuel_lower * dt, fill, constant_values=np.inf).reshape(rows, chunks, width)
    x_next = jnp.pad(state(soc + soc_rate * dt), fill, mode="edge").reshape(rows, chunks, width)
    finite = lower < np.inf
    grid = spec.grid(fine_next)
    scale = dtype((count_next - 1) / (grid[-1] - grid[0]))

    def cell(x):
        pos = jnp.clip((x - dtype(grid[0])) * scale, -2.0, count_next + 1.0)
        return jnp.floor(pos).astype(jnp.int32)

    lo = jnp.clip(cell(jnp.min(jnp.where(finite, x_next, np.inf), -1)) - 1, 0, count_next - 1)
    hi = jnp.clip(cell(jnp.max(jnp.where(finite, x_next, -np.inf), -1)) + 1, 0, count_next - 1)
    to_go_lower = _range_minimum(_cell_minima(spec, cells), lo, jnp.maximum(lo, hi))
    to_go_lower = jnp.where(to_go_lower < kernels.FEASIBLE_BELOW, to_go_lower, np.inf)
    candidate_lower = lower + to_go_lower[..., None]  # (S, C, W)
    chunk_lower = jnp.min(candidate_lower, -1)
    # the exact total of each node's most promising candidate: a total it reaches
    first = jnp.minimum(jnp.argmin(candidate_lower.reshape(rows, -1), -1), ratio.size - 1)
    one = pt.CandidateSet(ratio[first][:, None]).engine_on(
        params, w3, t3, soc, start[first][:, None], xp=XP
    )
    one_total = _on_row_minima(
        spec,
        fine_next,
        cells,
        jnp.where(one.feasible, one.fuel_rate_g_s * dt, big),
        state(soc + one.soc_rate_per_s * dt),
        dtype,
    )
    at_rest = jnp.arange(rows) < spec.rest_rows(dtype)
    survive = kernels.may_reach(chunk_lower, jnp.minimum(reached, one_total), xp=XP)
    survive = survive & ~at_rest[:, None]
    counts = jnp.count_nonzero(survive, axis=0)  # surviving nodes per chunk (C,)

    def evaluate(soc_rows, n_ratio, omega_start=None):
        on = pt.CandidateSet(n_ratio).engine_on(params, w3, t3, soc_rows, omega_start, xp=XP)
        fuel = jnp.where(on.feasible, on.fuel_rate_g_s * dt, big)
        return _on_row_minima(
            spec, fine_next, cells, fuel, state(soc_rows + on.soc_rate_per_s * dt), dtype
        )

    def bucket(size):
        def run(best, column, n_ratio):
            if size == 0:
                return best
            if size == rows:  # every node of the chunk (the rows at rest: below)
                return jnp.minimum(best, jnp.where(at_rest, big, evaluate(soc, n_ratio)))
            row = jnp.nonzero(column, size=size, fill_value=rows)[0]
            chunk_min = evaluate(soc[jnp.minimum(row, rows - 1)], n_ratio)
            return best.at[row].min(chunk_min, mode="drop")

        return run

    sizes = (0, *spec.prune_sizes, rows)
    buckets = [bucket(size) for size in sizes]
    bounds = jnp.asarray(sizes[:-1], jnp.int32)

    def chunk(best, c):
        # the chunk's ratio nodes as one (W,) row, so that the model's per-ratio terms are
        # evaluated once per ratio, not per candidate (as on the whole grid)
        n_ratio = jax.lax.dynamic_slice(padded, (c * width,), (width,))
        which = jnp.count_nonzero(bounds < counts[c])
        best = jax.lax.switch(which, buckets, best, survive[:, c], n_ratio)
        return best, jnp.asarray(sizes, jnp.int32)[which]

    best, evaluated = jax.lax.scan(chunk, jnp.full(rows, big, dtype), jnp.arange(chunks))
    rest = spec.rest_rows(dtype)
    if rest:  # the nodes at rest start from rest: every candidate
        best = best.at[:rest].min(evaluate(soc[:rest], ratio, start[None, :]))
    best = jnp.minimum(jnp.minimum(best, one_total), big)
    dense = jnp.any(evaluated == rows)
    survivors = jnp.count_nonzero(survive).astype(jnp.int32)
    return best, dense, survivors, (jnp.sum(evaluated) * width).astype(jnp.int32)


def _branch(spec: Layout, kind: tuple, tables, window, params):
    """The backward step of one kind: the cost-to-go [g] at the nodes of step k (padded to
    the fine grid's length with BIG) from that of step k + 1 and the step's stage, and
    whether a node has no feasible path."""
    fine, fine_next, at_rest, last = kind
    count, count_next = (spec.fine_grid if f else spec.soc_grid for f in (fine, fine_next))
    rest, moving_fine = tables
    dtype = jnp.dtype(spec.dtype).type
    big = dtype(BIG)

    prunable_kind = spec.prune and not (fine or at_rest or last)
    zero = jnp.asarray(0, jnp.int32)
    no_stats = (jnp.asarray(False), jnp.asarray(False), zero, zero)

    def step(cells_next, coarse_stage, table_index, current):
        if at_rest:
            stage = tuple(a[table_index, :count] for a in rest)
        elif fine:
            stage = tuple(a[table_index, :count] for a in moving_fine)
        else:
            stage = coarse_stage
        parts = []
        for fuel, x_next in zip(stage[0::2], stage[1::2]):  # the parts of the stage
            inside, index, weight = _locate(spec, fine_next, x_next, dtype)
            parts.append((jnp.where(inside, fuel, big), index, weight, x_next, None))
        if last:

            def to_go(_index, _weight, x_next):
                # the window in the working precision, as numpy rounds Python floats
                return spec.terminal_cost_g(x_next, window.astype(dtype)).astype(dtype)
        else:

            def to_go(index, weight, _x_next):
                return spec.to_go(cells_next, index, weight)

        best = kernels.step_values(parts, to_go, dtype, xp=XP)
        stats = no_stats
        if prunable_kind:
            prunable, *demand = current

            def pruned(best):
                on_best, *stats = _pruned_on_min(
                    spec, params, fine_next, cells_next, best, demand, dtype
                )
                return jnp.minimum(best, on_best), (jnp.asarray(True), *stats)

            best, stats = jax.lax.cond(prunable, pruned, lambda best: (best, no_stats), best)
        # a node without a feasible path: the numpy boundary cost-to-go would search its
        # cells' edges, which this program does not (the caller falls back to numpy)
        edges = jnp.any(best >= kernels.FEASIBLE_BELOW)
        values = jnp.concatenate([best, jnp.full(spec.fine_grid - count, big, dtype)])
        return values, edges, stats

    return step


def _padding_branch(spec: Layout):
    dtype = jnp.dtype(spec.dtype).type

    def step(_cells_next, _coarse_stage, _table_index, _current):
        zero = jnp.asarray(0, jnp.int32)
        stats = (jnp.asarray(False), jnp.asarray(False), zero, zero)
        return jnp.full(spec.fine_grid, dtype(BIG), dtype), jnp.asarray(False), stats

    return step


def _backward_impl(
    spec: Layout,
    design,
    omega_wheel,
    torque_wheel,
    dt_s,
    kind_index,
    table_index,
    coarse_moving,
    fine_index,
    rest_dt_s,
    window,
):
    """The scan. Each iteration consumes the coarse stage of its step from the carry and
    evaluates the stage of the step before it (software pipelining): the stage reaches the
    recursion as a loop-carried array, so XLA cannot fuse the model into the gathers of
    the interpolation (which would evaluate it once per gathered element, unvectorised)."""
    dtype = jnp.dtype(spec.dtype).type
    params = model.traced_params(spec.base, design.astype(dtype))
    params64 = model.traced_params(spec.base, design)
    omega_c3, torque_c3 = model.c3_demand(params64, omega_wheel, torque_wheel)
    held_n, start = _step_inputs(
        spec, params64, omega_c3[:, None], torque_c3[:, None], dt_s[:, None], dtype
    )
    omega_c3, torque_c3, dt_c = (a.astype(dtype) for a in (omega_c3, torque_c3, dt_s))
    fine_inputs = tuple(a[fine_index] for a in (omega_c3, torque_c3, dt_c, held_n, start))
    tables = _tables(spec, params, params64, fine_inputs, rest_dt_s, dtype)
    branches = [_branch(spec, kind, tables, window, params) for kind in spec.kinds]
    branches.append(_padding_branch(spec))

    def coarse_stage(w3, t3, dt, n_held, omega_start, with_on=True):
        return _stage(spec, params, False, False, w3, t3, dt, n_held, omega_start, dtype, with_on)

    rows = spec.soc_grid
    empty = tuple(
        jnp.full((rows, width), BIG, dtype)
        for width in (spec.ratio_grid, spec.ratio_grid, 2, 2, 1, 1)
    )

    # which stage a step needs: 0 none, 1 every candidate, 2 all but the engine-on part
    # (a pruned step evaluates it in the recursion, against the next cost-to-go)
    if spec.prune:
        last_kind = jnp.asarray([k[3] for k in spec.kinds] + [False])[kind_index]
        prunable = coarse_moving & ~last_kind & fuel_bound_applies(omega_c3, torque_c3)
    else:  # not from the demand: under vmap over designs it would batch the switch below
        prunable = jnp.zeros_like(coarse_moving)
    which = jnp.where(coarse_moving, jnp.where(prunable, 2, 1), 0)
    stage_kinds = [
        lambda *_: empty,
        coarse_stage,
        lambda *inputs: coarse_stage(*inputs, with_on=False),
    ]

    def stage_or_empty(compute, *inputs):
        return jax.lax.switch(compute, stage_kinds, *inputs)

    # The stage of step k - 1 (for k = 0: nothing), computed while step k recurses.
    previous = lambda a: jnp.concatenate([a[:1] * 0, a[:-1]])  # noqa: E731
    xs = (
        kind_index,
        table_index,
        (prunable, omega_c3, torque_c3, dt_c, start),
        previous(which),
        previous(omega_c3),
        previous(torque_c3),
        previous(dt_c),
        previous(held_n),
        previous(start),
    )

    def body(carry, x):
        cells_next, stage = carry
        kind, index, current, compute, *inputs = x
        values, edges, stats = jax.lax.switch(kind, branches, cells_next, stage, index, current)
        return (
            (spec.between_nodes(values), stage_or_empty(compute, *inputs)),
            (values, edges, stats),
        )

    last = dt_c.shape[0] - 1
    first_stage = stage_or_empty(
        which[last], omega_c3[last], torque_c3[last], dt_c[last], held_n[last], start[last]
    )
    # read by padding steps only (the last step reads the terminal cost)
    cells_end = spec.between_nodes(jnp.full(spec.fine_grid, BIG, dtype))
    _, (values, edges, stats) = jax.lax.scan(body, (cells_end, first_stage), xs, reverse=True)
    return values, edges, stats


def _backward_designs_impl(spec: Layout, designs, *args):
    return jax.vmap(lambda design: _backward_impl(spec, design, *args)[:2])(designs)


_backward_jit = jax.jit(_backward_impl, static_argnums=0)
_backward_designs_jit = jax.jit(_backward_designs_impl, static_argnums=0)


def _check_cycle(problem, cycle) -> None:
    if cycle.n_steps != problem.n_steps:
        raise ValueError(
            f"cycle has {cycle.n_steps} steps, the DP problem {problem.n_steps}: "
            "pass the cycle the problem was built from"
        )


def _step_arguments(problem, spec: Layout, steps: Steps, cycle) -> tuple:
    _check_cycle(problem, cycle)
    return (
        *wheel_inputs(problem.params, cycle, spec.steps),
        steps.kind_index,
        steps.table_index,
        steps.coarse_moving,
        steps.fine_moving,
        steps.rest_dt_s,
        steps.window,
    )


@dataclass(frozen=True)
class PruneStats:
    """What the pruned scan (``Layout.prune``) did, per step (n_steps,): whether the step
    was pruned (a coarse moving step that does not brake), whether a chunk of it fell
    back to every node (its survivors overflowed the largest budget), its surviving
    (node, chunk) pairs and the engine-on candidates its chunks evaluated (budgets
    included: a budget is evaluated whole)."""

    pruned: np.ndarray
    dense: np.ndarray
    survivors: np.ndarray
    evaluated: np.ndarray

    def engine_on_evaluated(self, problem) -> tuple[int, int]:
        """(engine-on candidates evaluated, engine-on candidates on the grid) of the moving
        steps (the numpy recursion's ``dp_engine_on_evaluated``/``_grid``): a pruned step
        evaluates its chunks' budgets, each node's most promising candidate and its nodes
        at rest whole; the other moving steps every candidate."""
        n_on = problem.ratio_nodes.size
        moving = ~np.asarray(problem.at_rest, dtype=bool)
        grid = sum(problem.nodes_at(k).size * n_on for k in np.flatnonzero(moving))
        rows = problem.grid_nodes.size
        rest_rows = int(np.count_nonzero(problem.to_soc(problem.grid_nodes) <= pt.SOC_REST))
        full = moving & ~self.pruned
        evaluated = sum(problem.nodes_at(k).size * n_on for k in np.flatnonzero(full))
        evaluated += int(self.evaluated[self.pruned].sum())
        evaluated += int(np.count_nonzero(self.pruned)) * (rows + rest_rows * n_on)
        return int(evaluated), int(grid)


def backward(problem, cycle, design=None, *, with_stats: bool = False):
    """The backward scan: the cost-to-go [g] of steps 0 .. n_steps - 1, shape
    (n_steps, fine_grid) in the problem's dtype (row k holds step k's grid,
    :meth:`DPProblem.nodes_at`, first, then BIG), and per step whether a node of it has
    no feasible path (bool, (n_steps,)): with the boundary cost-to-go the numpy
    recursion searches the cells next to such a node for the edge of the feasible set,
    which this program does not (its edge budget is 0 cells), so a caller takes the
    numpy path when any step has one. ``design`` overrides
    :func:`~psfhv_opt.compiled.model.design_vector` of the problem's parameters (the same
    static part). With ``problem.prune_candidates`` the coarse moving steps that do not
    brake evaluate only the engine-on candidates that may be a node's best (the same
    values); ``with_stats`` adds the :class:`PruneStats`."""
    spec, steps = layout(problem)
    design = model.design_vector(problem.params) if design is None else np.asarray(design, float)
    arguments = _step_arguments(problem, spec, steps, cycle)
    enable_cache()
    with jax.enable_x64(True):
        values, edges, stats = run_program("dp_backward", _backward_jit, spec, design, *arguments)
        n = problem.n_steps
        out = np.asarray(values[:n]), np.asarray(edges[:n])
        if not with_stats:
            return out
        return (*out, PruneStats(*(np.asarray(a)[:n] for a in stats)))


def backward_designs(problem, cycle, designs) -> tuple[np.ndarray, np.ndarray]:
    """:func:`backward` for a batch of designs (shape (D, 6)) in one vmapped program;
    returns the values (D, n_steps, fine_grid) and the edge flags (D, n_steps)."""
    spec, steps = layout(problem)
    arguments = _step_arguments(problem, spec, steps, cycle)
    enable_cache()
    with jax.enable_x64(True):
        values, edges = _backward_designs_jit(spec, np.asarray(designs, dtype=float), *arguments)
        n = problem.n_steps
        return np.asarray(values[:, :n]), np.asarray(edges[:, :n])


def _forward_impl(
    spec: Layout,
    design,
    omega_wheel,
    torque_wheel,
    dt_s,
    next_fine,
    last,
    values_next,
    soc_initial,
    window,
):
    f64 = jnp.float64
    params = model.traced_params(spec.base, design)
    omega_c3, torque_c3 = model.c3_demand(params, omega_wheel, torque_wheel)
    cset = spec.candidates(f64)
    held_n = cset.held_ratios(params, omega_c3[:, None], xp=XP)
    start = cset.start_speeds(params, omega_c3[:, None], torque_c3[:, None], dt_s[:, None], xp=XP)

    def body(soc, xs):
        w3, t3, dt, n_held, omega_start, fine_next, is_last, values = xs
        soc_now = soc[None]
        on, off, held = cset.evaluate(
            params, w3, t3, dt, soc_now, held_n=n_held, omega_start=omega_start, xp=XP
        )
        off_feasible = jnp.broadcast_to(off.feasible, off.soc_rate_per_s.shape)
        held_ok = jnp.broadcast_to(held.feasible, n_held.shape)
        fuel = jnp.concatenate(
            [
                jnp.where(on.feasible, on.fuel_rate_g_s * dt, BIG),
                jnp.where(off_feasible, 0.0, BIG),
                jnp.where(held_ok, held.fuel_rate_g_s * dt, BIG),
            ]
        )
        soc_next = jnp.concatenate(
            [
                soc_now + on.soc_rate_per_s * dt,
                soc_now + off.soc_rate_per_s * dt,
                jnp.zeros(n_held.shape, f64),
            ]
        )
        x_next = kernels.soc_to_state(soc_next, spec.state, xp=XP)
        located = [_locate(spec, fine, x_next, f64) for fine in (False, True)]
        inside, index, weight = (
            jnp.where(fine_next, fine_part, coarse_part) for coarse_part, fine_part in zip(*located)
        )
        to_go = jnp.where(inside, spec.to_go(spec.between_nodes(values), index, weight, f64), BIG)
        to_go = jnp.where(is_last, spec.terminal_cost_g(x_next, window), to_go)
        total = fuel + to_go
        best = XP.argmin(total)
        # no candidate reaches the next step's feasible set though some is feasible: the
        # state lies in a band the cost-to-go between the nodes does not see
        stranded = (total[best] >= kernels.FEASIBLE_BELOW) & jnp.any(fuel < kernels.FEASIBLE_BELOW)
        return soc_next[best], (best, soc_next[best], stranded)

    xs = (omega_c3, torque_c3, dt_s, held_n, start, next_fine, last, values_next)
    _, (best, soc, stranded) = jax.lax.scan(body, jnp.asarray(soc_initial, f64), xs)
    return best, soc, stranded


_forward_jit = jax.jit(_forward_impl, static_argnums=0)


def forward_decisions(problem, cycle, values: np.ndarray, soc_initial: float, design=None):
    """Policy from the cost-to-go at the actual SOC (float64), as the numpy
    ``policy.decisions``: returns (engine_on, n_ratio, regen_fraction, flywheel_held, soc,
    stranded), soc of length n_steps + 1, n_ratio nan where the engine is off and the held
    ratio where the flywheel is held, stranded the number of steps at which no candidate
    reached the next step's feasible set (the check for bands inside cells whose two
    nodes are feasible: the numpy policy then steers to the nearest feasible state, this
    one only counts). ``values`` is :func:`backward`'s values."""
    spec, steps = layout(problem)
    _check_cycle(problem, cycle)
    design = model.design_vector(problem.params) if design is None else np.asarray(design, float)
    n, padded = problem.n_steps, spec.steps
    values_next = np.full((padded, spec.fine_grid), BIG, dtype=problem.dtype)
    values_next[: n - 1] = np.asarray(values)[1:]
    next_fine = np.zeros(padded, dtype=bool)
    next_fine[:n] = problem.fine_steps[1:]
    last = np.arange(padded) == n - 1
    enable_cache()
    with jax.enable_x64(True):
        best, soc, stranded = run_program(
            "dp_forward",
            _forward_jit,
            spec,
            design,
            *wheel_inputs(problem.params, cycle, padded),
            next_fine,
            last,
            values_next,
            np.float64(soc_initial),
            steps.window,
        )
        best, soc = np.asarray(best)[:n], np.asarray(soc)[:n]
        stranded = int(np.count_nonzero(np.asarray(stranded)[:n]))
    engine_on, n_ratio, regen, held = problem.candidate_set().decode(best, problem.held_ratios)
    return (engine_on, n_ratio, regen, held, np.concatenate([[float(soc_initial)], soc]), stranded)


def forward(problem, cycle, values: np.ndarray, soc_initial: float, design=None):
    """(engine_on, n_ratio, regen_fraction, soc) of :func:`forward_decisions` (engine on
    includes the held steps)."""
    engine_on, n_ratio, regen, _, soc, _ = forward_decisions(
        problem, cycle, values, soc_initial, design
    )
    return engine_on, n_ratio, regen, soc


def _one_stage_impl(
    spec: Layout, fine: bool, at_rest: bool, design, omega_wheel, torque_wheel, dt_s
):
    """:func:`_stage` of one step from its wheel demand, with the casts of
    :func:`_backward_impl` (the demand through the float64 design, then the dtype)."""
    dtype = jnp.dtype(spec.dtype).type
    params = model.traced_params(spec.base, design.astype(dtype))
    params64 = model.traced_params(spec.base, design)
    omega_c3, torque_c3 = model.c3_demand(params64, omega_wheel, torque_wheel)
    held_n, start = _step_inputs(spec, params64, omega_c3, torque_c3, dt_s, dtype)
    return _stage(
        spec,
        params,
        fine,
        at_rest,
        omega_c3.astype(dtype),
        torque_c3.astype(dtype),
        dt_s.astype(dtype),
        held_n,
        start,
        dtype,
    )


_one_stage_jit = jax.jit(_one_stage_impl, static_argnums=(0, 1, 2))


def stage_function(problem, cycle, design=None):
    """``stage(k)``: the stage of step k on its grid (every candidate but one held
    column: no pruning), compiled: per part (engine on, engine off, held) the fuel [g]
    (BIG where infeasible) and the next state, numpy arrays in the problem's dtype
    (:func:`_stage`; the numpy recursion's values to rounding)."""
    spec, _ = layout(problem)
    _check_cycle(problem, cycle)
    design = model.design_vector(problem.params) if design is None else np.asarray(design, float)
    omega_wheel, torque_wheel, dt_s = wheel_inputs(problem.params, cycle)
    enable_cache()

    def stage(k: int) -> tuple:
        with jax.enable_x64(True):
            out = _one_stage_jit(
                spec,
                bool(problem.fine_steps[k]),
                bool(problem.at_rest[k]),
                design,
                omega_wheel[k],
                torque_wheel[k],
                dt_s[k],
            )
            return tuple(np.asarray(a, problem.dtype) for a in out)

    return stage
