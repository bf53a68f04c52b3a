"""``psfhv-opt performance``: top speed, gradeability and full-throttle acceleration."""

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
        "performance",
        "top speed, gradeability and full-throttle acceleration",
        "The paper's performance analyses (Sec. 4.2-4.3): top speed on a level road, "
        "gradeability at 15 km/h, and 0-100 / 0-160 km/h times from initial SOC 0, 0.5 and 1.",
        ["psfhv-opt performance", "psfhv-opt performance --design my.toml --plot figs/ --json"],
        not_ok="an acceleration run is not ok (infeasible, or the speed not reached in time)",
    )
    add_common(parser)
    parser.add_argument("--plot", metavar="DIR", help="write the figures (PNG) to DIR")
    parser.add_argument(
        "--dt",
        type=float,
        default=0.01,
        metavar="S",
        help="time step of the acceleration runs [s] (default 0.01)",
    )


def run(args) -> int:
    from psfhv_opt import performance
    from psfhv_opt.checks import output_dir, output_files
    from psfhv_opt.performance.launch import check_dt_s
    from psfhv_opt.plotting.performance import FIGURE_NAMES

    params = params_from_args(args)
    check_dt_s(args.dt)  # before the progress bar of the first run
    if args.plot:
        output_dir(args.plot, "--plot")
        output_files(args.plot, FIGURE_NAMES, "--plot")
    inputs_checked()
    socs = (0.0, 0.5, 1.0)
    table, runs = performance.acceleration_sweep(
        params, socs, progress=progress_enabled(args), dt_s=args.dt
    )
    report = performance.performance_report(params, table=table)
    if args.plot:
        from psfhv_opt.plotting.performance import write_figures

        for path in write_figures(params, args.plot, runs, {"default losses": table}):
            print(f"wrote {path}", file=sys.stderr)
    problems = [
        f"acceleration from SOC {row['soc_initial']:g} {row['status']}"
        for row in report["acceleration"]
        if row["status"] != "ok"
    ]
    if args.json:
        print_json(report)
        return not_ok_exit("performance", problems)
    grade = report["gradeability"]
    fmt = lambda x: "unbounded" if x is None else f"{x:.1f} %"  # noqa: E731
    print(f"top speed (level road): {report['top_speed_kmh']:.1f} km/h")
    print(
        f"gradeability at 15 km/h: {fmt(report['gradeability_pct_at_15kmh'])}, limited by "
        f"{report['gradeability_limited_by']} (powertrain steady, engine only: "
        f"{fmt(grade['steady_pct'])}; tyre adhesion: {fmt(grade['adhesion_pct'])})"
    )
    for row in report["acceleration"]:
        t100 = "n/a" if row["t_0_100_s"] is None else f"{row['t_0_100_s']:.2f} s"
        t160 = "n/a" if row["t_0_160_s"] is None else f"{row['t_0_160_s']:.2f} s"
        print(f"  initial SOC {row['soc_initial']:.0%}: 0-100 km/h {t100}, 0-160 km/h {t160}")
    return not_ok_exit("performance", problems)
