"""The ``psfhv-opt`` command line.

Each subcommand has an ``_add_<name>`` function that declares its arguments and a
``_cmd_<name>`` function that runs it. Bad input is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from psfhv_opt.params import PSFHV, default_params, load_design, write_design

__all__ = ["main", "build_parser"]


def _params(args) -> PSFHV:
    return load_design(args.design) if getattr(args, "design", None) else default_params()


def _print_json(payload: dict) -> None:
    print(json.dumps(payload, indent=2, allow_nan=False, default=_json_default))


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(f"cannot serialise {type(value).__name__}")


def _add_common(parser: argparse.ArgumentParser, json_flag: bool = True) -> None:
    parser.add_argument("--design", metavar="FILE",
                        help="TOML design file (default: the paper's Table 2 design)")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON instead of text")


# --- info -----------------------------------------------------------------------------------

def _add_info(sub) -> None:
    parser = sub.add_parser("info", help="the design, its mode points, feasibility and derived numbers")
    _add_common(parser)
    parser.add_argument("--write-design", metavar="FILE",
                        help="write the design (default or --design) to an editable TOML file")


def _cmd_info(args) -> int:
    from psfhv_opt.design_info import design_info

    params = _params(args)
    if args.write_design:
        path = write_design(params, args.write_design)
        print(f"wrote design to {path}", file=sys.stderr)
    info = design_info(params)
    if args.json:
        _print_json(info)
        return 0
    d, mp, der = info["design"], info["mode_points"], info["derived"]
    print("PS-FHV design (Song, Kum, Kim 2018)")
    print(f"  k1 = {d['k1']}, k2 = {d['k2']}, k3 = {d['k3']}, k_fd = {d['k_fd']}, k_fw = {d['k_fw']}")
    print(f"  CVT ratio {d['n_min']} .. {d['n_max']}, shift rate <= {d['dn_max_per_s']} 1/s")
    print(f"  mode points: N_en = k3/k2 = {mp['n_engine_neutral']:.4f}, "
          f"N_fn = k3/k1 = {mp['n_flywheel_neutral']:.4f}")
    print(f"  full hybrid function: {'yes' if info['feasible'] else 'NO'} "
          f"({info['feasibility_reason']})")
    print(f"  flywheel E_max = {der['flywheel_energy_max_kj']:.1f} kJ "
          f"({der['flywheel_energy_max_kwh']:.3f} kWh)")
    print(f"  reflected inertia: flywheel at carrier 2 = "
          f"{der['inertia_flywheel_at_carrier2_kg_m2']:.3f} kg m^2, vehicle at carrier 3 = "
          f"{der['inertia_vehicle_at_carrier3_kg_m2']:.2f} kg m^2")
    print(f"  engine: {der['engine_power_max_kw']:.1f} kW, {der['engine_torque_max_nm']:.1f} N m, "
          f"min BSFC {der['engine_bsfc_min_g_kwh']:.1f} g/kWh at "
          f"{der['engine_bsfc_min_at_rpm']:.0f} rpm / {der['engine_bsfc_min_at_nm']:.0f} N m")
    return 0


# --- run ------------------------------------------------------------------------------------

def _add_run(sub) -> None:
    from psfhv_opt.strategies import STRATEGIES

    parser = sub.add_parser("run", help="run one strategy on one drive cycle")
    _add_common(parser)
    parser.add_argument("--cycle", default="UDDS", help="UDDS, HWFET or a CSV file (default UDDS)")
    parser.add_argument("--strategy", default="ecms", choices=sorted(STRATEGIES),
                        help="energy-management strategy (default ecms)")
    parser.add_argument("--soc-init", type=float, default=0.6, metavar="X",
                        help="initial flywheel SOC in [0, 1] (default 0.6)")
    parser.add_argument("--soc-grid", type=int, metavar="N", help="DP: number of SOC grid points")
    parser.add_argument("--ratio-grid", type=int, metavar="N", help="DP: number of CVT ratio candidates")
    parser.add_argument("--plot", metavar="DIR", help="write the figures (PNG) to DIR")
    parser.add_argument("--save", metavar="FILE", help="write the time series (.parquet or .csv)")


def _strategy_options(args) -> dict:
    options = {}
    if getattr(args, "soc_grid", None) is not None:
        options["soc_grid"] = args.soc_grid
    if getattr(args, "ratio_grid", None) is not None:
        options["ratio_grid"] = args.ratio_grid
    return options


def _cmd_run(args) -> int:
    from psfhv_opt.cycles import load_cycle
    from psfhv_opt.strategies import run_strategy

    params = _params(args)
    cycle = load_cycle(args.cycle)
    options = _strategy_options(args)
    if args.strategy != "dp" and options:
        raise ValueError(f"--soc-grid/--ratio-grid apply to --strategy dp, not {args.strategy}")
    result = run_strategy(args.strategy, params, cycle, args.soc_init, progress=not args.json,
                          **options)
    summary = result.to_json_dict()
    if args.save:
        result.save(args.save)
    if args.plot:
        from psfhv_opt.plotting import plot_result

        for path in plot_result(result, params, args.plot):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        _print_json(summary)
    else:
        print(f"{summary['strategy']} on {summary['cycle']}: {summary['status']}")
        print(f"  distance {summary['distance_km']:.2f} km, fuel {summary['fuel_g']:.1f} g "
              f"({summary['fuel_l']:.3f} L), {summary['fuel_economy_km_per_l'] or float('nan'):.2f} km/L, "
              f"{summary['fuel_l_per_100km'] or float('nan'):.2f} L/100 km")
        print(f"  SOC {summary['soc_initial']:.4f} -> {summary['soc_final']:.4f}, "
              f"wall {summary['wall_s']:.2f} s")
    if result.summary.get("status") != "ok":
        print(f"psfhv-opt run: {result.summary.get('status')}: {result.summary.get('message')}",
              file=sys.stderr)
        return 1
    return 0


# --- sweep ----------------------------------------------------------------------------------

def _add_sweep(sub) -> None:
    parser = sub.add_parser("sweep", help="run a design-space sweep from a study config "
                                          "(resumable: finished rows are skipped)")
    parser.add_argument("--config", required=True, metavar="FILE", help="study config (TOML)")
    parser.add_argument("--out", required=True, metavar="DIR", help="results store directory")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="parallel worker processes for --backend loky (default 1)")
    parser.add_argument("--backend", default="loky", choices=("loky", "dask"),
                        help="joblib backend (default loky; dask needs --scheduler)")
    parser.add_argument("--scheduler", metavar="ADDR",
                        help="dask.distributed scheduler address, e.g. tcp://host:8786")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cmd_sweep(args) -> int:
    from psfhv_opt.sweep import load_study, run_sweep

    if args.backend == "dask" and args.jobs != 1:
        raise ValueError(f"--jobs {args.jobs} applies to --backend loky; with dask the "
                         "cluster's workers set the parallelism")
    study = load_study(args.config)
    summary = run_sweep(study, args.out, jobs=args.jobs, backend=args.backend,
                        scheduler=args.scheduler, progress=not args.no_progress)
    print(f"sweep {study.name}: {summary.line()}")
    return 0


def _add_sweep_report(sub) -> None:
    parser = sub.add_parser("sweep-report", help="ECMS-vs-DP gap, top designs and Pareto front "
                                                 "(CSV + PNG) of a sweep directory")
    parser.add_argument("dir", metavar="DIR", help="a directory written by psfhv-opt sweep")
    parser.add_argument("--top", type=int, default=20, metavar="N",
                        help="how many designs top_designs.csv lists (default 20)")


def _cmd_sweep_report(args) -> int:
    from psfhv_opt.sweep import sweep_report

    if args.top < 1:
        raise ValueError(f"--top {args.top}: must be >= 1")
    for path in sweep_report(args.dir, top_n=args.top):
        print(f"wrote {path}")
    return 0


# --- performance ----------------------------------------------------------------------------

def _add_performance(sub) -> None:
    parser = sub.add_parser("performance", help="top speed, gradeability and full-throttle "
                                                "acceleration (paper Sec. 4.2-4.3)")
    _add_common(parser)
    parser.add_argument("--plot", metavar="DIR", help="write the figures (PNG) to DIR")
    parser.add_argument("--dt", type=float, default=0.01, metavar="S",
                        help="time step of the acceleration runs [s] (default 0.01)")


def _cmd_performance(args) -> int:
    from psfhv_opt import performance

    params = _params(args)
    socs = (0.0, 0.5, 1.0)
    table, runs = performance.acceleration_sweep(params, socs, progress=not args.json,
                                                 dt_s=args.dt)
    report = performance.performance_report(params, table=table)
    if args.plot:
        for path in performance.write_figures(params, args.plot, runs, {"default losses": table}):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        _print_json(report)
        return 0
    grade = report["gradeability"]
    fmt = lambda x: "unbounded" if x is None else f"{x:.1f} %"  # noqa: E731
    print(f"top speed (level road): {report['top_speed_kmh']:.1f} km/h")
    print(f"gradeability at 15 km/h: {fmt(report['gradeability_pct_at_15kmh'])} steady "
          f"(engine only), tyre adhesion limit {fmt(grade['adhesion_pct'])}")
    for row in report["acceleration"]:
        t100 = "n/a" if row["t_0_100_s"] is None else f"{row['t_0_100_s']:.2f} s"
        t160 = "n/a" if row["t_0_160_s"] is None else f"{row['t_0_160_s']:.2f} s"
        print(f"  initial SOC {row['soc_initial']:.0%}: 0-100 km/h {t100}, 0-160 km/h {t160}")
    return 0


# --- compare --------------------------------------------------------------------------------

def _add_compare(sub) -> None:
    parser = sub.add_parser("compare", help="ECMS, adaptive ECMS, DP and the NLP on one cycle: fuel, "
                                            "gap to DP, final SOC, wall time")
    _add_common(parser)
    parser.add_argument("--cycle", default="UDDS", help="UDDS, HWFET or a CSV file (default UDDS)")
    parser.add_argument("--soc-init", type=float, default=0.6, metavar="X",
                        help="initial flywheel SOC in [0, 1] (default 0.6)")
    parser.add_argument("--soc-grid", type=int, metavar="N", help="DP: number of SOC grid points")
    parser.add_argument("--ratio-grid", type=int, metavar="N", help="DP: number of CVT ratio candidates")


def _cmd_compare(args) -> int:
    from psfhv_opt.compare import compare_rows
    from psfhv_opt.cycles import load_cycle

    params = _params(args)
    cycle = load_cycle(args.cycle)
    rows = compare_rows(params, cycle, args.soc_init, _strategy_options(args),
                        progress=not args.json)
    if args.json:
        _print_json({"cycle": cycle.name, "soc_initial": args.soc_init, "rows": rows})
        return 0
    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    print(f"{cycle.name}, initial SOC {args.soc_init:.3f}")
    print(f"  {'strategy':<14} {'fuel [g]':>9} {'km/L':>7} {'gap to DP':>10} {'SOC end':>8} "
          f"{'wall [s]':>9}  status")
    for r in rows:
        print(f"  {r['strategy']:<14} {fmt(r['fuel_g'], '9.1f')} "
              f"{fmt(r['fuel_economy_km_per_l'], '7.2f')} {fmt(r['gap_to_dp_pct'], '+9.2f')}% "
              f"{fmt(r['soc_final'], '8.4f')} {fmt(r['wall_s'], '9.2f')}  {r['status']}"
              + (f" ({r['message']})" if r["status"] != "ok" and r["message"] else ""))
    return 0


# --- compare-vehicles -----------------------------------------------------------------------

def _add_compare_vehicles(sub) -> None:
    parser = sub.add_parser("compare-vehicles", help="the paper's comparison (Sec. 4.5): "
                            "conventional, parallel HEV, power-split HEV and PS-FHV on UDDS, "
                            "HWFET and 0-100 / 60-120 km/h")
    _add_common(parser)
    parser.add_argument("--plot", metavar="DIR",
                        help="write the radar chart (Fig. 27) and loss bars (Fig. 26) to DIR")
    parser.add_argument("--quick", action="store_true",
                        help="first 200 s of each cycle on coarse grids (a smoke test)")


def _cmd_compare_vehicles(args) -> int:
    from psfhv_opt.vehicles import compare

    rows = compare.compare_vehicles(_params(args), quick=args.quick, progress=not args.json)
    if args.plot:
        for path in (compare.plot_radar(rows, f"{args.plot}/compare_vehicles_radar.png"),
                     compare.plot_losses(rows, f"{args.plot}/compare_vehicles_losses.png")):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        _print_json(compare.json_rows(rows))
        return 0
    print(f"{'vehicle':<16} {'mass kg':>8} {'UDDS km/L':>10} {'HWFET km/L':>11} "
          f"{'0-100 s':>8} {'60-120 s':>9}")
    fmt = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
    for row in rows:
        print(f"{row['vehicle']:<16} {row['mass_kg']:>8.0f} {fmt(row['udds_km_per_l']):>10} "
              f"{fmt(row['hwfet_km_per_l']):>11} {fmt(row['t_0_100_s']):>8} "
              f"{fmt(row['t_60_120_s']):>9}")
    return 0


# --- parser and entry point -----------------------------------------------------------------

_COMMANDS = {
    "info": (_add_info, _cmd_info),
    "run": (_add_run, _cmd_run),
    "compare": (_add_compare, _cmd_compare),
    "performance": (_add_performance, _cmd_performance),
    "sweep": (_add_sweep, _cmd_sweep),
    "sweep-report": (_add_sweep_report, _cmd_sweep_report),
    "compare-vehicles": (_add_compare_vehicles, _cmd_compare_vehicles),
}


def build_parser() -> argparse.ArgumentParser:
    from psfhv_opt import __version__

    parser = argparse.ArgumentParser(
        prog="psfhv-opt",
        description="Power-split flywheel hybrid (Song, Kum, Kim 2018): model, ECMS, DP, NLP "
                    "and design sweeps.")
    parser.add_argument("--version", action="version", version=f"psfhv-opt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add, _ in _COMMANDS.values():
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")  # the CLI only writes files; never open a window
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return _COMMANDS[args.command][1](args)
    except (ValueError, FileNotFoundError, IsADirectoryError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"psfhv-opt {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"psfhv-opt {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
