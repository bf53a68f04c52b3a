"""The two-process backward pass of the PS-FHV DP (Linux, ``workers`` > 1).

A forked second process computes the stages of moving steps ahead of the recursion and
sends them through a pipe; this process runs the recursion and takes each stage from the
pipe when it has arrived, or computes it itself when it has not. The second process
always works below the step this process has reached, so a second process that gets
little CPU (a loaded machine) costs only the stages it delivers too late, and one on an
idle core takes over most of the stage work. Stages do not depend on the cost-to-go, and
every stage is the serial computation, so the values are the serial ones to the bit. An
error in the second process stops the run with its traceback. Measurements:
docs/benchmarks.md.
"""

from __future__ import annotations

import sys

import psfhv_opt.strategies.dp.stages as stages
from psfhv_opt.strategies.dp.problem import DPProblem

__all__ = ["jax_loaded", "second_process_available", "backward_pipelined", "PIPE_AHEAD_STEPS"]

#: Stages the second process may compute ahead of the recursion.
PIPE_AHEAD_STEPS = 32


def jax_loaded() -> bool:
    """Whether this process has imported jax (then it runs XLA's thread pools)."""
    return "jax" in sys.modules


def second_process_available(workers: int) -> bool:
    """Whether the two-process backward pass can fork its second process here: Linux, not
    inside a daemonic process, and jax not imported (a fork of a multithreaded process may
    deadlock, and JAX warns about every fork; the second process would need a fresh
    interpreter instead, whose start costs more than the stages it would share)."""
    import multiprocessing as mp

    return (
        workers > 1
        and sys.platform.startswith("linux")
        and "fork" in mp.get_all_start_methods()
        and not mp.current_process().daemon
        and not jax_loaded()
    )


def backward_pipelined(problem: DPProblem, progress: bool) -> list:
    """The backward recursion with the forked second process; returns what the serial
    :func:`psfhv_opt.strategies.dp.recursion.backward` returns, to the bit."""
    import multiprocessing as mp
    import queue
    import threading
    import traceback

    from tqdm.auto import tqdm

    n = problem.n_steps
    ctx = mp.get_context("fork")
    receiver, sender = ctx.Pipe(duplex=False)
    reached = ctx.Value("l", n, lock=False)  # the step this process works on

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
            off = stages.off_blocks(problem)
            k = n - 1
            while True:
                k = min(k, reached.value - 1)  # never a step this process has passed
                if k < 0:
                    break
                if not problem.at_rest[k]:
                    parts = stages.stage(problem, k, off[k])
                    if k != n - 1:  # the recursion needs the next SOC only at the last step
                        parts = [part[:3] + (None, part[4]) for part in parts]
                    ahead.put((k, parts))
                k -= 1
            ahead.put((None, None))
        # This runs in the forked child: any exit, Ctrl-C and SystemExit included, must reach
        # the parent as an error item, or the parent waits on the pipe until its timeout.
        except BaseException:  # noqa: BLE001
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
    off = stages.off_blocks(problem)
    shared: dict[tuple, list] = {}
    arrived: dict[int, list] = {}
    open_pipe = True

    def receive(k: int, timeout: float = 0.0) -> bool:
        """Take one message if one comes within ``timeout`` [s]; keep stages of steps <= k.
        Returns whether the pipe is still open."""
        if not receiver.poll(timeout):
            return True
        try:
            got, parts = receiver.recv()
        except EOFError:
            raise RuntimeError("DP backward: the second process died") from None
        if got == "error":
            raise RuntimeError(f"DP backward: the second process failed:\n{parts}")
        if got is None:
            return False
        if got <= k:
            arrived[got] = parts
        return True

    def stage_parts(k: int, _following) -> list:
        """Step k's stage from the pipe where it has arrived, else computed here."""
        nonlocal open_pipe
        reached.value = k
        while open_pipe and receiver.poll():
            open_pipe = receive(k)
        parts = arrived.pop(k, None)
        return parts if parts is not None else stages.stage_shared(problem, k, off, shared)

    try:
        values = stages.recurse(problem, stage_parts, progress=progress)
        reached.value = -1
        while open_pipe:  # the second process stops after its current stage: let it finish
            if not receiver.poll(10.0):
                break
            open_pipe = receive(-1)
    finally:
        reached.value = -1
        receiver.close()
        process.join(timeout=10)
        if process.is_alive():
            process.terminate()
    return values
