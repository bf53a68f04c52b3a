"""The DP recursion of :mod:`psfhv_opt.strategies.dp`, compiled by JAX.

The same problem (:class:`~psfhv_opt.strategies.dp.DPProblem`: grids, fine steps at rest
and at the end, candidates, BIG for infeasible, the linear cost-to-go
(``cost_to_go="linear"``; the boundary one is not compiled), exact terminal cost) and the same arithmetic, traced from the shared model
(:mod:`psfhv_opt.compiled.model`):

* :func:`backward` is one ``jax.lax.scan`` over the steps, from the last; each step is a
  branch of ``jax.lax.switch`` chosen by its kind (its grid, the next step's grid, at
  rest, last), so one compiled program runs the whole cycle. The cost-to-go of every step
  is kept on the fine grid's length (coarse steps use the first ``soc_grid`` entries).
  The stage of a coarse moving step is evaluated one iteration ahead and reaches the
  recursion through the loop carry; steps at rest (one evaluation per step length, their
  demand is the same, as in the numpy recursion) and the endgame's moving steps on the
  fine grid are evaluated before the scan. Every candidate is evaluated (no pruning):
  infeasible ones cost BIG, so the row minima are the numpy recursion's.
* :func:`forward` is a second ``lax.scan``: at each step the candidate with the least
  stage fuel + cost-to-go at the actual SOC, in float64.

The design ratios and the flywheel inertia are inputs of the compiled program, not
constants: one compilation serves every design with the same static part
(:func:`~psfhv_opt.compiled.model.static_base`), grids and cycle length, and
:func:`backward_designs` maps the recursion over a batch of designs with ``jax.vmap``.

Agreement with the numpy recursion (tests/compiled/test_dp.py): with ``dtype="float64"``
the cost-to-go to 1e-9 relative, the same decisions except at exact ties, the replayed
fuel to 1e-9; with float32 (the DP's default) the rounding of XLA's own log, power and
fused arithmetic differs from numpy's, and the fuel and the value at the initial SOC agree
to 2e-3 (docs/assumptions.md, "Compiled path").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psfhv_opt.compiled import model, require_jax
from psfhv_opt.components.road_load import grade_angle_rad, road_demand
from psfhv_opt.kernels import dp as kernels
from psfhv_opt.kernels.dp import BIG
from psfhv_opt.params import PSFHV

jax, jnp = require_jax()
XP = model.XP

__all__ = ["Layout", "layout", "wheel_inputs", "backward", "backward_designs", "forward",
           "forward_decisions", "stage_function"]


@dataclass(frozen=True)
class Layout:
    """The static part of a compiled DP: everything but the design values and the demand.

    ``kinds`` lists the distinct (grid of step k is fine, grid of step k + 1 is fine, at
    rest, last step) of the cycle, ``rest_keys`` the distinct (step length [s], fine grid)
    of its steps at rest.
    """

    base: PSFHV
    soc_grid: int
    fine_grid: int
    ratio_grid: int
    soc_min: float
    soc_max: float
    soc_final: float
    window_half_width: float
    soc_penalty_g: float
    dtype: str
    kinds: tuple
    rest_keys: tuple

    def soc_nodes(self, fine: bool) -> np.ndarray:
        """The coarse or the fine SOC grid [-] (float64), as the numpy problem builds it."""
        count = self.fine_grid if fine else self.soc_grid
        return np.linspace(self.soc_min, self.soc_max, count)

    def ratio_grid_nodes(self) -> np.ndarray:
        """The CVT ratio candidates [-] (float64)."""
        design = self.base.design
        return np.linspace(design.n_min, design.n_max, self.ratio_grid)

    def nodes(self, fine: bool, dtype) -> jnp.ndarray:
        return jnp.asarray(self.soc_nodes(fine).astype(dtype))

    def ratio_nodes(self, dtype) -> jnp.ndarray:
        return jnp.asarray(self.ratio_grid_nodes().astype(dtype))

    def terminal_cost_g(self, soc):
        """The numpy recursion's terminal cost [g] (linear penalty outside the window)."""
        return kernels.window_penalty_g(soc, self.soc_final, self.window_half_width,
                                        self.soc_penalty_g, xp=XP)

    def candidates(self, dtype) -> "model.pt.CandidateSet":
        """The candidate set on the ratio nodes in ``dtype``."""
        return model.candidate_set(self.base, self.ratio_nodes(dtype))


