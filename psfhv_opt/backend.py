"""Array namespaces: the operations the physics is written against, passed in explicitly.

Every physics function of :mod:`psfhv_opt.kinematics`, :mod:`psfhv_opt.components` and
:mod:`psfhv_opt.powertrain` takes the namespace as the keyword ``xp`` (default
:data:`NUMPY`) and passes it down; nothing is inferred from the argument types and no
namespace is patched. Three namespaces exist:

* :data:`NUMPY` - numpy arrays (ECMS, DP, :func:`~psfhv_opt.simulation.simulate`). It is
  eager, so the physics may take numpy-only fast paths (``xp.is_numpy``).
* :class:`CasadiNamespace` - CasADi SX/MX expressions (the NLP, the launch OCP, symbolic
  design parameters), optionally with a smoothed |x|. A caller may subclass it to
  record or rewrite the model's branches (the NLP does, see ``strategies/nlp/branches.py``).
* :class:`JaxNamespace` - ``jax.numpy`` arrays, traced under ``jax.jit``/``vmap``/``scan``
  (the compiled DP of :mod:`psfhv_opt.compiled`; the optional extra ``fast``).

The operations say what a non-smooth call *is*, so that a solver never has to guess:

* ``abs``, ``fmax``, ``fmin`` are **branches of the model** (the sign of a loss, the
  braking split). A gradient-based solver may fix their side per step.
* ``clip(x, lo, hi)`` is an **exact clamp**: it keeps a map input inside the map's domain
  (engine speed to [idle, max], N to the CVT range, SOC >= 0 under a square root), or is
  the positive part inside a C1 map (WOT curve, enrichment). Bounds and path constraints
  keep a solution inside it, so it is never rewritten; ``lo`` or ``hi`` may be None.
* ``select(x, a, b)`` is a branch of the model too: ``a`` where x > 0, else ``b`` (the
  braking split's "can the engine absorb at all"); it equals ``where(x > 0, a, b)``.
* ``where(condition, a, b)`` selects; ``logical_and`` and ``logical_or`` combine
  feasibility flags.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "NUMPY",
    "NumpyNamespace",
    "CasadiNamespace",
    "casadi_namespace",
    "JaxNamespace",
    "jax_namespace",
]

_FILL_ABOVE = 2048  # float32 elements above which a filled array beats a scalar operand
_CLIP_ABOVE = 2048  # elements above which np.clip (scalar bounds) beats maximum + minimum


def _scalar_as_array(ufunc):
    """``ufunc(x, y)`` with a Python-scalar operand first broadcast to a large float32
    array's shape.

    numpy (2.x) takes a slow path for maximum/minimum of a float32 array with a scalar
    operand (measured: docs/benchmarks.md, "Speed knobs"). The filled array has the dtype
    the scalar would be cast to, so the values are the same.
    """
    f32 = np.dtype(np.float32)
    scalar = (int, float)  # np.float64 is a float: it is filled too, as a float32 array

    def apply(x, y):
        # Inline tests: this wrapper runs for every max/min of the model.
        if isinstance(y, scalar):
            if isinstance(x, np.ndarray) and x.size > _FILL_ABOVE and x.dtype == f32:
                y = np.full(x.shape, y, dtype=x.dtype)
        elif (
            isinstance(x, scalar)
            and isinstance(y, np.ndarray)
            and y.size > _FILL_ABOVE
            and y.dtype == f32
        ):
            x = np.full(y.shape, x, dtype=y.dtype)
        return ufunc(x, y)

    return apply


_maximum = _scalar_as_array(np.maximum)
_minimum = _scalar_as_array(np.minimum)


class NumpyNamespace:
    """numpy: eager arrays; the namespace of ECMS, DP and the replay. Holds no state."""

    __slots__ = ()
    name = "numpy"
    symbolic = False  # values are numbers: Python may branch on them
    is_numpy = True  # numpy-only fast paths (in-place masks, early exits) are allowed

    abs = staticmethod(np.abs)
    fmax = staticmethod(_maximum)
    fmin = staticmethod(_minimum)
    sqrt = staticmethod(np.sqrt)
    log = staticmethod(np.log)
    logical_and = staticmethod(np.logical_and)
    logical_or = staticmethod(np.logical_or)

    @staticmethod
    def where(condition, if_true, if_false):
        return np.where(condition, if_true, if_false)

    # array operations of the algorithm kernels (numpy and JAX only)
    asarray = staticmethod(np.asarray)
    zeros_like = staticmethod(np.zeros_like)
    concatenate = staticmethod(np.concatenate)
    broadcast_to = staticmethod(np.broadcast_to)
    take_along_axis = staticmethod(np.take_along_axis)
    minimum = staticmethod(np.minimum)

    @staticmethod
    def take(values, index):
        """``values[index]`` with the index clipped into range."""
        return np.take(values, index, mode="clip")

    @staticmethod
    def fori(count: int, body, state):
        """``state = body(i, state)`` for i in range(count) (a loop; JAX traces one body)."""
        for i in range(count):
            state = body(i, state)
        return state

    @staticmethod
    def min(x, axis=-1):
        return np.min(x, axis=axis)

    @staticmethod
    def argmin(x, axis=-1):
        """The first index of the least value along ``axis``."""
        return np.argmin(x, axis=axis)

    @staticmethod
    def select(x, positive, other):
        """The branch ``positive`` where x > 0, else ``other``."""
        return np.where(x > 0, positive, other)

    @staticmethod
    def clip(x, lo=None, hi=None):
        """Exact clamp of x to [lo, hi] (the same values as fmin(fmax(x, lo), hi))."""
        if lo is None:
            return _minimum(x, hi)
        if hi is None:
            return _maximum(x, lo)
        if (
            isinstance(x, np.ndarray)
            and x.size > _CLIP_ABOVE
            and isinstance(lo, float)
            and isinstance(hi, float)
        ):
            # one pass; small arrays and array bounds are faster as maximum + minimum
            # (docs/benchmarks.md, "Speed knobs")
            return np.clip(x, lo, hi)
        return _minimum(_maximum(x, lo), hi)

    def __repr__(self) -> str:
        return "NUMPY"


#: The numpy namespace, the default of every physics function.
NUMPY = NumpyNamespace()


class CasadiNamespace:
    """CasADi SX/MX expressions. ``abs_epsilon`` (optional, > 0) smooths the model's |x|
    to sqrt(x^2 + epsilon^2), in the units of each argument (error at most epsilon); for an
    NLP whose solver stalls on the kinks. ``fmax``/``fmin``/``clip`` stay exact.

    Subclasses may override ``abs``, ``fmax``, ``fmin`` and ``select`` (the model's
    branches); the instance is not changed after construction.
    """

    name = "casadi"
    symbolic = True  # values are expressions: Python must not branch on them
    is_numpy = False

    def __init__(self, abs_epsilon: float | None = None) -> None:
        if abs_epsilon is not None and not (
            isinstance(abs_epsilon, (int, float))
            and not isinstance(abs_epsilon, bool)
            and math.isfinite(abs_epsilon)
            and abs_epsilon > 0
        ):
            raise ValueError(f"abs_epsilon = {abs_epsilon!r}: must be None or a finite number > 0")
        import casadi as ca

        self._ca = ca
        self.abs_epsilon = None if abs_epsilon is None else float(abs_epsilon)

    def abs(self, x):
        if self.abs_epsilon is None:
            return self._ca.fabs(x)
        return (x * x + self.abs_epsilon * self.abs_epsilon) ** 0.5

    def fmax(self, a, b):
        return self._ca.fmax(a, b)

    def fmin(self, a, b):
        return self._ca.fmin(a, b)

    def clip(self, x, lo=None, hi=None):
        """Exact clamp of x to [lo, hi]; never a branch to rewrite."""
        ca = self._ca
        if lo is not None:
            x = ca.fmax(x, lo)
        if hi is not None:
            x = ca.fmin(x, hi)
        return x

    def sqrt(self, x):
        return self._ca.sqrt(x)

    def log(self, x):
        return self._ca.log(x)

    def where(self, condition, if_true, if_false):
        return self._ca.if_else(condition, if_true, if_false)

    def select(self, x, positive, other):
        """The branch ``positive`` where x > 0, else ``other`` (exact here)."""
        return self._ca.if_else(x > 0, positive, other)

    def logical_and(self, a, b):
        return self._ca.logic_and(a, b)

    def logical_or(self, a, b):
        return self._ca.logic_or(a, b)

    def __repr__(self) -> str:
        smooth = "" if self.abs_epsilon is None else f"abs_epsilon={self.abs_epsilon!r}"
        return f"{type(self).__name__}({smooth})"


def casadi_namespace(abs_epsilon: float | None = None) -> CasadiNamespace:
    """A CasADi namespace: exact |x|, or |x| ~ sqrt(x^2 + abs_epsilon^2) (see
    :class:`CasadiNamespace`)."""
    return CasadiNamespace(abs_epsilon)


class JaxNamespace:
    """``jax.numpy``: arrays that ``jax.jit`` traces, so values are not known while the
    model is built (``symbolic``: no Python branching on them), and the numpy-only fast
    paths are off. The same operations as numpy, elementwise; holds no state.

    Needs the optional extra ``fast`` (``pip install ".[fast]"``); importing this module
    does not import jax.
    """

    name = "jax"
    symbolic = True  # traced values: Python must not branch on them
    is_numpy = False

    def __init__(self) -> None:
        from psfhv_opt.extras import require_extra

        require_extra("fast")  # MissingExtraError (an ImportError) naming the extra
        import jax.numpy as jnp

        self._jnp = jnp

    def abs(self, x):
        return self._jnp.abs(x)

    def fmax(self, a, b):
        return self._jnp.maximum(a, b)

    def fmin(self, a, b):
        return self._jnp.minimum(a, b)

    def clip(self, x, lo=None, hi=None):
        """Exact clamp of x to [lo, hi] (the same values as fmin(fmax(x, lo), hi))."""
        jnp = self._jnp
        if lo is not None:
            x = jnp.maximum(x, lo)
        if hi is not None:
            x = jnp.minimum(x, hi)
        return x

    def sqrt(self, x):
        return self._jnp.sqrt(x)

    def log(self, x):
        return self._jnp.log(x)

    def where(self, condition, if_true, if_false):
        return self._jnp.where(condition, if_true, if_false)

    def select(self, x, positive, other):
        """The branch ``positive`` where x > 0, else ``other``."""
        return self._jnp.where(x > 0, positive, other)

    def logical_and(self, a, b):
        return self._jnp.logical_and(a, b)

    def logical_or(self, a, b):
        return self._jnp.logical_or(a, b)

    # array operations of the algorithm kernels (as NumpyNamespace's)
    def asarray(self, x, dtype=None):
        return self._jnp.asarray(x, dtype=dtype)

    def zeros_like(self, x):
        return self._jnp.zeros_like(x)

    def concatenate(self, arrays, axis=0):
        return self._jnp.concatenate(arrays, axis=axis)

    def broadcast_to(self, x, shape):
        return self._jnp.broadcast_to(x, shape)

    def take_along_axis(self, values, index, axis):
        return self._jnp.take_along_axis(values, index, axis=axis)

    def minimum(self, a, b):
        return self._jnp.minimum(a, b)

    def take(self, values, index):
        """``values[index]`` with the index clipped into range."""
        return self._jnp.take(values, index, mode="clip")

    def fori(self, count: int, body, state):
        """``state = body(i, state)`` for i in range(count): ``jax.lax.fori_loop``, one
        traced body however many iterations (the state's arrays keep their shapes)."""
        import jax

        return jax.lax.fori_loop(0, count, body, state)

    def min(self, x, axis=-1):
        return self._jnp.min(x, axis=axis)

    def argmin(self, x, axis=-1):
        """The first index of the least value along ``axis``: two reductions (the least
        value, then the least index holding it), which XLA vectorises where its argmin
        would loop."""
        jnp = self._jnp
        least = jnp.min(x, axis=axis, keepdims=True)
        iota = jnp.arange(x.shape[axis]).reshape((-1,) + (1,) * (x.ndim - 1 - axis % x.ndim))
        return jnp.min(jnp.where(x == least, iota, x.shape[axis]), axis=axis)

    def __repr__(self) -> str:
        return "JaxNamespace()"


def jax_namespace() -> JaxNamespace:
    """The ``jax.numpy`` namespace (:class:`JaxNamespace`); raises ImportError naming the
    extra when jax is not installed."""
    return JaxNamespace()
