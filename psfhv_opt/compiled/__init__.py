"""Compiled paths generated from the one physics source (the optional extra ``fast``).

:mod:`psfhv_opt.compiled.model` traces :mod:`psfhv_opt.powertrain` with the JAX namespace;
:mod:`psfhv_opt.compiled.dp` compiles the DP recursion on it. Nothing here writes physics:
the numpy path stays the readable reference, and the tests tie the two together.

Importing this package does not import jax; its modules do (``pip install ".[fast]"``).
"""

from __future__ import annotations

import importlib.util
import os

from psfhv_opt.extras import require_extra

__all__ = ["available", "require_jax", "enable_cache", "cache_dir", "CACHE_ENV", "run_program"]

#: Environment variable naming the directory of the persistent compilation cache ("off":
#: none). Default: ``psfhv-opt/jax`` under the user's cache directory (``XDG_CACHE_HOME``,
#: else ``~/.cache``).
CACHE_ENV = "PSFHV_OPT_JAX_CACHE"
_CACHE_STATE: dict = {}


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


def cache_dir() -> str | None:
    """The directory of the persistent compilation cache (:data:`CACHE_ENV`), or None
    where it is off."""
    chosen = os.environ.get(CACHE_ENV)
    if chosen is not None:
        return None if chosen.strip().lower() in ("", "off", "0", "none") else chosen
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "psfhv-opt", "jax")


def enable_cache() -> str | None:
    """Turn on JAX's persistent compilation cache in :func:`cache_dir` (once per process;
    None: off or unwritable), so that a new process loads the compiled programs of earlier
    ones instead of compiling them again (it still traces and lowers them: about a second
    for the DP scan). A cache directory the user set (``JAX_COMPILATION_CACHE_DIR``) wins."""
    if "dir" in _CACHE_STATE:
        return _CACHE_STATE["dir"]
    jax, _ = require_jax()
    directory = os.environ.get("JAX_COMPILATION_CACHE_DIR") or cache_dir()
    if directory is not None:
        try:
            os.makedirs(directory, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", directory)
            # every program: the DP scan's compile is seconds, its tracing well under one
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        except (OSError, AttributeError):  # an unwritable cache costs a compilation
            directory = None
    _CACHE_STATE["dir"] = directory
    return directory


def run_program(name: str, jitted, static, *args):
    """``jitted(static, *args)`` with the persistent compilation cache on
    (:func:`enable_cache`): a program compiled by an earlier process with the same
    ``static`` part and argument shapes is loaded from disk. ``name`` labels the program
    in errors. Call it inside ``jax.enable_x64(True)`` when the program was traced so."""
    enable_cache()
    return jitted(static, *args)
