"""The ``psfhv-opt codesign`` and ``psfhv-opt sensitivity`` subcommands.

:func:`commands` maps each name to its ``(add, run)`` pair: ``add(sub)`` declares the
subcommand on the main parser's subparsers, ``run(args)`` runs it and returns the exit
code. The main CLI (:mod:`psfhv_opt.cli`) only registers them; bad input raises a
one-line ``ValueError`` that it prints.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

__all__ = [
    "commands",
    "add_codesign",
    "run_codesign_command",
    "add_sensitivity",
    "run_sensitivity_command",
]


def commands() -> dict:
    """``{name: (add, run)}`` of the co-design subcommands."""
    return {
        "codesign": (add_codesign, run_codesign_command),
        "sensitivity": (add_sensitivity, run_sensitivity_command),
    }


def _add_parser(sub, name: str, summary: str, description: str, examples: list[str], not_ok: str):
    from psfhv_opt.commands.common import add_parser

    return add_parser(sub, name, summary, description, examples, not_ok=not_ok)


def _add_common(parser: argparse.ArgumentParser, design: bool = True) -> None:
    if design:
        parser.add_argument(
            "--design",
            metavar="FILE",
            help="TOML design file (default: the paper's Table 2 design)",
        )
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _progress(args) -> bool:
    return not (args.quiet or args.json)


def _print_json(payload) -> None:
    from psfhv_opt.codesign.report import json_safe

    print(json.dumps(json_safe(payload), indent=2, allow_nan=False))


# --- codesign -------------------------------------------------------------------------------


def add_codesign(sub) -> None:
    parser = _add_parser(
        sub,
        "codesign",
        "gradient-based co-design: design and controls in one NLP",
        "Optimise the gear ratios, final drive, flywheel reduction and flywheel inertia named "
        "in the config's [bounds] together with the control of every cycle of the objective "
        "(EPA combined by default), in rounds: DP gives each cycle's on/off schedule at the "
        "current design, one CasADi/Ipopt NLP moves the design and the controls, under the "
        "lever screen, top speed, gradeability and 0-100 km/h constraints (docs/codesign.md). "
        "Runs every [[starts]] of the config (or --start NAME), checks the best design with "
        "DP on the [verify] grid and the performance analyses, and writes the design as a "
        "TOML file that --design reads back, with a JSON summary.",
        [
            "psfhv-opt codesign --config studies/codesign.toml --out results/codesign",
            "psfhv-opt codesign --config studies/codesign.toml --start paper --json",
        ],
        not_ok="no start ended ok (DP or the NLP failed from every start), or the best "
        "design fails a constraint of the verification",
    )
    parser.add_argument(
        "--config",
        required=True,
        metavar="FILE",
        help="co-design config TOML (see studies/codesign.toml)",
    )
    _add_common(parser, design=False)
    parser.add_argument(
        "--design",
        metavar="FILE",
        help="TOML design file that replaces the config's base_design (the "
        "base of the scaling and the start named after no fields)",
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        help="write codesign_design.toml (for --design) and codesign_summary.json",
    )
    parser.add_argument(
        "--start",
        action="append",
        metavar="NAME",
        help="run only this start of the config (repeatable)",
    )
    parser.add_argument(
        "--no-verify",
        action="store_true",
        help="skip DP on the fine grid and the performance checks",
    )


def run_codesign_command(args) -> int:
    from psfhv_opt import codesign
    from psfhv_opt.checks import output_dir, output_files
    from psfhv_opt.codesign import report
    from psfhv_opt.codesign.checkpoint import check_checkpoint_path
    from psfhv_opt.codesign.outer import checkpoint_stem, cycle_terms, start_slug
    from psfhv_opt.commands.common import inputs_checked, not_ok_exit
    from psfhv_opt.codesign.verify import performance_check

    config = codesign.load_config(args.config, base_design=args.design)
    # With --out every round is checkpointed under DIR/starts and each start's summary is
    # written when it ends; running the same command again resumes where it stopped.
    checkpoints = None if not args.out else Path(args.out) / "starts"
    if args.out:
        output_dir(args.out, "--out")
        output_files(args.out, ["codesign_design.toml", "codesign_summary.json"], "--out")
        output_dir(checkpoints, "--out")
        names = [name for name, _ in config.starts if not args.start or name in args.start]
        for name in names:
            slug = start_slug(name)
            output_files(checkpoints, [f"{slug}_design.toml", f"{slug}_summary.json"], "--out")
            check_checkpoint_path(checkpoints / checkpoint_stem(name), "--out")
    inputs_checked()

    def finished(run) -> None:
        if checkpoints is not None:
            report.write_run(config, run, checkpoints, stem=start_slug(run.start))

    runs, _ = codesign.run_starts(
        config, args.start, progress=_progress(args), checkpoint_dir=checkpoints, on_run=finished
    )
    if not any(run.status == "ok" for run in runs):  # it ran: a result, not bad input
        return not_ok_exit(
            "codesign", [f"start {run.start!r} {run.status} ({run.stop_reason})" for run in runs]
        )
    best = codesign.best_run(runs)
    verification = None
    if not args.no_verify:
        base_t = performance_check(config, config.base, None)["t_0_100_s"]
        verification = codesign.verify_design(config, best.theta, cycle_terms(config), base_t)
    starts = {"starts": report.starts_table(config, runs).to_dict(orient="records")}
    summary = report.run_summary(config, best, verification)
    summary.update(report.json_safe(starts))
    if args.out:
        report.write_run(config, best, args.out, verification, extra=starts)
        print(
            f"wrote {args.out}/codesign_design.toml and {args.out}/codesign_summary.json",
            file=sys.stderr,
        )
    ok = verification is None or verification["ok"]
    problems = (
        []
        if ok
        else ["the best design fails the verification (a constraint or DP on the fine grid)"]
    )
    if args.json:
        _print_json(summary)
        return not_ok_exit("codesign", problems)
    print(
        f"co-design {config.name!r}: best of {len(runs)} start(s) from {best.start!r}, "
        f"{len(best.rounds)} rounds ({best.stop_reason}), {best.iterations} Ipopt iterations, "
        f"{best.wall_s:.0f} s"
    )
    for name, value in summary["design"].items():
        bound = summary["at_bound"][name]
        print(f"  {name} = {value:.5g}" + (f" (at its {bound} bound)" if bound else ""))
    print(
        f"  combined fuel {best.combined_l_per_100km:.4f} L/100 km: "
        + ", ".join(f"{k} {v:.4f}" for k, v in best.fuel_l_per_100km.items())
    )
    if verification is not None:
        fuel, perf = verification["fuel"], verification["performance"]
        print(
            f"  verified: DP ({fuel['dp_options']['soc_grid']} SOC nodes) "
            f"{fuel['dp_combined_l_per_100km']:.4f}, NLP on its schedule "
            f"{fuel['nlp_combined_l_per_100km']:.4f} L/100 km"
        )
        print(
            "  margins: "
            + ", ".join(f"{k} {v:+.3g}" for k, v in perf["margins"].items())
            + ("" if perf["ok"] else "  (a constraint FAILS)")
        )
    return not_ok_exit("codesign", problems)


# --- sensitivity ----------------------------------------------------------------------------


def add_sensitivity(sub) -> None:
    parser = _add_parser(
        sub,
        "sensitivity",
        "dFuel/dtheta of each design parameter, per cycle and combined",
        "Fuel sensitivities to k1, k2, k3, k_fd, k_fw and the flywheel inertia at a design: "
        "DP's schedule on each cycle, then the NLP with the design held; by the envelope "
        "theorem the multipliers of the held design are the derivatives of the optimal fuel. "
        "Printed in g and L/100 km per unit and as elasticities (theta/F) dF/dtheta; with two "
        "or more cycles also combined (weighted mean). --fd checks them against central "
        "finite differences of the same NLP (tight re-solves; pass: within 2 % at Ipopt's "
        "success status).",
        [
            "psfhv-opt sensitivity --cycle UDDS --json",
            "psfhv-opt sensitivity --design my.toml --plot figs/ --fd",
        ],
        not_ok="the sensitivities are not ok (DP's schedule or the NLP failed on a cycle)",
    )
    _add_common(parser)
    parser.add_argument(
        "--cycle",
        action="append",
        metavar="NAME",
        help="a built-in cycle or a CSV file (repeatable; default UDDS and "
        "HWFET with the EPA weights)",
    )
    parser.add_argument(
        "--weights",
        metavar="W,W",
        help="weights of the cycles, comma-separated (default 0.55,0.45 for "
        "UDDS,HWFET, else equal)",
    )
    parser.add_argument(
        "--soc-init",
        type=float,
        default=0.6,
        metavar="X",
        help="initial and final flywheel SOC in [0, 1] (default 0.6)",
    )
    parser.add_argument(
        "--soc-grid",
        type=int,
        default=601,
        metavar="N",
        help="DP SOC nodes of the schedule (default 601)",
    )
    parser.add_argument("--plot", metavar="DIR", help="write the tornado figure to DIR")
    parser.add_argument(
        "--fd", action="store_true", help="also check against central finite differences of the NLP"
    )


def run_sensitivity_command(args) -> int:
    from psfhv_opt.checks import check_strategy_options, output_dir, output_files
    from psfhv_opt.codesign import report
    from psfhv_opt.codesign.config import EPA_COMBINED
    from psfhv_opt.commands.common import inputs_checked, not_ok_exit
    from psfhv_opt.codesign.problem import CycleTerm
    from psfhv_opt.codesign.sensitivity import fd_check_nlp, sensitivities
    from psfhv_opt.cycles import check_cycle_size, load_cycle

    from psfhv_opt.checks import check_soc
    from psfhv_opt.design_file import load_design
    from psfhv_opt.params import default_params

    soc = check_soc(args.soc_init, "--soc-init")
    if args.soc_grid < 2:
        raise ValueError(f"--soc-grid = {args.soc_grid}: must be an integer >= 2")
    names = args.cycle or [name for name, _ in EPA_COMBINED]
    if args.weights:
        try:
            weights = [float(w) for w in args.weights.split(",")]
        except ValueError:
            weights = []
        if len(weights) != len(names) or not all(w > 0 and math.isfinite(w) for w in weights):
            raise ValueError(
                f"--weights {args.weights!r}: need {len(names)} positive numbers, comma-separated"
            )
    elif [n.upper() for n in names] == [n for n, _ in EPA_COMBINED]:
        weights = [w for _, w in EPA_COMBINED]
    else:
        weights = [1.0] * len(names)
    if args.plot:
        output_dir(args.plot, "--plot")
        output_files(args.plot, ["sensitivity_tornado.png"], "--plot")
    params = load_design(args.design) if args.design else default_params()
    cycles = [load_cycle(n) for n in names]
    labels = [c.name for c in cycles]
    repeated = sorted({n for n in labels if labels.count(n) > 1})
    if repeated:
        raise ValueError(
            f"--cycle {repeated[0]!r} is given twice (names are case-insensitive, "
            "aliases count: wltc = WLTC3b)"
        )
    dp_options = {"soc_grid": args.soc_grid, "ratio_grid": 101}
    for cycle in cycles:
        check_cycle_size(cycle)
        check_strategy_options("dp", params, cycle, soc, dp_options)  # grid and memory
    inputs_checked()
    total = sum(weights)
    terms = [CycleTerm(c.name, c, w / total) for c, w in zip(cycles, weights)]
    sens = sensitivities(params, terms, soc, dp_options=dp_options)
    table = sens["table"]
    payload = {
        "status": sens["status"],
        "soc_initial": soc,
        "weights": {t.name: t.weight for t in terms},
        "rows": table.to_dict(orient="records"),
        "wall_s": sens["wall_s"],
    }
    problems = [] if sens["status"] == "ok" else [f"sensitivities {sens['status']}"]
    if args.fd:
        checks = fd_check_nlp(sens, terms, soc)
        payload["finite_differences"] = checks.to_dict(orient="records")
        failed = checks[~checks["passed"]]
        if len(failed):
            problems.append(
                f"{len(failed)} of {len(checks)} derivatives not within 2 % of their central "
                "differences at Ipopt's success status"
            )
    if args.plot:
        path = report.plot_tornado(table, f"{args.plot}/sensitivity_tornado.png")
        print(f"wrote {path}", file=sys.stderr)
    if args.json:
        _print_json(payload)
        return not_ok_exit("sensitivity", problems)
    print(f"fuel sensitivities (SOC {soc} -> {soc}, DP schedule, NLP envelope derivatives)")
    print(
        f"  {'cycle':<10} {'parameter':<24} {'value':>9} {'dF/dtheta g':>12} "
        f"{'L/100km':>10} {'elasticity':>10}"
    )
    for r in table.itertuples():
        grams = "-" if not np.isfinite(r.dfuel_g_per_unit) else f"{r.dfuel_g_per_unit:12.3g}"
        print(
            f"  {r.cycle:<10} {r.parameter:<24} {r.value:9.4g} {grams:>12} "
            f"{r.dfuel_l_per_100km_per_unit:10.4g} {r.elasticity:+10.4f}"
        )
    if args.fd:
        print(
            "  finite differences (central, 1e-3 relative, tight re-solves with the kink "
            "sides held) against the envelope:"
        )
        for r in payload["finite_differences"]:
            print(
                f"    {r['cycle']:<10} {r['parameter']:<24} envelope {r['envelope']:+.5g}, "
                f"FD {r['finite_difference']:+.5g}, relative error {r['relative_error']:.2g} "
                f"{'pass' if r['passed'] else 'FAIL'} (Ipopt {r['ipopt_plus']}, "
                f"{r['ipopt_minus']})"
            )
    return not_ok_exit("sensitivity", problems)
