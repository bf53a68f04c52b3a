"""``dp.solve``: the PS-FHV DP from options to the Result of the forward replay."""

from __future__ import annotations

import os
import time

import numpy as np

from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result, Status
from psfhv_opt.simulation import replay
from psfhv_opt.strategies.dp.core import (
    DEFAULT_BOUNDARY_POINTS,
    FEASIBLE_BELOW,
    soc_value_functions,
)
from psfhv_opt.strategies.dp.policy import decisions
from psfhv_opt.strategies.dp.problem import (
    DEFAULT_RATIO_GRID,
    DEFAULT_SOC_GRID,
    DEFAULT_SOC_SPACING,
    build_problem,
)
from psfhv_opt.strategies.dp.recursion import (
    backward_evaluations,
    backward_states,
    effective_workers,
    moving_evaluations,
)

__all__ = [
    "solve",
    "feasible_range_text",
    "resolve_backend",
    "MIN_COMPILED_EVALUATIONS",
    "BACKEND_ENV",
]

BACKENDS = ("auto", "numpy", "jax")


#: Candidate evaluations of the moving steps from which ``backend="auto"`` runs the
#: compiled scan (where jax is installed): below it a new program's compilation costs
#: more than the numpy recursion (docs/dp.md, "Backend").
MIN_COMPILED_EVALUATIONS = 20_000_000
#: Environment variable that sets what ``backend="auto"`` means ("numpy", "jax", "auto").
BACKEND_ENV = "PSFHV_OPT_DP_BACKEND"


def _compiled_available() -> bool:
    from psfhv_opt import compiled

    return compiled.available()


def resolve_backend(backend: str, problem) -> str:
    """The backend a solve runs for ``backend``: "numpy" or "jax" as asked; "auto" (the
    default) is :data:`BACKEND_ENV` if set, else the compiled scan where jax is installed
    and the problem is large enough (:data:`MIN_COMPILED_EVALUATIONS`), else numpy
    ("auto" is returned where that was the reason)."""
    if backend == "auto":
        backend = os.environ.get(BACKEND_ENV, "auto").strip().lower() or "auto"
        if backend not in BACKENDS:
            raise ValueError(
                f"{BACKEND_ENV} = {backend!r}: allowed values are {', '.join(BACKENDS)}"
            )
    if backend != "auto":
        return backend
    if _compiled_available() and moving_evaluations(problem) >= MIN_COMPILED_EVALUATIONS:
        return "jax"
    return "auto"


def feasible_range_text(cycle_name: str, intervals, soc_max: float = 1.0) -> str:
    """'<cycle> can be followed from SOC >= x' (or 'in [a, b] or ...', or 'from no SOC')
    for the initial-SOC intervals of :meth:`CostToGo.feasible_intervals`."""
    if not intervals:
        return f"{cycle_name} can be followed from no SOC"
    if len(intervals) == 1 and intervals[0][1] >= soc_max - 1e-12:
        return f"{cycle_name} can be followed from SOC >= {intervals[0][0]:.3f}"
    spans = " or ".join(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in intervals)
    return f"{cycle_name} can be followed from SOC in {spans}"


