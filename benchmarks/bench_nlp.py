"""Benchmark: the NLP on a full cycle, warm-started from DP's trajectory and cold-started.

Prints the time to build the transcription (once per design, schedule and method) and
the first call of each start (it creates the Ipopt instances), then for each start the
Ipopt iterations (per solve: a cold start's smoothed first solve, then the sign-fixed
passes), the wall time of ``nlp.solve``
given the schedule, the re-simulated fuel, and the cold/warm ratios. The schedule (DP) is
computed once beforehand and not counted. Each start is timed ``--repeat`` times (best kept),
because other processes share the machine.
Target (issue 6): UDDS warm start <= 5 s and <= 200 iterations on a 2-core machine.

    python benchmarks/bench_nlp.py [--cycle UDDS] [--soc-init 0.6] [--schedule dp|ecms]
"""

from __future__ import annotations

import argparse
import os
import time

from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import nlp, run_strategy


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="UDDS")
    parser.add_argument("--soc-init", type=float, default=0.6)
    parser.add_argument("--schedule", default="dp", choices=nlp.SCHEDULES)
    parser.add_argument("--repeat", type=int, default=2, help="timed runs per start (best kept)")
    args = parser.parse_args(argv)
    params, cycle = default_params(), load_cycle(args.cycle)
    # Other processes share the machine; their load is printed with the timings.
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (1 min)")
    start = time.perf_counter()
    base = run_strategy(args.schedule, params, cycle, args.soc_init)
    print(
        f"{args.schedule} schedule on {cycle.name}: {base.summary['status']}, "
        f"{base.summary['fuel_g']:.2f} g, {time.perf_counter() - start:.2f} s (not counted)"
    )
    start = time.perf_counter()
    on = base.timeseries["engine_on"].to_numpy(bool)
    tr = nlp.build_transcription(params, on, "euler")
    print(
        f"build transcription: {time.perf_counter() - start:.2f} s ({cycle.n_steps} steps, "
        f"{int(on.sum())} engine-on, {tr.n_x} variables, {tr.n_g} constraints)"
    )
    rows = {}
    for label, warm in (("warm", True), ("cold", False)):
        # The first call also creates the Ipopt instances (kept in the transcription).
        start = time.perf_counter()
        nlp.solve(params, cycle, args.soc_init, schedule=base, warm_start=warm)
        print(
            f"{label}, first call (creates its Ipopt instances): "
            f"{time.perf_counter() - start:.2f} s"
        )
        best = None
        for _ in range(max(args.repeat, 1)):
            start = time.perf_counter()
            result = nlp.solve(params, cycle, args.soc_init, schedule=base, warm_start=warm)
            wall_s = time.perf_counter() - start
            if best is None or wall_s < best[0]:
                best = (wall_s, {**result.summary, **result.diagnostics})
        wall_s, s = best
        rows[label] = (wall_s, s)
        print(
            f"{label}: {s['ipopt_status']}, {s['iterations']} iterations "
            f"(per solve {s['nlp_pass_iterations']}), wall {wall_s:.2f} s, "
            f"{wall_s / max(s['iterations'], 1) * 1e3:.0f} ms/iteration, fuel {s['fuel_g']:.2f} g "
            f"({100.0 * (s['fuel_g'] / base.summary['fuel_g'] - 1.0):+.2f} % vs "
            f"{args.schedule}), status {s['status']}"
        )
    (warm_s, warm), (cold_s, cold) = rows["warm"], rows["cold"]
    print(f"load average {os.getloadavg()[0]:.2f} (1 min)")
    print(
        f"cold/warm: wall x{cold_s / warm_s:.2f}, iterations "
        f"x{cold['iterations'] / max(warm['iterations'], 1):.2f}"
    )
    met = warm_s <= 5.0 and warm["iterations"] <= 200 and warm["status"] == "ok"
    print(f"target (warm <= 5 s, <= 200 iterations, status ok): {'met' if met else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
