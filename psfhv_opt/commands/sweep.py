"""``psfhv-opt sweep``: a design-space sweep from a study config (resumable)."""

from __future__ import annotations

import dataclasses

from psfhv_opt.commands.common import add_parser, inputs_checked, not_ok_exit, progress_enabled

__all__ = ["add", "run"]


def add(sub) -> None:
    parser = add_parser(
        sub,
        "sweep",
        "run a design-space sweep from a study config (resumable)",
        "Run every (design, cycle, strategy) unit of a study config into a parquet store, "
        "one row per unit. The whole config is validated first (exit 2 before any unit "
        "runs); finished rows are skipped on a re-run; one sweep per directory at a time "
        "(a second one exits 2 and names the holder). See docs/sweeps.md.",
        [
            "psfhv-opt sweep --config studies/sweep_quick.toml --out results/sweep_quick --jobs 2",
            "psfhv-opt sweep --config study.toml --out DIR --retry-failed",
            "psfhv-opt sweep --config study.toml --out DIR --backend dask "
            "--scheduler tcp://host:8786 --timeout 600",
        ],
        not_ok="a unit of the study ended not ok (error, failed, infeasible run), now or in "
        "an earlier run; designs screened out (infeasible_design) do not count",
    )
    parser.add_argument("--config", required=True, metavar="FILE", help="study config (TOML)")
    parser.add_argument("--out", required=True, metavar="DIR", help="results store directory")
    parser.add_argument(
        "--design",
        metavar="FILE",
        help="TOML design file to use as the base design (replaces the study's base_design)",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help="parallel worker processes for --backend loky (default 1)",
    )
    parser.add_argument(
        "--backend",
        default="loky",
        choices=("loky", "dask"),
        help="joblib backend (default loky; dask needs --scheduler)",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDR",
        help="dask.distributed scheduler address, e.g. tcp://host:8786",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        metavar="S",
        help="dask: give up with an error when no worker connects, or no unit "
        "finishes, for S seconds (default 600)",
    )
    parser.add_argument(
        "--retry-failed",
        action="store_true",
        help="run again the stored units whose status is not ok (errors, "
        "failed or infeasible runs); screened-out designs stay",
    )
    parser.add_argument(
        "--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress bar"
    )


def run(args) -> int:
    from psfhv_opt.checks import output_dir
    from psfhv_opt.design_file import load_design
    from psfhv_opt.sweep import load_study, run_sweep

    if args.backend == "dask" and args.jobs != 1:
        raise ValueError(
            f"--jobs {args.jobs} applies to --backend loky; with dask the "
            "cluster's workers set the parallelism"
        )
    if args.timeout is not None and args.backend != "dask":
        raise ValueError(f"--timeout applies to --backend dask, not {args.backend}")
    study = load_study(args.config)
    if args.design:
        study = dataclasses.replace(study, base=load_design(args.design))
    output_dir(args.out, "--out", create=False)  # run_sweep creates it once the study passes
    summary = run_sweep(
        study,
        args.out,
        jobs=args.jobs,
        backend=args.backend,
        scheduler=args.scheduler,
        progress=progress_enabled(args),
        retry_failed=args.retry_failed,
        on_checked=inputs_checked,
        **({} if args.timeout is None else {"timeout_s": args.timeout}),
    )
    print(f"sweep {study.name}: {summary.line()}")
    return not_ok_exit(
        "sweep",
        [
            f"{summary.not_ok} of {summary.total} units ended not ok "
            "(status error, failed or infeasible; see psfhv-opt "
            "sweep-report)"
        ]
        if summary.not_ok
        else [],
    )
