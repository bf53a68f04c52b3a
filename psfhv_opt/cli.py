"""The ``psfhv-opt`` command line: the parser, the entry point and the subcommand registry.

Each subcommand lives in a module of :mod:`psfhv_opt.commands` (or of the package it
belongs to) with an ``add(sub)`` that declares its arguments and a ``run(args)`` that runs
it and returns the exit code; :data:`COMMANDS` registers them.

The exit codes are one contract for every command (README, "Errors and exit codes"): 0
every result ok, 1 it ran but a result is not ok, 2 bad input (one line on stderr, checked
before any long work starts; a parse error of the arguments too), 130 interrupted. A
missing optional extra is bad input: its line names the extra. Warnings are one line each;
those raised while the input is checked are printed only if the input passes
(:func:`psfhv_opt.commands.common.inputs_checked`), so that bad input stays one line.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from psfhv_opt.commands import (
    benchmark,
    compare,
    compare_vehicles,
    cycles,
    info,
    performance,
    run,
    sweep,
    sweep_report,
)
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


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (with a pointer to
    ``--help``) and exit code 2, like every other bad input."""

    def error(self, message: str):
        text = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {text} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``psfhv-opt`` parser with every subcommand of :data:`COMMANDS`."""
    from psfhv_opt import __version__
    from psfhv_opt.commands.common import EXIT_CODES

    parser = OneLineParser(
        prog="psfhv-opt",
        description="Power-split flywheel hybrid (Song, Kum, Kim 2018): model, ECMS, DP, NLP "
        "and design sweeps.",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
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

    from psfhv_opt.commands.common import held_warnings

    matplotlib.use("Agg")  # the CLI only writes files; never open a window
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) and parse errors (2, one line)
        return exc.code if isinstance(exc.code, int) else 2
    command = f"psfhv-opt {args.command}"

    with warnings.catch_warnings(), held_warnings(command) as held:
        try:
            code = COMMANDS[args.command][1](args)
        except (ValueError, OSError) as exc:
            held.drop()  # bad input: its one line says it all
            print(f"{command}: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        except MemoryError:
            held.drop()
            print(
                f"{command}: error: out of memory: lower the grids (--soc-grid, "
                "--ratio-grid) or cut the cycle",
                file=sys.stderr,
            )
            return 2
        except KeyboardInterrupt:
            held.flush()
            print(f"{command}: interrupted", file=sys.stderr)
            return 130
        held.flush()
        return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
