"""The model's branches (|x|, fmax, fmin) with a fixed side per step: the sign pattern
read from the exact model, the rows that hold it, and where the kink parameters sit in an
NLP's parameter vector.

The step functions are built with :class:`~.recorder.BranchRecorder`, which selects each
branch's side by a sign symbol; the NLP keeps each step on its side by a row
``sign * argument >= 0``. The transcription supplies the mapped numeric functions
(``kinks_numeric``) that :func:`kink_arguments` evaluates; :class:`KinkLayout` packs the
signs and row scales into the NLP's parameters (and unpacks them as symbols). See
``docs/nlp.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from psfhv_opt.strategies.nlp.modes import MODE_SPECS, MODES

__all__ = [
    "Kinks",
    "KinkLayout",
    "kink_arguments",
    "kink_pattern",
    "kink_rows_needed",
    "kinks_to_flip",
    "KINK_SCALE_FLOOR",
    "KINK_ZERO",
    "KINK_PUSH",
    "KINK_ACTIVE",
]

KINK_SCALE_FLOOR = 1e-3  # smallest typical |argument| a kink row is scaled by
KINK_ZERO = 1e-8  # scaled |argument| below which a kink is taken as sitting on its corner
KINK_PUSH = 1e-6  # |multiplier| of an active kink row above which its sign is flipped
KINK_ACTIVE = 1e-6  # scaled kink row value at or below which the row counts as active


@dataclass
class Kinks:
    """The sign pattern of one mode's kinks at one point: signs, row scales, imposed rows."""

    signs: np.ndarray  # (n_kinks, steps of the mode) in {-1, +1}
    scale: np.ndarray  # (n_kinks,) one row scale per kink [1/unit of its argument]
    active: np.ndarray  # (n_kinks, steps of the mode) bool: the row s * x >= 0 is imposed

    def parameters(self) -> np.ndarray:
        """The NLP parameters of this pattern, as :class:`KinkLayout` places them."""
        return np.concatenate([self.signs.ravel(order="F"), self.scale])


