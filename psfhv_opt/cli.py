"""The ``psfhv-opt`` command line: the parser, the entry point and the subcommand registry.

Each subcommand lives in a module of :mod:`psfhv_opt.commands` (or of the package it
belongs to) with an ``add(sub)`` that declares its arguments and a ``run(args)`` that runs
it and returns the exit code; :data:`COMMANDS` registers them. Bad input is one line on
stderr and exit code 2; inputs and output paths are checked before any long work starts.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from psfhv_opt.commands import (benchmark, compare, compare_vehicles, cycles, info, performance,
                                run, sweep, sweep_report)
from psfhv_opt.codesign.cli import commands as codesign_commands

__all__ = ["main", "build_parser", "COMMANDS"]

#: Every subcommand: its name and its ``(add(sub), run(args) -> exit code)`` pair, in the
#: order ``psfhv-opt --help`` lists them. A package with subcommands of its own adds its
#: pairs here (one entry, or ``**commands()`` of its own cli module).
COMMANDS = {
    "info": (info.add, info.run),
    "run": (run.add, run.run),
    "compare": (compare.add, compare.run),
    "performance": (performance.add, performance.run),
    "sweep": (sweep.add, sweep.run),
    "sweep-report": (sweep_report.add, sweep_report.run),
    "compare-vehicles": (compare_vehicles.add, compare_vehicles.run),
    "benchmark": (benchmark.add, benchmark.run),
    "cycles": (cycles.add, cycles.run),
    **codesign_commands(),  # psfhv_opt/codesign/cli.py: codesign, sensitivity
}


def build_parser() -> argparse.ArgumentParser:
    """The ``psfhv-opt`` parser with every subcommand of :data:`COMMANDS`."""
    from psfhv_opt import __version__

    parser = argparse.ArgumentParser(
        prog="psfhv-opt",
        description="Power-split flywheel hybrid (Song, Kum, Kim 2018): model, ECMS, DP, NLP "
                    "and design sweeps.")
    parser.add_argument("--version", action="version", version=f"psfhv-opt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add, _ in COMMANDS.values():
        add(sub)
    return parser


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ""
        return f"{exc.strerror}: {where!s}" if where else exc.strerror
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Run ``psfhv-opt`` with ``argv`` (default: the process's); returns the exit code."""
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
            return COMMANDS[args.command][1](args)
        except (ValueError, OSError) as exc:
            print(f"{command}: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{command}: interrupted", file=sys.stderr)
            return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
