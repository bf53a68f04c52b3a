"""``psfhv-opt compare-vehicles``: the paper's comparison vehicles beside the PS-FHV."""

from __future__ import annotations

import sys

from psfhv_opt.commands.common import (
    add_common,
    add_parser,
    inputs_checked,
    not_ok_exit,
    params_from_args,
    print_json,
    progress_enabled,
)

__all__ = ["add", "run"]


def add(sub) -> None:
    parser = add_parser(
        sub,
        "compare-vehicles",
        "the paper's comparison vehicles beside the PS-FHV",
        "The paper's comparison (Sec. 4.5): conventional, parallel HEV, power-split HEV and "
        "PS-FHV on UDDS and HWFET (DP and ECMS) and 0-100 / 60-120 km/h.",
        ["psfhv-opt compare-vehicles --quick", "psfhv-opt compare-vehicles --plot figs/ --json"],
        not_ok="a vehicle's run on a cycle is not ok (infeasible, failed, ...)",
    )
    add_common(parser)
    parser.add_argument(
        "--plot",
        metavar="DIR",
        help="write the radar chart (Fig. 27) and loss bars (Fig. 26) to DIR",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="first 200 s of each cycle on coarse grids (a smoke test)",
    )


def run(args) -> int:
    from psfhv_opt.checks import output_dir, output_files
    from psfhv_opt.vehicles import compare

    params = params_from_args(args)
    if args.plot:
        output_dir(args.plot, "--plot")
        output_files(args.plot, compare.FIGURE_NAMES, "--plot")
    inputs_checked()
    rows = compare.compare_vehicles(params, quick=args.quick, progress=progress_enabled(args))
    if args.plot:
        radar, losses = compare.FIGURE_NAMES
        for path in (
            compare.plot_radar(rows, f"{args.plot}/{radar}"),
            compare.plot_losses(rows, f"{args.plot}/{losses}"),
        ):
            print(f"wrote {path}", file=sys.stderr)
    problems = [
        f"{row['vehicle']} {key[: -len('_status')].replace('_', ' ')} {value}"
        for row in rows
        for key, value in row.items()
        if key.endswith("_status") and value != "ok"
    ]
    if args.json:
        print_json(compare.json_rows(rows))
        return not_ok_exit("compare-vehicles", problems)
    print(
        f"{'vehicle':<16} {'mass kg':>8} {'UDDS km/L':>10} {'HWFET km/L':>11} "
        f"{'0-100 s':>8} {'60-120 s':>9}"
    )
    fmt = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
    for row in rows:
        print(
            f"{row['vehicle']:<16} {row['mass_kg']:>8.0f} {fmt(row['udds_km_per_l']):>10} "
            f"{fmt(row['hwfet_km_per_l']):>11} {fmt(row['t_0_100_s']):>8} "
            f"{fmt(row['t_60_120_s']):>9}"
        )
    return not_ok_exit("compare-vehicles", problems)