def kink_arguments(
    tr, mode: str, x: np.ndarray, p_base: np.ndarray, signs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A mode's kink arguments (n_kinks, m) at x and their gradients (n_kinks, 3, m) in
    (w = sqrt(SOC), N, regen), with the given signs for the nested kinks.

    ``tr`` is a transcription (slices, n_steps, index, n_kinks, kinks_numeric, design);
    ``p_base`` holds the cycle's w_c3 [rad/s] and T_c3 [N m] rows first.
    """
    s, n, idx = tr.slices, tr.n_steps, tr.index[mode]
    k, m = tr.n_kinks[mode], idx.size
    row = lambda values: np.asarray(values, dtype=float)[idx].reshape(1, m)  # noqa: E731
    # the SOC the mode's step functions read: at the start of each step, or at its end
    speed = x[s["speed"]]  # the state, w = sqrt(SOC), where the mode's steps read it
    speed = speed[1 : n + 1] if MODE_SPECS[mode].soc_at_end else speed[:n]
    arguments, gradients = tr.kinks_numeric[mode](
        row(speed),
        row(x[s["ratio"]]),
        row(x[s["regen"]]),
        row(p_base[:n]),
        row(p_base[n : 2 * n]),
        tr.design_values,
        signs,
    )
    return (
        np.asarray(arguments, dtype=float).reshape(k, m),
        np.asarray(gradients, dtype=float).reshape(k, 3, m),
    )


def kink_pattern(
    tr,
    mode: str,
    x: np.ndarray,
    p_base: np.ndarray,
    lbx: np.ndarray,
    ubx: np.ndarray,
    keep: Kinks | None = None,
    flip: np.ndarray | None = None,
) -> Kinks:
    """The exact model's sign of every kink of a mode at x, kink by kink (later kinks nest
    earlier ones).

    Where an argument is zero at x, its sign is a choice of side: ``keep``'s sign (inverted
    where ``flip`` says the NLP pushed against that row), or on a first reading the side
    towards the middle of the variable bounds (regen = 0 -> the regenerating side).
    """
    s, idx = tr.slices, tr.index[mode]
    k, m = tr.n_kinks[mode], idx.size
    signs = np.ones((k, m)) if keep is None else keep.signs.copy()
    middle = lambda name: (0.5 * (lbx[s[name]] + ubx[s[name]]) - x[s[name]])[idx]  # noqa: E731
    inward = np.vstack([np.sqrt(0.5) - x[s["speed"]][idx], middle("ratio"), middle("regen")])
    scale = np.ones(k) if keep is None else keep.scale
    for i in range(k):
        arguments, gradients = kink_arguments(tr, mode, x, p_base, signs)
        if keep is None:
            scale[i] = 1.0 / max(float(np.median(np.abs(arguments[i]))), KINK_SCALE_FLOOR)
        at_kink = np.abs(arguments[i]) * scale[i] <= KINK_ZERO
        if keep is None:
            toward = np.einsum("jk,jk->k", gradients[i], inward)
            held = np.where(toward < 0.0, -1.0, 1.0)
        else:
            held = signs[i] if flip is None else np.where(flip[i], -signs[i], signs[i])
        signs[i] = np.where(at_kink, held, np.where(arguments[i] >= 0.0, 1.0, -1.0))
    return Kinks(signs, scale, kink_rows_needed(tr, mode, x, p_base, signs, scale, lbx, ubx))


def kink_rows_needed(tr, mode: str, x, p_base, signs, scale, lbx, ubx) -> np.ndarray:
    """(n_kinks, m) bool: where the row sign * argument >= 0 says something new.

    Rows are left out (the sign still selects the formula) where they would duplicate a
    constraint the NLP has anyway, because a duplicate that is active breaks Ipopt's
    constraint qualification (LICQ):

    * arguments without gradient: identically zero there (braking at the fuel cut,
      T_e = T_motoring whatever N is) or fixed by the demand (|tau| when driving);
    * arguments of a single variable whose row holds at both of that variable's bounds
      (e.g. |regen * tau_demand| with regen in [0, 1], or |f2(N)| with N > N_en).
    """
    s = tr.slices
    _, gradients = kink_arguments(tr, mode, x, p_base, signs)
    magnitude = np.abs(gradients) * scale[:, None, None]
    needed = np.linalg.norm(magnitude, axis=1) > KINK_ZERO
    single = (magnitude > KINK_ZERO).sum(axis=1) == 1
    for j, name in enumerate(("speed", "ratio", "regen")):
        depends = single & (magnitude[:, j, :] > KINK_ZERO)
        if not depends.any():
            continue
        holds = np.ones_like(depends)
        for bound in (lbx, ubx):
            corner = x.copy()
            corner[s[name]] = bound[s[name]]
            at_bound, _ = kink_arguments(tr, mode, corner, p_base, signs)
            holds &= signs * at_bound * scale[:, None] >= -KINK_ZERO
        needed &= ~(depends & holds)
    return needed


def kinks_to_flip(kinks: Kinks, g_branch: np.ndarray, lam_branch: np.ndarray) -> np.ndarray:
    """(n_kinks, m) bool: imposed kink rows that are active at a solution (``g_branch``,
    the scaled row values) with a multiplier ``lam_branch`` pushing across: crossing them
    lowers the objective."""
    return kinks.active & (np.abs(g_branch) <= KINK_ACTIVE) & (lam_branch < -KINK_PUSH)


@dataclass(frozen=True)
class KinkLayout:
    """Where the kink parameters of one cycle sit in an NLP's parameter vector.

    Per mode with steps and kinks, in :data:`~.modes.MODES` order: the signs (kinks x the
    mode's steps, column k: its k-th step, stored column-major), then one row scale per
    kink [1/unit of its argument]; the whole block starts at ``offset``.
    :meth:`symbols` unpacks the symbols, :meth:`Kinks.parameters` packs the numbers of one
    mode into its :meth:`slice`.
    """

    n_kinks: dict  # mode -> kinks per step
    n_steps: dict  # mode -> steps of that mode
    offset: int = 0

    @property
    def modes(self) -> tuple:
        """The modes that have kink parameters (steps and kinks)."""
        return tuple(m for m in MODES if self.n_kinks.get(m, 0) and self.n_steps.get(m, 0))

    def slice(self, mode: str) -> slice:
        """The entries of ``mode``'s signs and scales in p."""
        start = self.offset
        for m in self.modes:
            size = self.n_kinks[m] * (self.n_steps[m] + 1)
            if m == mode:
                return slice(start, start + size)
            start += size
        raise KeyError(f"mode {mode!r} has no kink parameters")

    @property
    def size(self) -> int:
        return sum(self.n_kinks[m] * (self.n_steps[m] + 1) for m in self.modes)

    def shape(self, mode: str) -> tuple:
        """(kinks, steps) of a mode: the shape of its signs and of its branch rows."""
        return self.n_kinks.get(mode, 0), self.n_steps.get(mode, 0)

    def symbols(self, p) -> tuple[dict, dict]:
        """The signs (kinks x steps) and the row scales (kinks x 1) of every mode as slices
        of the symbolic parameter vector ``p`` (empty matrices for modes without them)."""
        signs, scales = {}, {}
        for m in MODES:
            k, count = self.shape(m)
            if m not in self.modes:
                signs[m], scales[m] = type(p)(k, count), type(p)(k, 1)
                continue
            block = self.slice(m)
            signs[m] = ca.reshape(p[block.start : block.start + k * count], k, count)
            scales[m] = p[block.start + k * count : block.stop]
        return signs, scales
