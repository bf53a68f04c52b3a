"""Compiled paths generated from the one physics source (the optional extra ``fast``).

:mod:`psfhv_opt.compiled.model` traces :mod:`psfhv_opt.powertrain` with the JAX namespace;
:mod:`psfhv_opt.compiled.dp` compiles the DP recursion on it. Nothing here writes physics:
the numpy path stays the readable reference, and the tests tie the two together.

Importing this package does not import jax; its modules do (``pip install ".[fast]"``).
"""

from __future__ import annotations

import importlib.util

from psfhv_opt.extras import require_extra

__all__ = ["available", "require_jax"]


def available() -> bool:
    """Whether jax is installed (the compiled path can run)."""
    return importlib.util.find_spec("jax") is not None


def require_jax():
    """``(jax, jax.numpy)``, or :class:`~psfhv_opt.extras.MissingExtraError` (an
    ImportError) naming the extra ``fast`` when jax is missing."""
    require_extra("fast")
    import jax
    import jax.numpy as jnp

    return jax, jnp
