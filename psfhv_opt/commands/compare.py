"""``psfhv-opt compare``: every strategy on one cycle, at equal final SOC."""

from __future__ import annotations

import sys

from psfhv_opt.commands.common import (
    add_common,
    add_cycle_args,
    add_dp_grids,
    add_parser,
    add_soc_init,
    inputs_checked,
    load_cycle_arg,
    not_ok_exit,
    params_from_args,
    print_json,
    progress_enabled,
    soc_from_args,
    strategy_options,
)

__all__ = ["add", "run"]


def add(sub) -> None:
    parser = add_parser(
        sub,
        "compare",
        "every strategy on one cycle: fuel, gap to DP, final SOC, wall time",
        "Run ECMS, adaptive ECMS, launch-reserve ECMS, the ECMS oracle, DP and the NLP (on "
        "DP's engine schedule) on one cycle and print one row each: fuel [g], km/L, the "
        "final SOC, the fuel at equal final SOC (corrected by DP's value of the SOC "
        "difference; the method is named), the gap to DP at equal final SOC [%], the wall "
        "time and the status. The options are checked before any strategy runs.",
        [
            "psfhv-opt compare --cycle UDDS",
            "psfhv-opt compare --cycle wltc --soc-grid 601 --plot figs/ --json",
        ],
        not_ok="a strategy's row is not ok (infeasible, failed, error, ...); one line on "
        "stderr names them",
    )
    add_common(parser)
    add_cycle_args(parser)
    parser.add_argument(
        "--plot",
        metavar="DIR",
        help="write the strategies side by side (SOC, mode and fuel against "
        "time) to DIR/compare_<cycle>.png",
    )
    add_soc_init(parser)
    add_dp_grids(parser)


def _cell(value, spec: str) -> str:
    """``value`` formatted by ``spec``, or a right-aligned "-" for a missing one."""
    width = int(spec.lstrip("+").split(".")[0])
    return format("-", f">{width}") if value is None else format(value, spec)


def run(args) -> int:
    from psfhv_opt.checks import check_strategy_options, output_dir, output_files
    from psfhv_opt.plotting.result import comparison_figure_name
    from psfhv_opt.compare import compare_rows
    from psfhv_opt.kinematics import check_design

    params = params_from_args(args)
    check_design(params.design)
    soc = soc_from_args(args)
    if args.plot:
        output_dir(args.plot, "--plot")
    cycle = load_cycle_arg(args)
    if args.plot:
        output_files(args.plot, [comparison_figure_name(cycle.name)], "--plot")
    options = strategy_options(args)
    # DP's grids (and their memory over the whole cycle), which the oracle, the NLP's
    # schedule and the equal-SOC correction share
    check_strategy_options("dp", params, cycle, soc, options)
    inputs_checked()
    results: dict = {}
    rows = compare_rows(
        params, cycle, soc, options, progress=progress_enabled(args), results=results
    )
    if args.plot and results:
        from psfhv_opt.plotting import write_comparison

        path = write_comparison(results, f"{args.plot}/{comparison_figure_name(cycle.name)}")
        print(f"wrote {path}", file=sys.stderr)
    problems = [f"{r['strategy']} {r['status']}" for r in rows if r["status"] != "ok"]
    if args.json:
        print_json({"cycle": cycle.name, "soc_initial": soc, "rows": rows})
        return not_ok_exit("compare", problems)
    print(f"{cycle.name}, initial SOC {soc:.3f}; gap to DP at equal final SOC")
    print(
        f"  {'strategy':<20} {'fuel [g]':>9} {'km/L':>7} {'SOC end':>8} {'equal SOC [g]':>13} "
        f"{'gap to DP':>10} {'wall [s]':>9}  status; SOC correction"
    )
    for r in rows:
        method = r.get("soc_correction_method") or ""
        print(
            f"  {r['strategy']:<20} {_cell(r['fuel_g'], '9.1f')} "
            f"{_cell(r['fuel_economy_km_per_l'], '7.2f')} {_cell(r['soc_final'], '8.4f')} "
            f"{_cell(r['fuel_equal_soc_g'], '13.1f')} {_cell(r['gap_to_dp_pct'], '+9.2f')}% "
            f"{_cell(r['wall_s'], '9.2f')}  {r['status']}"
            + (f" ({r['message']})" if r["status"] != "ok" and r["message"] else "")
            + (f"; {method}" if method else "")
        )
    return not_ok_exit("compare", problems)
