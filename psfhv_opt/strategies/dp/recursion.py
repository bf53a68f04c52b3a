"""The PS-FHV DP's backward recursion (the fast path of :mod:`psfhv_opt.strategies.dp.core`).

Moving steps keep only the feasible engine-on candidates; the engine-off part of coarse
steps is evaluated for blocks of steps at once; steps at rest share one stage evaluation
(their demand is identical). With ``workers`` > 1 on Linux a forked second process computes
most stages ahead of the recursion (:mod:`psfhv_opt.strategies.dp.pipeline`). Both paths
give the same values to the bit; :func:`backward_reference` is the readable dense
recursion they are tested against.
"""

from __future__ import annotations

import os

import numpy as np

import psfhv_opt.strategies.dp.core as core
import psfhv_opt.strategies.dp.stages as stages
from psfhv_opt.strategies.dp.pipeline import (
    backward_pipelined,
    jax_loaded,
    second_process_available,
)
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = [
    "backward",
    "backward_states",
    "backward_reference",
    "reference_stage",
    "default_workers",
    "effective_workers",
    "usable_cpus",
    "busy_cpus",
    "moving_evaluations",
    "backward_evaluations",
    "MIN_PARALLEL_EVALUATIONS",
]


#: Candidate evaluations [-] of the moving steps below which one process is faster than
#: two: forking the second process and filling the pipe cost a fixed few tens of ms
#: (docs/benchmarks.md, "Workers").
MIN_PARALLEL_EVALUATIONS = 2_000_000


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity where the OS says; else all)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def busy_cpus() -> float:
    """The 1-minute load average [-] (runnable processes), 0 where the OS has none."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return 0.0


def moving_evaluations(problem: DPProblem) -> int:
    """Candidate evaluations [-] of the moving steps (the work a second process shares)."""
    moving = sum(problem.nodes_at(k).size for k in range(problem.n_steps) if not problem.at_rest[k])
    return int(moving * problem.n_candidates)


def default_workers(problem: DPProblem | None = None) -> int:
    """Processes of the backward pass when ``workers`` is None: 2 where a second CPU is
    free for the second process (usable CPUs minus the 1-minute load average >= 1.5) and
    the problem is large enough to pay for it, else 1. On a loaded machine the second
    process's stages reach this one late (each arrives in pieces through the pipe while
    both wait for the CPU), and two processes were slower than one (docs/benchmarks.md).
    1 once jax is imported (no fork of a multithreaded process:
    :func:`~psfhv_opt.strategies.dp.pipeline.second_process_available`)."""
    if jax_loaded():
        return 1
    cpus = usable_cpus()
    if cpus < 2 or cpus - busy_cpus() < 1.5:
        return 1
    if problem is not None and moving_evaluations(problem) < MIN_PARALLEL_EVALUATIONS:
        return 1
    return 2


def effective_workers(problem: DPProblem, workers: int | None) -> int:
    """Processes :func:`backward` runs with for ``workers`` (1 or 2; 1 with
    ``problem.prune_candidates``: its stages need the cost-to-go of the step after, so
    no second process can compute them ahead)."""
    workers = default_workers(problem) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers = {workers!r}: must be >= 1")
    if problem.prune_candidates:
        return 1
    return 2 if second_process_available(workers) else 1


def backward(problem: DPProblem, *, workers: int | None = None, progress: bool = False) -> list:
    """Backward recursion; returns the cost-to-go [g] of every step 0 .. n_steps, seen in
    SOC (``at``, ``value_at`` and ``feasible_intervals`` take and give SOC [-];
    :func:`core.soc_value_functions`); BIG marks states with no feasible path.

    ``workers``: processes (default :func:`default_workers`; more than 2 use 2; the stage
    code is bound by the interpreter lock, so threads would not help).
    """
    return core.soc_value_functions(
        backward_states(problem, workers=workers, progress=progress), problem.state
    )


def backward_states(
    problem: DPProblem, *, workers: int | None = None, progress: bool = False
) -> list:
    """:func:`backward` in the DP's state (:meth:`DPProblem.to_soc`): the cost-to-go of
    every step on its grid (:meth:`DPProblem.nodes_at`), as the policy reads it."""
    if effective_workers(problem, workers) == 2:
        return backward_pipelined(problem, progress)
    off = stages.off_blocks(problem)
    shared: dict[tuple, list] = {}
    return stages.recurse(
        problem,
        lambda k, following: stages.stage_shared(problem, k, off, shared, following),
        progress=progress,
    )


def reference_stage(problem: DPProblem) -> core.StageFn:
    """The stage callback of the reference recursion: every candidate on every node (the
    problem's dtype for the model, float64 for the recursion)."""

    def stage(k: int, soc: np.ndarray):
        fuel, soc_next = stages.candidates_dense(problem, k, soc[:, 0], problem.dtype)
        return fuel, soc_next, fuel < core.BIG

    return stage


def backward_reference(problem: DPProblem, *, progress: bool = False) -> list:
    """The reference recursion (:func:`core.backward`) on the same problem; its values
    equal :func:`backward`'s where feasible (tests)."""
    return core.backward(
        problem.n_steps,
        problem.nodes_at,
        reference_stage(problem),
        problem.terminal_cost_g,
        cost_to_go=problem.cost_to_go,
        boundary_points=problem.boundary_points,
        progress=progress,
    )


def backward_evaluations(problem: DPProblem) -> int:
    """Candidates [-] the backward pass covers: nodes x candidates per step, those pruned
    as infeasible before their evaluation included (steps at rest share one)."""
    n = problem.n_steps
    rest_keys = {stages.rest_key(problem, k) for k in range(n) if problem.at_rest[k]}
    moving = sum(problem.nodes_at(k).size for k in range(n) if not problem.at_rest[k])
    return int((moving + len(rest_keys) * problem.endgame_nodes.size) * problem.n_candidates)