def solve(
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
    workers: int | None = None,
    progress: bool = False,
    backend: str = "numpy",
    soc_spacing: str = DEFAULT_SOC_SPACING,
    prune_candidates: bool = False,
    keep_values: bool = False,
) -> Result:
    """Globally optimal engine on/off and CVT ratio by DP; the Result of the forward replay.

    ``soc_grid``, ``ratio_grid``: number of SOC nodes in [soc_min, soc_max] and of ratio
    candidates in [n_min, n_max] (>= 2 each). The final SOC must lie within
    ``soc_final_tol`` of ``soc_final`` (default: ``soc_initial``), enforced by a linear
    penalty of ``soc_penalty_g`` grams per unit SOC outside the window. ``dtype`` is the
    precision of the backward recursion (the forward pass is always float64).
    ``cost_to_go``: the representation of the cost-to-go between the nodes, ``"boundary"``
    (the edges of the feasible set inside the cells, found from the stage at
    ``boundary_points`` points in each edge cell; a monotone cubic elsewhere) or
    ``"linear"`` (the first version's; docs/dp.md compares them). ``workers``:
    processes of the backward pass (:func:`psfhv_opt.strategies.dp.recursion.backward`).
    ``backend``: "numpy" (the default: the reference), "jax" (the extra ``fast``; the
    recursion with the monotone cubic and the policy compiled from the same model in one
    scan, :func:`psfhv_opt.strategies.dp.jax_backend.run_scan`; ``workers`` does not
    apply; where the scan meets an edge of the feasible set or a band inside a cell the
    solve reruns on numpy and ``dp_backend_note`` says why) or "auto" (:func:`resolve_backend`:
    the compiled scan where jax is installed and the problem is large enough).
    ``soc_spacing``: "uniform" (nodes equally spaced in SOC) or "speed" (equally spaced in
    flywheel speed, sqrt(SOC): dense near SOC 0, where the cost-to-go bends; docs/dp.md).
    ``prune_candidates``: the numpy recursion evaluates only the engine-on candidates
    whose fuel lower bound (from the lever) plus cost-to-go may beat a total the node
    reaches already; the values are those of the whole set (the default False: evaluate
    all; one worker when True: the bound needs the cost-to-go of the step after). With the
    jax backend the compiled scan prunes the same way, on chunks of ratio nodes with fixed
    node budgets, every node of a chunk where they overflow (``dp_pruned_steps``: [steps
    pruned, steps with a chunk that fell back to every node]).
    ``keep_values``: the Result's ``value_functions`` keep the cost-to-go of every step,
    seen in SOC (as :func:`psfhv_opt.strategies.dp.backward` returns it), where the
    numpy recursion ran (the compiled scan keeps none: then it stays None).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r}: allowed values are {', '.join(BACKENDS)}")
    requested = backend
    start = time.perf_counter()
    problem = build_problem(
        params,
        cycle,
        soc_initial,
        soc_grid=soc_grid,
        ratio_grid=ratio_grid,
        soc_min=soc_min,
        soc_max=soc_max,
        soc_final=soc_final,
        soc_final_tol=soc_final_tol,
        soc_penalty_g=soc_penalty_g,
        endgame_steps=endgame_steps,
        fine_at_rest=fine_at_rest,
        dtype=dtype,
        cost_to_go=cost_to_go,
        boundary_points=boundary_points,
        soc_spacing=soc_spacing,
        prune_candidates=prune_candidates,
    )
    ran, note, prune_steps = "numpy", "", None
    backend = resolve_backend(backend, problem)
    if backend == "auto":
        note = (
            "numpy (a small problem: the compiled scan would not pay for its compilation)"
            if _compiled_available()
            else "numpy (jax is not installed)"
        )
    if backend == "jax":
        import psfhv_opt.strategies.dp.jax_backend as jax_backend

        why_not = jax_backend.unsupported(problem)
        if why_not and requested == "jax":
            raise ValueError(f"backend = 'jax': {why_not}")
        if why_not:
            note = f"numpy ({why_not})"
        else:
            scan = jax_backend.run_scan(problem, cycle, soc_initial)
            if scan.edge_steps and problem.cost_to_go == "boundary":
                note = (
                    f"numpy (the compiled scan found {len(scan.edge_steps)} step(s) with "
                    f"an edge of the feasible set, first at step {scan.edge_steps[0]}; its "
                    "edge budget is 0 cells)"
                )
            elif scan.stranded and problem.cost_to_go == "boundary":
                note = (
                    f"numpy (the compiled policy met {scan.stranded} step(s) with no "
                    "candidate into the next feasible set: a band inside a cell)"
                )
            else:
                ran, n_workers, stranded = "jax", 1, scan.stranded
                value0, t_backward, t_forward = scan.value0, scan.backward_s, scan.forward_s
                engine_on, n_cmd, regen, held, soc = scan.decisions
                if problem.prune_candidates:
                    pruned = scan.prune
                    evaluated, grid = pruned.engine_on_evaluated(problem)
                    problem.evaluations.update(engine_on_evaluated=evaluated, engine_on_grid=grid)
                    prune_steps = [int(pruned.pruned.sum()), int(pruned.dense.sum())]
    if ran == "numpy":
        t_numpy = time.perf_counter()
        n_workers = effective_workers(problem, workers)
        values = backward_states(problem, workers=n_workers, progress=progress)
        t_backward = time.perf_counter() - t_numpy
        engine_on, n_cmd, regen, held, soc, stranded = decisions(problem, values, soc_initial)
        t_forward = time.perf_counter() - t_numpy - t_backward
        value0 = values[0]
    value_g = value0.value_at(float(problem.to_state(soc_initial)))
    followable = [
        (float(problem.to_soc(lo)), float(problem.to_soc(hi)))
        for lo, hi in value0.feasible_intervals()
    ]
    extra = {
        "dp_value_function_fuel_g": value_g if value_g < FEASIBLE_BELOW else float("inf"),
        "dp_soc_grid": int(problem.soc_nodes.size),
        "dp_ratio_grid": int(problem.ratio_nodes.size),
        "dp_soc_range": [float(problem.soc_nodes[0]), float(problem.soc_nodes[-1])],
        "dp_soc_spacing": float(problem.soc_nodes[1] - problem.soc_nodes[0]),
        "dp_soc_node_spacing": problem.state,
        "dp_dtype": dtype,
        "dp_cost_to_go": cost_to_go,
        "dp_boundary_points": int(problem.boundary_points),
        "dp_stranded_steps": None if stranded is None else int(stranded),
        "dp_workers": n_workers,
        "dp_backend": ran,
        "dp_backend_requested": requested,
        "dp_backend_note": note,
        "soc_final_target": problem.soc_final,
        "soc_final_tol": problem.soc_final_tol,
        "dp_backward_s": t_backward,
        "dp_forward_s": t_forward,
        "dp_endgame_steps": problem.endgame_steps,
        "dp_endgame_soc_grid": int(problem.endgame_nodes.size),
        "dp_model_evaluations": backward_evaluations(problem),
        "dp_engine_on_evaluated": int(problem.evaluations.get("engine_on_evaluated", 0)),
        "dp_engine_on_grid": int(problem.evaluations.get("engine_on_grid", 0)),
        # the compiled scan with prune_candidates: [steps pruned, steps with a chunk of
        # ratios whose survivors overflowed its budgets (every node evaluated there)]
        "dp_pruned_steps": prune_steps,
        "soc_initial_feasible_range": [[lo, hi] for lo, hi in followable],
    }
    run = replay(
        params,
        cycle,
        soc_initial,
        engine_on,
        np.nan_to_num(n_cmd, nan=1.0),
        regen,
        soc_trajectory=soc,
        flywheel_held=held,
    )
    in_window = abs(run.soc_final - problem.soc_final) <= problem.soc_final_tol + 1e-9
    extra["soc_final_in_window"] = bool(run.ok and in_window)
    status, message = run.status, run.message
    if run.ok and not in_window:
        status = Status.SOC_WINDOW_MISSED
        message = (
            f"final SOC {run.soc_final:.5f} outside {problem.soc_final} +- {problem.soc_final_tol}"
        )
    if value_g >= FEASIBLE_BELOW and status is Status.OK:
        status, message = Status.INFEASIBLE, "no feasible decision sequence on the DP grids"
    if status is Status.INFEASIBLE:
        message = f"{message}; {feasible_range_text(cycle.name, followable, problem.soc_nodes[-1])}"
    result = run.result(
        strategy="dp",
        status=status,
        message=message,
        diagnostics=extra,
        soc_final_target=problem.soc_final,
        started_s=start,
    )
    if keep_values and ran == "numpy":
        result.value_functions = soc_value_functions(values, problem.state)
    return result
