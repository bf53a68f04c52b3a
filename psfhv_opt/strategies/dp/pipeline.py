"""The two-process backward pass of the PS-FHV DP (Linux, ``workers`` > 1).

A forked second process computes the stages of three in five moving steps ahead of the
recursion and sends them through a pipe; this process computes the others and runs the
recursion. Stages do not depend on the cost-to-go, and every stage is the serial
computation, so the values are the serial ones to the bit. An error in the second process
stops the run with its traceback. Why three in five, and what else was tried:
docs/benchmarks.md.
"""

from __future__ import annotations

import sys

from psfhv_opt.strategies.dp import core, stages
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = ["second_process_available", "backward_pipelined", "PIPE_AHEAD_STEPS"]

#: Stages the second process may compute ahead of the recursion.
PIPE_AHEAD_STEPS = 32


def second_process_available(workers: int) -> bool:
    """Whether the two-process backward pass can fork its second process here (Linux)."""
    import multiprocessing as mp

    return (workers > 1 and sys.platform.startswith("linux")
            and "fork" in mp.get_all_start_methods() and not mp.current_process().daemon)


def _theirs(problem: DPProblem) -> tuple[list[int], set[int]]:
    """Moving steps from the last to the first, and those the second process computes."""
    moving = [k for k in range(problem.n_steps - 1, -1, -1) if not problem.at_rest[k]]
    # This process also runs the recursion and unpickles the stages it receives, so the
    # other one takes three of every five moving steps (measured balance on UDDS).
    return moving, {k for i, k in enumerate(moving) if i % 5 in (0, 2, 4)}


def backward_pipelined(problem: DPProblem, progress: bool) -> list:
    """The backward recursion with the forked second process; returns what the serial
    :func:`psfhv_opt.strategies.dp.recursion.backward` returns, to the bit."""
    import multiprocessing as mp
    import queue
    import threading
    import traceback

    from tqdm.auto import tqdm

    n, dtype = problem.n_steps, problem.dtype
    moving, theirs = _theirs(problem)
    ctx = mp.get_context("fork")
    receiver, sender = ctx.Pipe(duplex=False)

    def produce() -> None:
        ahead: queue.Queue = queue.Queue(maxsize=PIPE_AHEAD_STEPS)

        def pump() -> None:  # sends while the main thread computes (the write frees the GIL)
            while True:
                item = ahead.get()
                sender.send(item)
                if item[0] is None or item[0] == "error":
                    return

        thread = threading.Thread(target=pump, daemon=True)
        thread.start()
        try:
            off = stages.off_blocks(problem, theirs)
            for k in moving:
                if k in theirs:
                    parts = stages.stage(problem, k, off[k])
                    if k != n - 1:  # the recursion needs the next SOC only at the last step
                        parts = [part[:3] + (None, part[4]) for part in parts]
                    ahead.put((k, parts))
            ahead.put((None, None))
        except BaseException:
            ahead.put(("error", traceback.format_exc()))
        thread.join()

    # Fork with no tqdm monitor thread alive: a forked child must not inherit held locks.
    monitor, tqdm.monitor_interval = tqdm.monitor_interval, 0
    try:
        process = ctx.Process(target=produce, daemon=True)
        process.start()
    finally:
        tqdm.monitor_interval = monitor
    sender.close()
    values: list = [None] * (n + 1)
    values[n] = core.TerminalCostToGo(problem.nodes_at(n), problem.terminal_cost_g)
    dense = stages.dense_stage_fn(problem)
    off = stages.off_blocks(problem, set(range(n)) - theirs)
    shared: dict[tuple, list] = {}
    bar = tqdm(total=n, desc="DP backward", unit="step", disable=not progress, leave=False)
    try:
        for k in range(n - 1, -1, -1):
            if k in theirs:
                try:
                    got, parts = receiver.recv()
                except EOFError:
                    raise RuntimeError("DP backward: the second process died") from None
                if got == "error":
                    raise RuntimeError(f"DP backward: the second process failed:\n{parts}")
                assert got == k, (got, k)
            else:
                parts = stages.stage_shared(problem, k, off, shared)
            following = None if k == n - 1 else values[k + 1]
            node_values = core.step_values(parts, following, problem.terminal_cost_g, dtype)
            values[k] = core.make_cost_to_go(problem.cost_to_go, problem.nodes_at(k),
                                             node_values, values[k + 1], dense, k,
                                             problem.boundary_points, dtype)
            bar.update()
    finally:
        bar.close()
        receiver.close()
        process.join(timeout=10)
        if process.is_alive():
            process.terminate()
    return values

