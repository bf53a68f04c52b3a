"""Compiled paths generated from the one physics source (the optional extra ``fast``).

:mod:`psfhv_opt.compiled.model` traces :mod:`psfhv_opt.powertrain` with the JAX namespace;
:mod:`psfhv_opt.compiled.dp` compiles the DP recursion on it. Nothing here writes physics:
the numpy path stays the readable reference, and the tests tie the two together.

Importing this package does not import jax; its modules do (``pip install ".[fast]"``).
"""

from __future__ import annotations

import importlib.util

__all__ = ["available", "require_jax"]

_INSTALL_HINT = 'the compiled path needs jax: pip install "psfhv-opt[fast]" (or ".[fast]")'


def available() -> bool:
    """Whether jax is installed (the compiled path can run)."""
    return importlib.util.find_spec("jax") is not None


def require_jax():
    """``(jax, jax.numpy)``, or ImportError with the install command when jax is missing."""
    try:
        import jax
        import jax.numpy as jnp
    except ModuleNotFoundError as error:
        raise ImportError(_INSTALL_HINT) from error
    return jax, jnp
