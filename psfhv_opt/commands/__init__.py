"""The subcommands of ``psfhv-opt``, one module each; :mod:`psfhv_opt.cli` registers them.

Each module defines ``add(sub)``, which declares the subcommand and its arguments on the
main parser's subparsers, and ``run(args)``, which runs it and returns the exit code. Bad
input raises a one-line ``ValueError`` (or ``OSError``) that the CLI prints as
``psfhv-opt NAME: error: ...`` with exit code 2. The shared arguments, the JSON output
and the progress switch are in :mod:`psfhv_opt.commands.common`.
"""
