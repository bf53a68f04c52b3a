"""Array operations that work on numpy arrays and on CasADi symbols alike.

The physics is written once against this small namespace, so that ECMS and DP evaluate it
on numpy grids and the NLP on CasADi expressions.
"""

from __future__ import annotations

import contextlib

import numpy as np

__all__ = ["ops", "is_symbolic", "smooth_abs"]


_PLAIN = (np.ndarray, float, int, np.generic)


def is_symbolic(*values) -> bool:
    """True if any value is a CasADi SX/MX/DM object."""
    for value in values:
        if isinstance(value, _PLAIN):  # the common case, checked first because it is cheap
            continue
        if type(value).__module__.startswith("casadi"):
            return True
    return False


_FILL_ABOVE = 2048  # float32 elements above which a filled array beats a scalar operand


def _scalar_as_array(ufunc):
    """``ufunc(x, y)`` with a Python-scalar operand first broadcast to a large float32
    array's shape.

    numpy (2.x) takes a slow path for maximum/minimum of a float32 array with a scalar
    operand: 2.6x slower than with two arrays at 30 000 elements. Below about 2000
    elements, and for float64 at any size, filling the array costs more than it saves.
    The filled array has the dtype the scalar would be cast to, so the values are the same.
    """
    f32 = np.dtype(np.float32)
    scalar = (int, float)  # np.float64 is a float: it is filled too, as a float32 array

    def apply(x, y):
        # Inline tests: this wrapper runs for every max/min of the model.
        if isinstance(y, scalar):
            if isinstance(x, np.ndarray) and x.size > _FILL_ABOVE and x.dtype == f32:
                y = np.full(x.shape, y, dtype=x.dtype)
        elif isinstance(x, scalar) and isinstance(y, np.ndarray) and y.size > _FILL_ABOVE \
                and y.dtype == f32:
            x = np.full(y.shape, x, dtype=y.dtype)
        return ufunc(x, y)

    return staticmethod(apply)


class _NumpyOps:
    symbolic = False
    abs = staticmethod(np.abs)
    fmax = _scalar_as_array(np.maximum)
    fmin = _scalar_as_array(np.minimum)
    sqrt = staticmethod(np.sqrt)
    log = staticmethod(np.log)

    @staticmethod
    def where(condition, if_true, if_false):
        return np.where(condition, if_true, if_false)


class _CasadiOps:
    symbolic = True

    def __init__(self) -> None:
        import casadi as ca

        self.abs = ca.fabs
        self.fmax = ca.fmax
        self.fmin = ca.fmin
        self.sqrt = ca.sqrt
        self.log = ca.log
        self.where = ca.if_else


_NUMPY = _NumpyOps()
_CASADI: _CasadiOps | None = None


def ops(*values):
    """The operation namespace matching the inputs: CasADi if any input is symbolic."""
    global _CASADI
    if is_symbolic(*values):
        if _CASADI is None:
            _CASADI = _CasadiOps()
        return _CASADI
    return _NUMPY


@contextlib.contextmanager
def smooth_abs(epsilon: float):
    """Within this block, CasADi expressions use |x| ~ sqrt(x^2 + epsilon^2) (numpy is unchanged).

    For an NLP only: the kinks of |x| (e.g. zero flywheel power at N = N_fn) slow Ipopt
    down. ``epsilon`` is in the units of each argument; the error is at most epsilon.
    """
    if not (isinstance(epsilon, (int, float)) and epsilon > 0 and np.isfinite(epsilon)):
        raise ValueError(f"epsilon = {epsilon!r}: must be a finite number > 0")
    casadi_ops = ops(_symbol())
    exact = casadi_ops.abs
    casadi_ops.abs = lambda x: (x * x + epsilon * epsilon) ** 0.5
    try:
        yield
    finally:
        casadi_ops.abs = exact


def _symbol():
    import casadi as ca

    return ca.SX.sym("probe")
