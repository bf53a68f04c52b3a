"""``psfhv-opt benchmark``: causal controllers scored against DP, design by design."""

from __future__ import annotations

import sys

from psfhv_opt.commands.common import (
    add_dp_grids,
    add_parser,
    add_soc_init,
    print_json,
    progress_enabled,
    soc_from_args,
    strategy_options,
)

__all__ = ["add", "run", "resolve_controllers"]

_BUILTIN_PREFIX = "builtin:"


def add(sub) -> None:
    parser = add_parser(
        sub,
        "benchmark",
        "score causal controllers against DP on cycles and designs",
        "Run one or more causal controllers through the shared model (the protocol: at each "
        "step the controller gets the step's state and its admissible candidates and picks "
        "one; docs/benchmark.md) on every design and cycle, and score each run against DP: "
        "the gap at equal final SOC [%], where and why a run stopped (a dead end where DP "
        "is feasible, or a cycle DP cannot follow either), the SOC trajectory's summary and "
        "the wall time. Writes benchmark.md/.csv/.json/.png and DP's reference run of each "
        "design and cycle (dp/<design>/<cycle>.parquet) into --out; DP runs are cached "
        "(--cache). A controller is a factory pkg.module:factory(params) -> controller, "
        "or builtin:NAME (launch-reserve-ecms, adaptive-ecms, constant-s-ecms), or "
        "builtin for all three. Exit 0 if every run went through or stopped where DP "
        "stops too, 1 if some run hit a dead end or an error, 2 on bad input.",
        [
            "psfhv-opt benchmark --controller builtin --cycles UDDS HWFET",
            "psfhv-opt benchmark --controller mypkg.ems:make --cycles standard real-world random "
            "--out results/bench --json",
            "psfhv-opt benchmark --controller builtin:launch-reserve-ecms "
            "--designs studies/sweep_paper_neighbourhood.toml --cycles UDDS HWFET --soc-grid 601",
        ],
        not_ok="a run hit a dead end (infeasible where DP is feasible) or an error; "
        "one line on stderr names the first",
    )
    parser.add_argument(
        "--controller",
        action="append",
        metavar="SPEC",
        help="pkg.module:factory, builtin:NAME or builtin (repeatable; default: builtin)",
    )
    parser.add_argument(
        "--cycles",
        nargs="+",
        metavar="SET|NAME|FILE",
        help="cycle sets (standard, real-world, random), built-in cycle names "
        "or CSV files (default: standard real-world random)",
    )
    designs = parser.add_mutually_exclusive_group()
    designs.add_argument(
        "--design",
        metavar="FILE",
        help="one TOML design file (default: the paper's Table 2 design)",
    )
    designs.add_argument(
        "--designs",
        metavar="FILE",
        help="several designs: a sweep study TOML (its screened designs), a "
        "CSV with one design per row, or a design TOML",
    )
    add_soc_init(parser)
    add_dp_grids(parser)
    parser.add_argument(
        "--out",
        default="benchmark-results",
        metavar="DIR",
        help="output folder (default benchmark-results)",
    )
    parser.add_argument(
        "--cache", metavar="DIR", help="DP run cache (default OUT/cache; share it between runs)"
    )
    parser.add_argument(
        "--oracle",
        action="store_true",
        help="add the ECMS oracle (DP's policy on the same candidates) to "
        "each run's final SOC and check that it bounds the run",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the rows and the summary as JSON instead of the table",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def resolve_controllers(specs: list[str] | None) -> dict:
    """Name -> factory for each ``--controller`` spec (ValueError for a bad one)."""
    from psfhv_opt.benchmark.controllers import BUILTIN
    from psfhv_opt.benchmark.protocol import load_factory

    out = {}
    for spec in specs or ["builtin"]:
        if spec == "builtin":
            out.update(BUILTIN)
        elif spec.startswith(_BUILTIN_PREFIX):
            name = spec[len(_BUILTIN_PREFIX) :]
            if name not in BUILTIN:
                raise ValueError(
                    f"--controller {spec!r}: allowed built-ins are " + ", ".join(BUILTIN)
                )
            out[name] = BUILTIN[name]
        else:
            out[spec] = load_factory(spec)
    return out


def run(args) -> int:
    from pathlib import Path

    from psfhv_opt.benchmark import benchmark, cycle_set, load_designs, write_report
    from psfhv_opt.benchmark.suite import DEFAULT_SETS
    from psfhv_opt.checks import check_strategy_options, output_dir
    from psfhv_opt.kinematics import check_design

    controllers = resolve_controllers(args.controller)
    soc = soc_from_args(args)
    designs = load_designs(args.designs or args.design)
    if args.design:
        designs = [("design", designs[0][1])]
    for name, params in designs:
        try:
            check_design(params.design)
        except ValueError as exc:
            raise ValueError(f"design {name!r}: {exc}") from None
    cycles = cycle_set(args.cycles or DEFAULT_SETS)
    options = strategy_options(args)
    if options:
        check_strategy_options("dp", designs[0][1], cycles[0][1], soc, options)
    out = output_dir(args.out, "--out")
    cache = output_dir(args.cache or Path(out) / "cache", "--cache")
    rows: list[dict] = []
    meta = {
        "soc_initial": soc,
        "dp_options": options,
        "controllers": list(controllers),
        "designs": [name for name, _ in designs],
        "cycles": [c.name for _, c in cycles],
    }
    try:
        benchmark(
            controllers,
            designs,
            cycles,
            soc_initial=soc,
            dp_options=options,
            cache_dir=cache,
            export_dir=Path(out) / "dp",
            oracle=args.oracle,
            progress=progress_enabled(args),
            on_row=rows.append,
        )
    except KeyboardInterrupt:
        if rows:  # keep what was done
            write_report(rows, out, {**meta, "interrupted": True})
        raise
    paths = write_report(rows, out, meta)
    failed = [r for r in rows if r["verdict"] in ("dead_end", "error")]
    if args.json:
        from psfhv_opt.benchmark.report import summarise

        print_json({"meta": meta, "summary": summarise(rows), "rows": rows})
    else:
        print(paths[0].read_text(), end="")
        print(f"wrote {', '.join(str(p) for p in paths)}", file=sys.stderr)
    if failed:
        first = failed[0]
        print(
            f"psfhv-opt benchmark: {len(failed)} of {len(rows)} runs hit a dead end or an "
            f"error (first: {first['controller']} on {first['cycle']}, design "
            f"{first['design']}: {first['message']})",
            file=sys.stderr,
        )
        return 1
    return 0
