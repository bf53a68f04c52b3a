"""The DP's memory: an estimate of its peak from the grid sizes, checked before any array
is allocated, so that a grid too large for the machine is one clear error, not a killed
process or a MemoryError.

The estimate is a function of (steps, SOC nodes, ratio nodes) only, with two measured
coefficients (docs/assumptions.md, I8): the cost-to-go kept for every step of the forward
pass, and one step's candidate arrays. Whoever changes the recursion's storage updates
them; ``tests/strategies/dp/test_memory.py`` holds the estimate above the measured peak.
"""

from __future__ import annotations

import contextlib
import contextvars
import os

__all__ = [
    "estimate_bytes",
    "machine_memory_bytes",
    "memory_limit_bytes",
    "check_memory",
    "planned_steps",
    "MEMORY_SHARE",
    "BYTES_PER_NODE_STEP",
    "BYTES_PER_NODE_CANDIDATE",
    "EXTRA_CANDIDATES",
]

#: Share of the machine's memory [-] one DP run may plan to use (docs/assumptions.md, I8).
MEMORY_SHARE = 0.5
#: Bytes kept per SOC node and step (the cost-to-go of the boundary representation), and
#: per SOC node and candidate of one step's stage (fuel, next SOC, masks, the model's
#: temporaries); measured peaks were 0.41-0.77 of the estimate (docs/assumptions.md, I8).
BYTES_PER_NODE_STEP = 120
BYTES_PER_NODE_CANDIDATE = 80
#: Candidates besides the ratio nodes: engine off (2) and the held engine speeds (23).
EXTRA_CANDIDATES = 25
_BASE_BYTES = 50e6  # the replay, its frame and the problem's per-step arrays

_planned_steps: contextvars.ContextVar[int] = contextvars.ContextVar("dp_planned_steps", default=0)


def estimate_bytes(n_steps: int, soc_nodes: int, ratio_nodes: int) -> int:
    """Peak memory [bytes] of one DP run over ``n_steps`` steps with ``soc_nodes`` SOC nodes
    (the larger of the coarse and the fine grid) and ``ratio_nodes`` CVT ratios."""
    n_steps, soc_nodes, ratio_nodes = int(n_steps), int(soc_nodes), int(ratio_nodes)
    stored = BYTES_PER_NODE_STEP * soc_nodes * (n_steps + 1)
    stage = BYTES_PER_NODE_CANDIDATE * soc_nodes * (ratio_nodes + EXTRA_CANDIDATES)
    return int(stored + stage + _BASE_BYTES)


def _cgroup_limit_bytes() -> float:
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit():
            return float(text)
    return float("inf")


def machine_memory_bytes() -> float:
    """The memory [bytes] this process can have: the least of the physical memory, the
    container's limit (cgroup) and the address-space limit (``ulimit -v``)."""
    limits = [_cgroup_limit_bytes()]
    try:
        limits.append(float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")))
    except (AttributeError, ValueError, OSError):  # not on a POSIX system
        pass
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft not in (resource.RLIM_INFINITY, -1) and soft > 0:
            limits.append(float(soft))
    except (ImportError, ValueError, OSError):
        pass
    return min(limits)


def memory_limit_bytes() -> float:
    """The most memory [bytes] a DP run may plan to use: :data:`MEMORY_SHARE` of
    :func:`machine_memory_bytes`."""
    return MEMORY_SHARE * machine_memory_bytes()


@contextlib.contextmanager
def planned_steps(n_steps: int):
    """Within this context a DP problem is checked as if it had at least ``n_steps`` steps:
    the two-step probe of :func:`psfhv_opt.checks.check_strategy_options` checks the
    memory of the run it stands for."""
    token = _planned_steps.set(int(n_steps))
    try:
        yield
    finally:
        _planned_steps.reset(token)


def check_memory(
    n_steps: int,
    soc_nodes: int,
    ratio_nodes: int,
    *,
    soc_grid: int | None = None,
    ratio_grid: int | None = None,
) -> int:
    """The estimate [bytes]; ValueError naming the options if it exceeds
    :func:`memory_limit_bytes`. ``soc_grid``/``ratio_grid`` are the values as given (the
    SOC nodes may be the larger, fine grid)."""
    steps = max(int(n_steps), _planned_steps.get())
    need = estimate_bytes(steps, soc_nodes, ratio_nodes)
    limit = memory_limit_bytes()
    if need > limit:
        given = (
            f"soc_grid = {soc_grid if soc_grid is not None else soc_nodes}, "
            f"ratio_grid = {ratio_grid if ratio_grid is not None else ratio_nodes}"
        )
        fine = (
            ""
            if soc_grid is None or soc_nodes == soc_grid
            else f" (the fine grid of soc_final_tol has {soc_nodes} nodes)"
        )
        raise ValueError(
            f"DP grid too large: {given}{fine} over {steps} steps needs about "
            f"{need / 1e9:.3g} GB, more than {MEMORY_SHARE:.0%} of this machine's "
            f"{machine_memory_bytes() / 1e9:.3g} GB; lower soc_grid (--soc-grid) or "
            "ratio_grid (--ratio-grid), or cut the cycle"
        )
    return need