@dataclass(frozen=True)
class _Steps:
    """Per step (numpy): the index of its kind in ``Layout.kinds``, its row in the table
    of stages at rest or on the fine grid (0 for coarse moving steps), whether it is a
    coarse moving step; and the moving steps on the fine grid."""

    kind_index: np.ndarray
    table_index: np.ndarray
    coarse_moving: np.ndarray
    fine_moving: tuple


def layout(problem) -> tuple[Layout, _Steps]:
    """The :class:`Layout` of a :class:`~psfhv_opt.strategies.dp.DPProblem` and its steps."""
    model.check_supported(problem.params)
    n, fine, rest, dt = problem.n_steps, problem.fine_steps, problem.at_rest, problem.demand.dt_s
    step_kinds = [(bool(fine[k]), bool(fine[k + 1]), bool(rest[k]), k == n - 1) for k in range(n)]
    kinds = tuple(sorted(set(step_kinds)))
    step_rest = [(float(dt[k]), bool(fine[k])) if rest[k] else None for k in range(n)]
    rest_keys = tuple(sorted({key for key in step_rest if key is not None}))
    spec = Layout(base=model.static_base(problem.params), soc_grid=int(problem.soc_nodes.size),
                  fine_grid=int(problem.endgame_nodes.size),
                  ratio_grid=int(problem.ratio_nodes.size),
                  soc_min=float(problem.soc_nodes[0]), soc_max=float(problem.soc_nodes[-1]),
                  soc_final=float(problem.soc_final),
                  window_half_width=float(problem.window_half_width),
                  soc_penalty_g=float(problem.soc_penalty_g),
                  dtype=np.dtype(problem.dtype).name, kinds=kinds, rest_keys=rest_keys)
    for name, got, want in (("soc_nodes", spec.soc_nodes(False), problem.soc_nodes),
                            ("endgame_nodes", spec.soc_nodes(True), problem.endgame_nodes),
                            ("ratio_nodes", spec.ratio_grid_nodes(), problem.ratio_nodes)):
        if not np.array_equal(got, want):
            raise ValueError(f"DPProblem.{name}: the compiled DP supports equally spaced grids "
                             "only; use the numpy path")
    kind_index = np.array([kinds.index(kind) for kind in step_kinds], dtype=np.int32)
    fine_moving = tuple(k for k in range(n) if fine[k] and not rest[k])
    table_index = np.zeros(n, dtype=np.int32)
    for k in range(n):
        if rest[k]:
            table_index[k] = rest_keys.index(step_rest[k])
        elif fine[k]:
            table_index[k] = fine_moving.index(k)
    coarse_moving = ~np.asarray(fine[:n], dtype=bool) & ~np.asarray(rest, dtype=bool)
    return spec, _Steps(kind_index, table_index, coarse_moving, fine_moving)


