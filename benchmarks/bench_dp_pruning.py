"""Where a pruned step of the compiled DP spends its time (issue 22 item 5): on real
coarse moving steps of a cycle that do not brake, with the cost-to-go of the full scan,
the CPU of three jitted scans over those steps, each from the same engine-off and held
totals:

* ``full``: the engine-on part on every (node, ratio) pair (what the scan does today);
* ``pruned``: the bound test plus the survivors in their node budgets
  (``compiled.dp._pruned_on_min``, ``backend="jax", prune_candidates=True``);
* ``test + dense chunks``: the bound test plus every surviving chunk evaluated on all
  nodes (no budgets), which splits the test's cost from the budgets'.

It prints the medians of ``--runs`` calls after a first one (wall and CPU), the share of
engine-on candidates each evaluated, the ratios to ``full`` and the 1-minute load average.
``--spans`` instead prints how widely the survivors of the numpy recursion's test spread
over the ratio nodes per step (all nodes together): what a static block of ratios would
have to hold.

    python benchmarks/bench_dp_pruning.py [--cycle UDDS] [--grid 1001] [--steps 64]
        [--runs 5] [--spans]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np


def survivor_spans(cycle_name: str, grid: int) -> None:
    """Per pruned step of the numpy recursion (``prune_candidates``): the span of the
    surviving engine-on candidates' ratio nodes over all nodes, and the ratio columns with
    any survivor."""
    import psfhv_opt
    import psfhv_opt.strategies.dp.stages as stages
    from psfhv_opt.strategies import dp

    bounded, spans, columns = stages._bounded_candidates, [], []

    def recording(problem, *args):
        kept = bounded(problem, *args)
        if kept is not None and kept.size:
            ratio = kept % problem.ratio_nodes.size
            spans.append(int(ratio.max() - ratio.min() + 1))
            columns.append(int(np.unique(ratio).size))
        return kept

    stages._bounded_candidates = recording
    try:
        params, cycle = psfhv_opt.default_params(), psfhv_opt.load_cycle(cycle_name)
        dp.solve(params, cycle, 0.6, soc_grid=grid, prune_candidates=True)
    finally:
        stages._bounded_candidates = bounded
    spans, columns = np.array(spans), np.array(columns)
    print(
        f"{cycle_name}, {grid} nodes, {spans.size} pruned steps: span of the surviving ratio "
        f"nodes median {np.median(spans):.0f} (quartiles {np.percentile(spans, 25):.0f}-"
        f"{np.percentile(spans, 75):.0f}), columns with a survivor median "
        f"{np.median(columns):.0f}; load {os.getloadavg()[0]:.2f}"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="UDDS")
    parser.add_argument("--grid", type=int, default=1001, help="SOC nodes (speed-spaced)")
    parser.add_argument("--steps", type=int, default=64, help="prunable steps timed")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--spans", action="store_true", help="the survivors' ratio spans")
    args = parser.parse_args(argv)
    if args.spans:
        survivor_spans(args.cycle, args.grid)
        return 0

    import jax
    import jax.numpy as jnp

    import psfhv_opt
    from psfhv_opt.compiled import dp as cdp
    from psfhv_opt.compiled import model
    from psfhv_opt.kernels import dp as kernels
    from psfhv_opt.strategies import dp

    params, cycle = psfhv_opt.default_params(), psfhv_opt.load_cycle(args.cycle)
    full_problem = dp.build_problem(params, cycle, 0.6, soc_grid=args.grid)
    problem = dp.build_problem(params, cycle, 0.6, soc_grid=args.grid, prune_candidates=True)
    spec, _ = cdp.layout(problem)
    values, _ = cdp.backward(full_problem, cycle)
    d, fine = problem.demand, problem.fine_steps
    prunable = [
        k
        for k in range(problem.n_steps - 1)
        if not (problem.at_rest[k] or fine[k] or fine[k + 1])
        and d.torque_c3_nm[k] >= 0
        and d.omega_c3_rad_s[k] > 0
    ]
    steps = np.array(prunable[:: max(1, len(prunable) // args.steps)][: args.steps])
    dtype = np.dtype(problem.dtype).type
    big = dtype(kernels.BIG)

    def program(variant: str):
        sp = spec if variant != "dense" else dataclasses.replace(spec, prune_buckets=())

        def run(design, cost_to_go, w3, t3, dt, n_held, start):
            traced = model.traced_params(sp.base, design.astype(dtype))

            def body(total, x):
                v, w3, t3, dt, n_held, start = x
                cells = sp.between_nodes(v)
                stage = cdp._stage(
                    sp, traced, False, False, w3, t3, dt, n_held, start, dtype, with_on=False
                )
                parts = []
                for fuel, x_next in zip(stage[0::2], stage[1::2]):
                    inside, index, weight = cdp._locate(sp, False, x_next, dtype)
                    parts.append((jnp.where(inside, fuel, big), index, weight, x_next, None))
                reached = kernels.step_values(
                    parts, lambda i, w, _x: sp.to_go(cells, i, w), dtype, xp=model.XP
                )
                if variant == "full":
                    soc = kernels.state_to_soc(sp.nodes(False, dtype)[:, None], sp.state)
                    on = sp.candidates(dtype).engine_on(
                        traced, w3, t3, soc, start[None, :], xp=model.XP
                    )
                    x_next = kernels.soc_to_state(
                        soc + on.soc_rate_per_s * dt, sp.state, xp=model.XP
                    )
                    fuel = jnp.where(on.feasible, on.fuel_rate_g_s * dt, big)
                    best = cdp._on_row_minima(sp, False, cells, fuel, x_next, dtype)
                    evaluated = jnp.asarray(sp.soc_grid * sp.ratio_grid, jnp.int32)
                else:
                    best, _, _, evaluated = cdp._pruned_on_min(
                        sp, traced, False, cells, reached, (w3, t3, dt, start), dtype
                    )
                return total + jnp.sum(jnp.minimum(best, reached)), evaluated

            inputs = (cost_to_go, w3, t3, dt, n_held, start)
            return jax.lax.scan(body, dtype(0.0), inputs)

        return jax.jit(run)

    with jax.enable_x64(True):
        params64 = model.traced_params(spec.base, model.design_vector(params))
        omega_wheel, torque_wheel, dt_s = cdp.wheel_inputs(params, cycle)
        w3, t3 = model.c3_demand(params64, omega_wheel, torque_wheel)
        dt = jnp.asarray(dt_s)
        n_held, start = cdp._step_inputs(
            spec, params64, w3[:, None], t3[:, None], dt[:, None], dtype
        )
        inputs = (
            model.design_vector(params),
            jnp.asarray(values[steps + 1]),
            w3[steps].astype(dtype),
            t3[steps].astype(dtype),
            dt[steps].astype(dtype),
            n_held[steps],
            start[steps],
        )
        print(
            f"{args.cycle}, {args.grid} nodes x {spec.ratio_grid} ratios, {steps.size} "
            f"prunable steps; load {os.getloadavg()[0]:.2f} at start"
        )
        cpu = {}
        for variant, label in (
            ("full", "full"),
            ("pruned", "pruned"),
            ("dense", "test + dense chunks"),
        ):
            compiled = program(variant)
            out = jax.block_until_ready(compiled(*inputs))
            times = []
            for _ in range(args.runs):
                wall, clock = time.perf_counter(), time.process_time()
                out = jax.block_until_ready(compiled(*inputs))
                times.append((time.perf_counter() - wall, time.process_time() - clock))
            wall_s, cpu_s = np.median(times, axis=0)
            cpu[variant] = cpu_s
            share = float(np.mean(np.asarray(out[1]))) / (args.grid * spec.ratio_grid)
            print(
                f"  {label}: {wall_s * 1e3:.0f} ms wall, {cpu_s * 1e3:.0f} ms CPU, "
                f"{share:.0%} of the engine-on candidates evaluated, sum {float(out[0]):.6g} g; "
                f"load {os.getloadavg()[0]:.2f}"
            )
        full = cpu["full"]
        print(
            f"CPU against full: pruned {cpu['pruned'] / full:.2f}, test + dense chunks "
            f"{cpu['dense'] / full:.2f} (so the test alone about {cpu['dense'] / full - 1:+.2f} "
            "where every chunk with a survivor is evaluated whole)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
