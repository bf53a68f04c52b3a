"""The recording namespace of the NLP: the model's branches (|x|, fmax, fmin) with a side
selected by a sign symbol.

The physics marks its branches (``abs``, ``fmax``, ``fmin``; the exact clamps of map
inputs are ``clip`` and stay exact, see :mod:`psfhv_opt.backend`). Evaluated with
:class:`BranchRecorder`, every branch whose argument depends on a decision becomes a
smooth formula selected by a sign symbol; :mod:`~.branches` reads the signs from the exact
model and keeps each step on its side by a row. See ``docs/nlp.md``.
"""

from __future__ import annotations

import casadi as ca

from psfhv_opt.backend import CasadiNamespace

__all__ = ["BranchRecorder"]


class BranchRecorder(CasadiNamespace):
    """A CasADi namespace that fixes the side of every branch of the model.

    ``|x|`` becomes ``s * x`` for a fresh sign symbol s in {-1, +1}, ``fmax(a, b)`` /
    ``fmin(a, b)`` become ``(a + b +- s (a - b)) / 2`` and ``select(x, a, b)`` becomes
    ``((1 + s) a + (1 - s) b) / 2``, wherever the argument depends on a decision
    variable. Each recorded argument x (or a - b) is kept, in the order the model
    evaluates them, so that the NLP can add the row ``s * x >= 0`` that keeps it in the
    smooth region the sign selects. One recorder serves one model evaluation.
    """

    def __init__(self, decision):
        super().__init__()
        self.decision = decision
        self.arguments: list = []
        self.signs: list = []

    def _depends(self, value) -> bool:
        return isinstance(value, ca.SX) and ca.depends_on(value, self.decision)

    def _signed(self, value):
        sign = ca.SX.sym(f"sign_{len(self.signs)}")
        self.arguments.append(value)
        self.signs.append(sign)
        return sign * value

    def abs(self, x):
        return self._signed(x) if self._depends(x) else super().abs(x)

    def fmax(self, a, b):
        if self._depends(ca.SX(a) - ca.SX(b)):
            return 0.5 * (a + b + self._signed(a - b))
        return super().fmax(a, b)

    def select(self, x, positive, other):
        if self._depends(x):
            # s = +1: the positive branch, s = -1: the other; the row s * x >= 0 holds it
            sign = ca.SX.sym(f"sign_{len(self.signs)}")
            self.arguments.append(x)
            self.signs.append(sign)
            return 0.5 * (1.0 + sign) * positive + 0.5 * (1.0 - sign) * other
        return super().select(x, positive, other)

    def fmin(self, a, b):
        if self._depends(ca.SX(a) - ca.SX(b)):
            return 0.5 * (a + b - self._signed(a - b))
        return super().fmin(a, b)
