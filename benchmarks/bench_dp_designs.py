"""Designs of one shape in one compiled DP (issue 22, item 6): the backward scan of D
designs mapped with ``jax.vmap`` (``compiled.dp.backward_designs``) against D calls of the
one-design scan (``compiled.dp.backward``), on one cycle at the sweep's grid.

Both programs are compiled (or loaded from disk) before the timing; each is then run
``--runs`` times, and the medians, the ratio and the 1-minute load average are printed.
The designs vary k1, k3, k_fd and k_fw around the default one (the same static part, so
one program serves them all).

    python benchmarks/bench_dp_designs.py [--cycle UDDS] [--designs 4] [--runs 3]
        [--soc-grid N] [--head-s S]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="UDDS")
    parser.add_argument("--designs", type=int, default=4)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--soc-grid", type=int, default=None, help="default: the sweep's")
    parser.add_argument("--head-s", type=float, default=0.0, help="only the cycle's head [s]")
    args = parser.parse_args(argv)

    import jax

    import psfhv_opt
    from psfhv_opt.compiled import dp as cdp
    from psfhv_opt.compiled import model
    from psfhv_opt.strategies import dp

    params = psfhv_opt.default_params()
    cycle = psfhv_opt.load_cycle(args.cycle)
    if args.head_s:
        cycle = cycle.head(args.head_s)
    soc_grid = args.soc_grid or dp.SWEEP_SOC_GRID
    problem = dp.build_problem(params, cycle, 0.6, soc_grid=soc_grid)
    shifts = np.linspace(-1.0, 1.0, args.designs)
    variants = [
        params.with_design(
            k1=params.design.k1 * (1 + 0.03 * s),
            k3=params.design.k3 * (1 - 0.03 * s),
            k_fd=params.design.k_fd * (1 + 0.05 * s),
            k_fw=params.design.k_fw * (1 - 0.05 * s),
        )
        for s in shifts
    ]
    designs = np.stack([model.design_vector(v) for v in variants])
    print(
        f"{args.cycle}{f' (first {args.head_s:g} s)' if args.head_s else ''}, {soc_grid} "
        f"nodes, {args.designs} designs, device {jax.devices()[0]}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f} at start"
    )

    def one_by_one():
        return [cdp.backward(problem, cycle, d)[0] for d in designs]

    def batched():
        return cdp.backward_designs(problem, cycle, designs)[0]

    for name, run in (("one by one", one_by_one), ("vmap", batched)):
        start = time.perf_counter()
        run()
        print(f"  {name}: first call (compile or load) {time.perf_counter() - start:.2f} s")
    times = {"one by one": [], "vmap": []}
    for _ in range(args.runs):  # alternate, so that both see the same load
        for name, run in (("one by one", one_by_one), ("vmap", batched)):
            start = time.perf_counter()
            values = run()
            times[name].append(time.perf_counter() - start)
    singles, batch = one_by_one(), batched()
    spread, flipped = 0.0, 0
    for single, mapped in zip(singles, batch):
        ok_single, ok_mapped = single < 1e29, mapped < 1e29
        flipped += int(np.count_nonzero(ok_single != ok_mapped))
        both = ok_single & ok_mapped
        gap = np.abs(single[both] - mapped[both]) / np.maximum(np.abs(single[both]), 1.0)
        spread = max(spread, float(np.max(gap, initial=0.0)))
    median = {name: float(np.median(t)) for name, t in times.items()}
    for name, t in times.items():
        runs = ", ".join(f"{x:.2f}" for x in t)
        print(
            f"  {name}: median {median[name]:.2f} s for {args.designs} designs "
            f"({median[name] / args.designs:.2f} s per design; runs {runs})"
        )
    print(
        f"  vmap / one by one: {median['vmap'] / median['one by one']:.2f}; largest difference "
        f"of a cost-to-go feasible in both {spread:.1e} relative, nodes feasible in one only "
        f"{flipped}; load {os.getloadavg()[0]:.2f} at end"
    )
    del values
    return 0


if __name__ == "__main__":
    sys.exit(main())
