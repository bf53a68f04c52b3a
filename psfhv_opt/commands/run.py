"""``psfhv-opt run``: one strategy on one drive cycle."""

from __future__ import annotations

import sys
from pathlib import Path

from psfhv_opt.commands.common import (
    add_common,
    add_cycle_args,
    add_dp_grids,
    add_parser,
    add_soc_init,
    inputs_checked,
    load_cycle_arg,
    params_from_args,
    print_json,
    progress_enabled,
    soc_from_args,
    strategy_options,
)

__all__ = ["add", "run"]


def add(sub) -> None:
    from psfhv_opt.strategies import STRATEGIES

    parser = add_parser(
        sub,
        "run",
        "run one strategy on one drive cycle",
        "Run one energy-management strategy on one drive cycle and report fuel [g, L], "
        "km/L, L/100 km, the SOC, the energy breakdown, the status and the wall time.",
        [
            "psfhv-opt run --cycle UDDS --strategy ecms",
            "psfhv-opt run --cycle wltc --strategy dp --soc-grid 601 --plot figs/",
            "psfhv-opt run --cycle trip.csv --resample 1 --save results/trip.parquet",
        ],
        not_ok="the run's status is not ok (infeasible, failed, soc_window_missed, ...); "
        "one line on stderr names it",
    )
    add_common(parser)
    add_cycle_args(parser)
    parser.add_argument(
        "--strategy",
        default="ecms",
        choices=sorted(STRATEGIES),
        help="energy-management strategy (default ecms)",
    )
    add_soc_init(parser)
    add_dp_grids(parser)
    parser.add_argument("--plot", metavar="DIR", help="write the figures (PNG) to DIR")
    parser.add_argument("--save", metavar="FILE", help="write the time series (.parquet or .csv)")


def run(args) -> int:
    from psfhv_opt.checks import output_dir, output_file, output_files
    from psfhv_opt.strategies import run_strategy

    params = params_from_args(args)
    soc = soc_from_args(args)
    options = strategy_options(args)
    if args.strategy != "dp" and options:
        raise ValueError(f"--soc-grid/--ratio-grid apply to --strategy dp, not {args.strategy}")
    if args.save:
        output_file(args.save, "--save", (".parquet", ".csv"))
        # the summary goes beside it (Result.save)
        output_file(Path(args.save).with_suffix(".json"), "--save (its summary .json)")
    if args.plot:
        output_dir(args.plot, "--plot")
    cycle = load_cycle_arg(args)
    if args.plot:
        from psfhv_opt.plotting.result import result_figure_names

        output_files(args.plot, result_figure_names(args.strategy, cycle.name), "--plot")
    inputs_checked()
    result = run_strategy(
        args.strategy, params, cycle, soc, progress=progress_enabled(args), **options
    )
    summary = result.to_json_dict()
    if args.save:
        result.save(args.save)
    if args.plot:
        from psfhv_opt.plotting import plot_result

        for path in plot_result(result, params, args.plot):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print_json(summary)
    else:
        print(f"{summary['strategy']} on {summary['cycle']}: {summary['status']}")
        print(
            f"  distance {summary['distance_km']:.2f} km, fuel {summary['fuel_g']:.1f} g "
            f"({summary['fuel_l']:.3f} L), "
            f"{summary['fuel_economy_km_per_l'] or float('nan'):.2f} km/L, "
            f"{summary['fuel_l_per_100km'] or float('nan'):.2f} L/100 km"
        )
        print(
            f"  SOC {summary['soc_initial']:.4f} -> {summary['soc_final']:.4f}, "
            f"wall {summary['wall_s']:.2f} s"
        )
    if result.summary.get("status") != "ok":
        print(
            f"psfhv-opt run: {result.summary.get('status')}: {result.summary.get('message')}",
            file=sys.stderr,
        )
        return 1
    return 0
