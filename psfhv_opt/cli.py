"""The ``psfhv-opt`` command line.

Each subcommand has an ``_add_<name>`` function that declares its arguments and a
``_cmd_<name>`` function that runs it. Bad input is one line on stderr and exit code 2;
inputs and output paths are checked before any long work starts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings

import numpy as np

from psfhv_opt.params import PSFHV, default_params, load_design, write_design

__all__ = ["main", "build_parser"]


def _params(args) -> PSFHV:
    return load_design(args.design) if getattr(args, "design", None) else default_params()


def _jsonable(value):
    """Plain JSON types; non-finite numbers become null (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _print_json(payload) -> None:
    print(json.dumps(_jsonable(payload), indent=2, allow_nan=False, default=_json_default))


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(f"cannot serialise {type(value).__name__}")


def _progress(args) -> bool:
    """Progress bars unless --quiet (or --no-progress) or --json."""
    return not (getattr(args, "quiet", False) or getattr(args, "json", False))


def _add_common(parser: argparse.ArgumentParser, json_flag: bool = True,
                design: bool = True) -> None:
    if design:
        parser.add_argument("--design", metavar="FILE",
                            help="TOML design file (default: the paper's Table 2 design)")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _add_parser(sub, name: str, summary: str, description: str, examples: list[str]):
    """A subcommand with a one-line ``help``, a description and examples in ``--help``."""
    epilog = "examples:\n" + "\n".join(f"  {line}" for line in examples)
    return sub.add_parser(name, help=summary, description=description, epilog=epilog,
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def _add_cycle_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycle", default="UDDS",
                        help="a built-in cycle (UDDS, HWFET, WLTC3b, US06, NEDC; any case; "
                             "see `psfhv-opt cycles`) or a CSV file (default UDDS)")
    parser.add_argument("--resample", type=float, metavar="S",
                        help="resample the cycle to a uniform S-second step (linear "
                             "interpolation; default: as given), e.g. 1 for a 10 Hz log")


def _load_cycle(args):
    from psfhv_opt.cycles import check_cycle_size, load_cycle

    cycle = load_cycle(args.cycle)
    if args.resample is not None:
        cycle = cycle.resampled(args.resample)
    check_cycle_size(cycle)
    return cycle


def _soc(args) -> float:
    from psfhv_opt.checks import check_soc

    return check_soc(args.soc_init, "--soc-init")


# --- info -----------------------------------------------------------------------------------

def _add_info(sub) -> None:
    parser = _add_parser(
        sub, "info", "the design, its mode points, feasibility and derived numbers",
        "Print a design: its gear ratios, the mode points N_en = k3/k2 and N_fn = k3/k1, the "
        "full-hybrid verdict, the flywheel's E_max and the reflected inertias; optionally "
        "write it to an editable TOML design file.",
        ["psfhv-opt info", "psfhv-opt info --write-design my.toml",
         "psfhv-opt info --design my.toml --json"])
    _add_common(parser)
    parser.add_argument("--write-design", metavar="FILE",
                        help="write the design (default or --design) to an editable TOML file")


def _cmd_info(args) -> int:
    from psfhv_opt.checks import output_file
    from psfhv_opt.design_info import design_info

    params = _params(args)
    if args.write_design:
        output_file(args.write_design, "--write-design", (".toml",))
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

    parser = _add_parser(
        sub, "run", "run one strategy on one drive cycle",
        "Run one energy-management strategy on one drive cycle and report fuel [g, L], "
        "km/L, L/100 km, the SOC, the energy breakdown, the status and the wall time. "
        "Exit code 1 if the run is not ok (infeasible, failed), 2 for bad input.",
        ["psfhv-opt run --cycle UDDS --strategy ecms",
         "psfhv-opt run --cycle wltc --strategy dp --soc-grid 601 --plot figs/",
         "psfhv-opt run --cycle trip.csv --resample 1 --save results/trip.parquet"])
    _add_common(parser)
    _add_cycle_args(parser)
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
    from psfhv_opt.checks import output_dir, output_file
    from psfhv_opt.strategies import run_strategy

    params = _params(args)
    soc = _soc(args)
    options = _strategy_options(args)
    if args.strategy != "dp" and options:
        raise ValueError(f"--soc-grid/--ratio-grid apply to --strategy dp, not {args.strategy}")
    if args.save:
        output_file(args.save, "--save", (".parquet", ".csv"))
    if args.plot:
        output_dir(args.plot, "--plot")
    cycle = _load_cycle(args)
    result = run_strategy(args.strategy, params, cycle, soc, progress=_progress(args),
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
    parser = _add_parser(
        sub, "sweep", "run a design-space sweep from a study config (resumable)",
        "Run every (design, cycle, strategy) unit of a study config into a parquet store, "
        "one row per unit. The whole config is validated first (exit 2 before any unit "
        "runs); finished rows are skipped on a re-run; one sweep per directory at a time "
        "(a second one exits 2 and names the holder). See docs/sweeps.md.",
        ["psfhv-opt sweep --config studies/sweep_quick.toml --out results/sweep_quick --jobs 2",
         "psfhv-opt sweep --config study.toml --out DIR --retry-failed",
         "psfhv-opt sweep --config study.toml --out DIR --backend dask "
         "--scheduler tcp://host:8786 --timeout 600"])
    parser.add_argument("--config", required=True, metavar="FILE", help="study config (TOML)")
    parser.add_argument("--out", required=True, metavar="DIR", help="results store directory")
    parser.add_argument("--design", metavar="FILE",
                        help="TOML design file to use as the base design (replaces the "
                             "study's base_design)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="parallel worker processes for --backend loky (default 1)")
    parser.add_argument("--backend", default="loky", choices=("loky", "dask"),
                        help="joblib backend (default loky; dask needs --scheduler)")
    parser.add_argument("--scheduler", metavar="ADDR",
                        help="dask.distributed scheduler address, e.g. tcp://host:8786")
    parser.add_argument("--timeout", type=float, metavar="S",
                        help="dask: give up with an error when no worker connects, or no unit "
                             "finishes, for S seconds (default 600)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run again the stored units whose status is not ok (errors, "
                             "failed or infeasible runs); screened-out designs stay")
    parser.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true",
                        help="no progress bar")


def _cmd_sweep(args) -> int:
    import dataclasses

    from psfhv_opt.checks import output_dir
    from psfhv_opt.sweep import load_study, run_sweep

    if args.backend == "dask" and args.jobs != 1:
        raise ValueError(f"--jobs {args.jobs} applies to --backend loky; with dask the "
                         "cluster's workers set the parallelism")
    if args.timeout is not None and args.backend != "dask":
        raise ValueError(f"--timeout applies to --backend dask, not {args.backend}")
    study = load_study(args.config)
    if args.design:
        study = dataclasses.replace(study, base=load_design(args.design))
    output_dir(args.out, "--out")
    summary = run_sweep(study, args.out, jobs=args.jobs, backend=args.backend,
                        scheduler=args.scheduler, progress=_progress(args),
                        retry_failed=args.retry_failed,
                        **({} if args.timeout is None else {"timeout_s": args.timeout}))
    print(f"sweep {study.name}: {summary.line()}")
    return 0


def _add_sweep_report(sub) -> None:
    parser = _add_parser(
        sub, "sweep-report", "ECMS-vs-DP gap, top designs and Pareto front of a sweep",
        "Write the report of a sweep directory to DIR/report/: status counts, the "
        "ECMS-vs-DP gap per design, fuel against each swept parameter, the top designs and "
        "the fuel-vs-acceleration Pareto front (CSV + PNG). It reads the stored rows only "
        "(each row carries its design), so it takes no --design.",
        ["psfhv-opt sweep-report results/sweep_quick",
         "psfhv-opt sweep-report results/big --top 50"])
    parser.add_argument("dir", metavar="DIR", help="a directory written by psfhv-opt sweep")
    parser.add_argument("--quiet", action="store_true", help="accepted for symmetry: the "
                        "report draws no progress bar")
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
    parser = _add_parser(
        sub, "performance", "top speed, gradeability and full-throttle acceleration",
        "The paper's performance analyses (Sec. 4.2-4.3): top speed on a level road, "
        "gradeability at 15 km/h, and 0-100 / 0-160 km/h times from initial SOC 0, 0.5 and 1.",
        ["psfhv-opt performance", "psfhv-opt performance --design my.toml --plot figs/ --json"])
    _add_common(parser)
    parser.add_argument("--plot", metavar="DIR", help="write the figures (PNG) to DIR")
    parser.add_argument("--dt", type=float, default=0.01, metavar="S",
                        help="time step of the acceleration runs [s] (default 0.01)")


def _cmd_performance(args) -> int:
    from psfhv_opt import performance
    from psfhv_opt.checks import output_dir

    params = _params(args)
    if args.plot:
        output_dir(args.plot, "--plot")
    socs = (0.0, 0.5, 1.0)
    table, runs = performance.acceleration_sweep(params, socs, progress=_progress(args),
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
    parser = _add_parser(
        sub, "compare", "every strategy on one cycle: fuel, gap to DP, final SOC, wall time",
        "Run ECMS, adaptive ECMS, launch-reserve ECMS, the ECMS oracle, DP and the NLP (on "
        "DP's engine schedule) on one cycle and print one row each: fuel [g], km/L, the "
        "final SOC, the fuel at equal final SOC (corrected by DP's value of the SOC "
        "difference; the method is named), the gap to DP at equal final SOC [%], the wall "
        "time and the status. The options are checked before any strategy runs.",
        ["psfhv-opt compare --cycle UDDS",
         "psfhv-opt compare --cycle wltc --soc-grid 601 --plot figs/ --json"])
    _add_common(parser)
    _add_cycle_args(parser)
    parser.add_argument("--plot", metavar="DIR",
                        help="write the strategies side by side (SOC, mode and fuel against "
                             "time) to DIR/compare_<cycle>.png")
    parser.add_argument("--soc-init", type=float, default=0.6, metavar="X",
                        help="initial flywheel SOC in [0, 1] (default 0.6)")
    parser.add_argument("--soc-grid", type=int, metavar="N", help="DP: number of SOC grid points")
    parser.add_argument("--ratio-grid", type=int, metavar="N", help="DP: number of CVT ratio candidates")


def _cmd_compare(args) -> int:
    from psfhv_opt.checks import check_strategy_options, output_dir
    from psfhv_opt.compare import compare_rows
    from psfhv_opt.kinematics import check_design

    params = _params(args)
    check_design(params.design)
    soc = _soc(args)
    if args.plot:
        output_dir(args.plot, "--plot")
    cycle = _load_cycle(args)
    options = _strategy_options(args)
    if options:
        check_strategy_options("dp", params, cycle, soc, options)
    results: dict = {}
    rows = compare_rows(params, cycle, soc, options, progress=_progress(args), results=results)
    if args.plot and results:
        from psfhv_opt.plotting import write_comparison

        stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in cycle.name)
        path = write_comparison(results, f"{args.plot}/compare_{stem}.png")
        print(f"wrote {path}", file=sys.stderr)
    if args.json:
        _print_json({"cycle": cycle.name, "soc_initial": soc, "rows": rows})
        return 0
    def fmt(value, spec: str) -> str:
        width = int(spec.lstrip("+").split(".")[0])
        return format("-", f">{width}") if value is None else format(value, spec)

    print(f"{cycle.name}, initial SOC {soc:.3f}; gap to DP at equal final SOC")
    print(f"  {'strategy':<20} {'fuel [g]':>9} {'km/L':>7} {'SOC end':>8} {'equal SOC [g]':>13} "
          f"{'gap to DP':>10} {'wall [s]':>9}  status; SOC correction")
    for r in rows:
        method = r.get("soc_correction_method") or ""
        print(f"  {r['strategy']:<20} {fmt(r['fuel_g'], '9.1f')} "
              f"{fmt(r['fuel_economy_km_per_l'], '7.2f')} {fmt(r['soc_final'], '8.4f')} "
              f"{fmt(r['fuel_equal_soc_g'], '13.1f')} {fmt(r['gap_to_dp_pct'], '+9.2f')}% "
              f"{fmt(r['wall_s'], '9.2f')}  {r['status']}"
              + (f" ({r['message']})" if r["status"] != "ok" and r["message"] else "")
              + (f"; {method}" if method else ""))
    return 0


# --- compare-vehicles -----------------------------------------------------------------------

def _add_compare_vehicles(sub) -> None:
    parser = _add_parser(
        sub, "compare-vehicles", "the paper's comparison vehicles beside the PS-FHV",
        "The paper's comparison (Sec. 4.5): conventional, parallel HEV, power-split HEV and "
        "PS-FHV on UDDS and HWFET (DP and ECMS) and 0-100 / 60-120 km/h.",
        ["psfhv-opt compare-vehicles --quick", "psfhv-opt compare-vehicles --plot figs/ --json"])
    _add_common(parser)
    parser.add_argument("--plot", metavar="DIR",
                        help="write the radar chart (Fig. 27) and loss bars (Fig. 26) to DIR")
    parser.add_argument("--quick", action="store_true",
                        help="first 200 s of each cycle on coarse grids (a smoke test)")


def _cmd_compare_vehicles(args) -> int:
    from psfhv_opt.checks import output_dir
    from psfhv_opt.vehicles import compare

    params = _params(args)
    if args.plot:
        output_dir(args.plot, "--plot")
    rows = compare.compare_vehicles(params, quick=args.quick, progress=_progress(args))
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


# --- cycles ---------------------------------------------------------------------------------

def _add_cycles(sub) -> None:
    parser = _add_parser(
        sub, "cycles", "the built-in drive cycles: duration, distance, top speed, acceleration",
        "List the built-in drive cycles (psfhv_opt/data/README.md gives their provenance) "
        "with duration [s], distance [km], top and mean speed [km/h] and peak acceleration "
        "and deceleration [m/s^2]. Names are case-insensitive and have aliases (wltc = WLTC3b).",
        ["psfhv-opt cycles", "psfhv-opt cycles --json"])
    _add_common(parser, design=False)


def _cmd_cycles(args) -> int:
    from psfhv_opt.cycles import builtin_cycle_info

    rows = builtin_cycle_info()
    if args.json:
        _print_json(rows)
        return 0
    print(f"{'cycle':<8} {'duration':>9} {'distance':>9} {'top speed':>10} {'mean':>10} "
          f"{'max accel':>11} {'max decel':>11}  aliases")
    for r in rows:
        print(f"{r['name']:<8} {r['duration_s']:>7.0f} s {r['distance_km']:>6.2f} km "
              f"{r['speed_max_kmh']:>5.1f} km/h {r['speed_mean_kmh']:>5.1f} km/h "
              f"{r['accel_max_mps2']:>6.2f} m/s2 {r['decel_max_mps2']:>6.2f} m/s2  "
              f"{', '.join(r['aliases'])}")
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
    "cycles": (_add_cycles, _cmd_cycles),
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


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ""
        return f"{exc.strerror}: {where!s}" if where else exc.strerror
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")  # the CLI only writes files; never open a window
    parser = build_parser()
    args = parser.parse_args(argv)
    command = f"psfhv-opt {args.command}"

    def show_warning(message, category, filename, lineno, file=None, line=None):
        text = str(message).splitlines()[0] if str(message) else category.__name__
        print(f"{command}: warning: {text}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show_warning  # one line per warning, as the errors
        try:
            return _COMMANDS[args.command][1](args)
        except (ValueError, OSError) as exc:
            print(f"{command}: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{command}: interrupted", file=sys.stderr)
            return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