def wheel_inputs(params: PSFHV, cycle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step wheel speed [rad/s], wheel torque [N m] and step length [s] (float64): the
    design-independent demand; the compiled programs apply the final drive themselves."""
    road = road_demand(params.vehicle, cycle.step_speed_mps, cycle.step_accel_mps2,
                       grade_angle_rad(cycle.step_grade_percent))
    shape = np.shape(cycle.step_speed_mps)
    full = lambda x: np.broadcast_to(np.asarray(x, dtype=float), shape).copy()  # noqa: E731
    return full(road.omega_wheel_rad_s), full(road.torque_wheel_nm), full(cycle.dt_s)


def _locate(spec: Layout, fine: bool, soc, dtype):
    """In-grid mask, lower node index and weight of ``soc`` on the coarse or fine grid
    (:func:`psfhv_opt.kernels.dp.locate`)."""
    return kernels.locate(spec.soc_nodes(fine), soc, dtype)


def _stage(spec: Layout, params, fine: bool, at_rest: bool, omega_c3, torque_c3, dt_s,
           n_held, omega_c2_start, dtype):
    """Stage data of one step on its grid: per part of the candidate set (engine on at
    every ratio node, engine off with regen 1 and 0, engine on with the flywheel held at
    the step's held ratios ``n_held`` (H,)) the fuel [g] (BIG where infeasible) and the
    next SOC [-] (exactly 0 for the held part, as in
    :func:`psfhv_opt.strategies.dp.stages.held_part`). ``omega_c2_start`` (R,)
    [rad/s]: the start from rest per ratio node, read at SOC 0.

    At rest only the least-fuel feasible ratio is kept (tau = 0, so every ratio gives the
    same next SOC), as in the numpy recursion; with standstill charging (A16) the ratios
    give different next SOCs, and all are kept.
    """
    nodes = spec.nodes(fine, dtype)[:, None]
    big = dtype(BIG)
    on, off, held = spec.candidates(dtype).evaluate(
        params, omega_c3, torque_c3, dt_s, nodes, held_n=n_held,
        omega_start=omega_c2_start[None, :], xp=XP)
    feasible = on.feasible
    fuel, soc_next = on.fuel_rate_g_s * dt_s, nodes + on.soc_rate_per_s * dt_s
    if at_rest and not spec.base.vehicle.standstill_charging:
        best = jnp.argmin(jnp.where(feasible, fuel, big), axis=-1)[:, None]
        feasible, fuel, soc_next = (jnp.take_along_axis(a, best, axis=-1)
                                    for a in (feasible, fuel, soc_next))
    off_next = nodes + off.soc_rate_per_s * dt_s
    off_fuel = jnp.where(jnp.broadcast_to(off.feasible, off_next.shape), dtype(0.0), big)
    held_ok = jnp.broadcast_to(held.feasible, (nodes.shape[0], n_held.shape[0]))
    held_fuel = jnp.where(held_ok, held.fuel_rate_g_s * dt_s, big)
    return (jnp.where(feasible, fuel, big), soc_next, off_fuel, off_next, held_fuel,
            jnp.zeros(held_fuel.shape, dtype))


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
    return tuple(jnp.pad(a, ((0, rows - a.shape[0]), (0, 0)), constant_values=BIG)
                 for a in stage)


def _tables(spec: Layout, params, fine_steps, fine_inputs, rest_inputs, dtype):
    """Stages that do not change along the cycle or are few, evaluated before the scan:
    per rest key the stage at rest (``rest_inputs``: its held ratios and starts from
    rest), and the stage of every moving step on the fine grid (the endgame); padded to
    the fine grid's rows. Both are materialised arrays, so the recursion's gathers read
    their indices from memory."""
    rest = [_pad_rows(_stage(spec, params, fine, True, 0.0, 0.0, dtype(dt), *extra, dtype),
                      spec.fine_grid) for (dt, fine), extra in zip(spec.rest_keys, rest_inputs)]
    rest = tuple(jnp.stack(parts) for parts in zip(*rest)) if rest else None
    moving_fine = None
    if fine_steps:
        moving_fine = jax.vmap(lambda w3, t3, dt, n_held, start: _stage(
            spec, params, True, False, w3, t3, dt, n_held, start, dtype))(*fine_inputs)
    return rest, moving_fine


def _branch(spec: Layout, kind: tuple, tables):
    """The backward step of one kind: the cost-to-go [g] at the nodes of step k (padded to
    the fine grid's length with BIG) from that of step k + 1 and the step's stage."""
    fine, fine_next, at_rest, last = kind
    count, count_next = (spec.fine_grid if f else spec.soc_grid for f in (fine, fine_next))
    rest, moving_fine = tables
    dtype = jnp.dtype(spec.dtype).type
    big = dtype(BIG)

    def step(values_next, coarse_stage, table_index):
        if at_rest:
            stage = tuple(a[table_index, :count] for a in rest)
        elif fine:
            stage = tuple(a[table_index, :count] for a in moving_fine)
        else:
            stage = coarse_stage
        parts = []
        for fuel, soc_next in zip(stage[0::2], stage[1::2]):  # the parts of the stage
            inside, index, weight = _locate(spec, fine_next, soc_next, dtype)
            parts.append((jnp.where(inside, fuel, big), index, weight, soc_next, None))
        if last:
            def to_go(_index, _weight, soc_next):
                return spec.terminal_cost_g(soc_next).astype(dtype)
        else:
            def to_go(index, weight, _soc_next):
                return kernels.interpolate(values_next[:count_next], index, weight, xp=XP)
        best = kernels.step_values(parts, to_go, dtype, xp=XP)
        return jnp.concatenate([best, jnp.full(spec.fine_grid - count, big, dtype)])

    return step


def _backward_impl(spec: Layout, design, omega_wheel, torque_wheel, dt_s, kind_index,
                   table_index, coarse_moving, fine_moving_steps, values_end):
    """The scan. Each iteration consumes the coarse stage of its step from the carry and
    evaluates the stage of the step before it (software pipelining): the stage reaches the
    recursion as a loop-carried array, so XLA cannot fuse the model into the gathers of
    the interpolation (which would evaluate it once per gathered element, unvectorised)."""
    dtype = jnp.dtype(spec.dtype).type
    params = model.traced_params(spec.base, design.astype(dtype))
    params64 = model.traced_params(spec.base, design)
    omega_c3, torque_c3 = model.c3_demand(params64, omega_wheel, torque_wheel)
    held_n, start = _step_inputs(spec, params64, omega_c3[:, None], torque_c3[:, None],
                                 dt_s[:, None], dtype)
    rest_inputs = [_step_inputs(spec, params64, 0.0, 0.0, dt, dtype) for dt, _ in spec.rest_keys]
    omega_c3, torque_c3, dt_s = (a.astype(dtype) for a in (omega_c3, torque_c3, dt_s))
    fine_index = np.asarray(fine_moving_steps, dtype=int)
    fine_inputs = tuple(a[fine_index] for a in (omega_c3, torque_c3, dt_s, held_n, start))
    tables = _tables(spec, params, len(fine_moving_steps), fine_inputs, rest_inputs, dtype)
    branches = [_branch(spec, kind, tables) for kind in spec.kinds]

    def coarse_stage(w3, t3, dt, n_held, omega_start):
        return _stage(spec, params, False, False, w3, t3, dt, n_held, omega_start, dtype)

    empty = jax.tree_util.tree_map(lambda a: jnp.full(a.shape, BIG, a.dtype), jax.eval_shape(
        coarse_stage, omega_c3[0], torque_c3[0], dt_s[0], held_n[0], start[0]))

    def stage_or_empty(compute, *inputs):
        return jax.lax.cond(compute, coarse_stage, lambda *_: empty, *inputs)

    # The stage of step k - 1 (for k = 0: nothing), computed while step k recurses.
    previous = lambda a: jnp.concatenate([a[:1] * 0, a[:-1]])  # noqa: E731
    xs = (kind_index, table_index, previous(coarse_moving), previous(omega_c3),
          previous(torque_c3), previous(dt_s), previous(held_n), previous(start))

    def body(carry, x):
        values_next, stage = carry
        kind, index, compute, *inputs = x
        values = jax.lax.switch(kind, branches, values_next, stage, index)
        return (values, stage_or_empty(compute, *inputs)), values

    last = len(dt_s) - 1
    first_stage = stage_or_empty(coarse_moving[last], omega_c3[last], torque_c3[last],
                                 dt_s[last], held_n[last], start[last])
    _, values = jax.lax.scan(body, (values_end.astype(dtype), first_stage), xs, reverse=True)
    return values


def _backward_designs_impl(spec: Layout, designs, *args):
    *inputs, fine_moving, values_end = args
    return jax.vmap(lambda design: _backward_impl(spec, design, *inputs, fine_moving,
                                                  values_end))(designs)


_backward_jit = jax.jit(_backward_impl, static_argnums=(0, 8))
_backward_designs_jit = jax.jit(_backward_designs_impl, static_argnums=(0, 8))


def _inputs(problem, spec: Layout, cycle):
    if cycle.n_steps != problem.n_steps:
        raise ValueError(f"cycle has {cycle.n_steps} steps, the DP problem {problem.n_steps}: "
                         "pass the cycle the problem was built from")
    omega_wheel, torque_wheel, dt_s = wheel_inputs(problem.params, cycle)
    end = problem.terminal_cost_g(problem.nodes_at(problem.n_steps)).astype(problem.dtype)
    values_end = np.full(spec.fine_grid, BIG, dtype=problem.dtype)
    values_end[:end.size] = end
    return omega_wheel, torque_wheel, dt_s, values_end


def _linear_only(problem) -> None:
    if problem.cost_to_go != "linear":
        # the boundary cost-to-go's edge search has data-dependent shapes (edge cells,
        # islands), so the one-scan program carries the linear one only
        raise ValueError(f"cost_to_go = {problem.cost_to_go!r}: the compiled scan implements "
                         "cost_to_go='linear'; for 'boundary' use "
                         "strategies.dp.jax_backend.backward_boundary")


def backward(problem, cycle, design=None) -> np.ndarray:
    """Cost-to-go [g] of steps 0 .. n_steps - 1, shape (n_steps, fine_grid) in the
    problem's dtype: row k holds step k's grid (:meth:`DPProblem.nodes_at`) first, then
    BIG. ``design`` overrides :func:`~psfhv_opt.compiled.model.design_vector` of the
    problem's parameters (the same static part). Linear cost-to-go only."""
    _linear_only(problem)
    spec, steps = layout(problem)
    design = model.design_vector(problem.params) if design is None else np.asarray(design, float)
    omega_wheel, torque_wheel, dt_s, values_end = _inputs(problem, spec, cycle)
    with jax.enable_x64(True):
        values = _backward_jit(spec, design, omega_wheel, torque_wheel, dt_s, steps.kind_index,
                               steps.table_index, steps.coarse_moving, steps.fine_moving,
                               values_end)
        return np.asarray(values)


def backward_designs(problem, cycle, designs) -> np.ndarray:
    """:func:`backward` for a batch of designs (shape (D, 6)) in one vmapped program;
    returns shape (D, n_steps, fine_grid)."""
    _linear_only(problem)
    spec, steps = layout(problem)
    omega_wheel, torque_wheel, dt_s, values_end = _inputs(problem, spec, cycle)
    with jax.enable_x64(True):
        values = _backward_designs_jit(spec, np.asarray(designs, dtype=float), omega_wheel,
                                       torque_wheel, dt_s, steps.kind_index, steps.table_index,
                                       steps.coarse_moving, steps.fine_moving, values_end)
        return np.asarray(values)


def _forward_impl(spec: Layout, design, omega_wheel, torque_wheel, dt_s, next_fine, last,
                  values_next, soc_initial):
    f64 = jnp.float64
    params = model.traced_params(spec.base, design)
    omega_c3, torque_c3 = model.c3_demand(params, omega_wheel, torque_wheel)
    cset = spec.candidates(f64)
    held_n = cset.held_ratios(params, omega_c3[:, None], xp=XP)
    start = cset.start_speeds(params, omega_c3[:, None], torque_c3[:, None], dt_s[:, None],
                              xp=XP)

    def body(soc, xs):
        w3, t3, dt, n_held, omega_start, fine_next, is_last, values = xs
        soc_now = soc[None]
        on, off, held = cset.evaluate(params, w3, t3, dt, soc_now, held_n=n_held,
                                      omega_start=omega_start, xp=XP)
        off_feasible = jnp.broadcast_to(off.feasible, off.soc_rate_per_s.shape)
        held_ok = jnp.broadcast_to(held.feasible, n_held.shape)
        fuel = jnp.concatenate([jnp.where(on.feasible, on.fuel_rate_g_s * dt, BIG),
                                jnp.where(off_feasible, 0.0, BIG),
                                jnp.where(held_ok, held.fuel_rate_g_s * dt, BIG)])
        soc_next = jnp.concatenate([soc_now + on.soc_rate_per_s * dt,
                                    soc_now + off.soc_rate_per_s * dt,
                                    jnp.zeros(n_held.shape, f64)])
        located = [_locate(spec, fine, soc_next, f64) for fine in (False, True)]
        inside, index, weight = (jnp.where(fine_next, fine_part, coarse_part)
                                 for coarse_part, fine_part in zip(*located))
        # the row holds the step's grid first, then BIG: a state on the grid reads its
        # own cell (its top node with weight 0)
        to_go = jnp.where(is_last, spec.terminal_cost_g(soc_next),
                          jnp.where(inside, kernels.interpolate(values, index, weight, f64,
                                                                xp=XP), BIG))
        best = XP.argmin(fuel + to_go)
        return soc_next[best], (best, soc_next[best])

    xs = (omega_c3, torque_c3, dt_s, held_n, start, next_fine, last, values_next)
    _, (best, soc) = jax.lax.scan(body, jnp.asarray(soc_initial, f64), xs)
    return best, soc


_forward_jit = jax.jit(_forward_impl, static_argnums=0)


def forward_decisions(problem, cycle, values: np.ndarray, soc_initial: float, design=None):
    """Policy from the cost-to-go at the actual SOC (float64), as the numpy
    ``policy.decisions`` without its stranded count: returns (engine_on, n_ratio,
    regen_fraction, flywheel_held, soc), soc of length n_steps + 1, n_ratio nan where the
    engine is off and the held ratio where the flywheel is held. ``values`` is
    :func:`backward`'s array (linear cost-to-go)."""
    _linear_only(problem)
    spec, _ = layout(problem)
    design = model.design_vector(problem.params) if design is None else np.asarray(design, float)
    omega_wheel, torque_wheel, dt_s, values_end = _inputs(problem, spec, cycle)
    n = problem.n_steps
    values_next = np.concatenate([np.asarray(values)[1:], values_end[None, :]])
    last = np.arange(n) == n - 1
    with jax.enable_x64(True):
        best, soc = _forward_jit(spec, design, omega_wheel, torque_wheel, dt_s,
                                 problem.fine_steps[1:], last, values_next, float(soc_initial))
        best, soc = np.asarray(best), np.asarray(soc)
    engine_on, n_ratio, regen, held = problem.candidate_set().decode(best, problem.held_ratios)
    return engine_on, n_ratio, regen, held, np.concatenate([[float(soc_initial)], soc])


def forward(problem, cycle, values: np.ndarray, soc_initial: float, design=None):
    """(engine_on, n_ratio, regen_fraction, soc) of :func:`forward_decisions` (engine on
    includes the held steps)."""
    engine_on, n_ratio, regen, _, soc = forward_decisions(problem, cycle, values, soc_initial,
                                                          design)
    return engine_on, n_ratio, regen, soc


def _one_stage_impl(spec: Layout, fine: bool, at_rest: bool, design, omega_wheel,
                    torque_wheel, dt_s):
    """:func:`_stage` of one step from its wheel demand, with the casts of
    :func:`_backward_impl` (the demand through the float64 design, then the dtype)."""
    dtype = jnp.dtype(spec.dtype).type
    params = model.traced_params(spec.base, design.astype(dtype))
    params64 = model.traced_params(spec.base, design)
    omega_c3, torque_c3 = model.c3_demand(params64, omega_wheel, torque_wheel)
    held_n, start = _step_inputs(spec, params64, omega_c3, torque_c3, dt_s, dtype)
    return _stage(spec, params, fine, at_rest, omega_c3.astype(dtype),
                  torque_c3.astype(dtype), dt_s.astype(dtype), held_n, start, dtype)


_one_stage_jit = jax.jit(_one_stage_impl, static_argnums=(0, 1, 2))


def stage_function(problem, cycle, design=None):
    """``stage(k)``: the stage of step k on its grid (every candidate: no pruning),
    compiled: per part (engine on, engine off, held) the fuel [g] (BIG where infeasible)
    and the next SOC [-], numpy arrays in the problem's dtype (:func:`_stage`; the numpy
    recursion's values to rounding)."""
    spec, _ = layout(problem)
    design = model.design_vector(problem.params) if design is None else np.asarray(design, float)
    omega_wheel, torque_wheel, dt_s = wheel_inputs(problem.params, cycle)

    def stage(k: int) -> tuple:
        with jax.enable_x64(True):
            out = _one_stage_jit(spec, bool(problem.fine_steps[k]), bool(problem.at_rest[k]),
                                 design, omega_wheel[k], torque_wheel[k], dt_s[k])
            return tuple(np.asarray(a, problem.dtype) for a in out)

    return stage
