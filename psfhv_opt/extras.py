"""The optional extras (``pip install "psfhv-opt[NAME]"``) and the one error for a missing
one: :class:`MissingExtraError` is an ImportError (what the import raised) and a
ValueError (what the command line and the option probes report as one line of bad
input, exit code 2), and its message names the extra to install."""

from __future__ import annotations

import sys

__all__ = ["MissingExtraError", "require_extra", "EXTRAS"]

#: Extra -> (the module it provides, what needs it).
EXTRAS = {
    "fast": ("jax", 'the compiled path (backend = "jax", tuning = "batched")'),
    "dask": ("distributed", "--backend dask"),
}


class MissingExtraError(ImportError, ValueError):
    """An optional extra is not installed; the message names it and the install command."""


def require_extra(extra: str):
    """The module of ``extra`` (:data:`EXTRAS`), imported; MissingExtraError naming the
    extra when it is not installed."""
    module, purpose = EXTRAS[extra]
    try:
        __import__(module)  # the import statement's machinery (what a test may replace)
    except ImportError:
        raise MissingExtraError(
            f"{purpose} needs the {extra!r} extra, which is not "
            f'installed: pip install "psfhv-opt[{extra}]"'
        ) from None
    return sys.modules[module]
