"""The solver of the NLPs on a fixed schedule: one Ipopt solve, and the branch-fixing loop
that settles the kink signs, shared by the fixed-design NLP (:mod:`~.solve`) and the
co-design NLP (:mod:`psfhv_opt.codesign.problem`).

An NLP here is anything with ``solver(options, verbose, expand)`` (a CasADi ``nlpsol``),
``n_x`` and ``n_g``. Its kinks are listed as :class:`KinkBlock` s: which transcription
(or a block that duck-types one) a mode's kinks belong to, and where that cycle's
variables, the mode's branch rows and its kink parameters sit in the NLP. The loop
(:func:`solve_branch_fixed`): read the sign pattern at the start from the exact model,
solve, flip the kink rows that the solution pushes against, re-read the pattern there and
solve again, warm, with the multipliers, until no sign changes. See ``docs/nlp.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from psfhv_opt.strategies.nlp.branches import kink_pattern, kinks_to_flip

__all__ = [
    "IPOPT_STATUS_OK",
    "IPOPT_DEFAULTS",
    "WARM_START_OPTIONS",
    "REPEAT_OPTIONS",
    "KinkBlock",
    "BranchSolve",
    "kink_blocks",
    "run_ipopt",
    "solve_branch_fixed",
]

IPOPT_STATUS_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# Approximate minimum degree ordering for MUMPS suits the banded KKT matrix of a cycle
# (measured: docs/nlp.md, docs/assumptions.md).
IPOPT_DEFAULTS = {"mumps_pivot_order": 0}
# A warm start (the schedule's own trajectory) is kept where it is: Ipopt's default push
# of 1 % of each bound's distance moved DP's SOC off an empty flywheel by 0.01 (primal
# infeasibility 19 at the start on WLTC), and a barrier of 0.1 pulled the many active
# limits of DP's trajectory inside (fuel +6 % before it came back); measured in docs/nlp.md.
WARM_START_OPTIONS = {"bound_push": 1e-8, "bound_frac": 1e-8, "mu_init": 1e-4}
# Later branch passes start at the previous optimum with its multipliers.
REPEAT_OPTIONS = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-6,
    "warm_start_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}


@dataclass(frozen=True)
class KinkBlock:
    """One mode's kinks of one cycle in an NLP.

    ``tr`` is the cycle's transcription (slices, index, n_kinks, kinks_numeric, params,
    design_values); ``x``, ``g`` and ``p`` are the cycle's decision variables, the mode's
    branch rows and the mode's kink parameters (:class:`~.branches.KinkLayout`) in the
    NLP's vectors; ``cycle`` names the cycle (the key of its demand in ``p_base_at``).
    """

    cycle: str
    mode: str
    tr: object
    x: slice
    g: slice
    p: slice

    @property
    def key(self) -> tuple:
        return self.cycle, self.mode

    @property
    def shape(self) -> tuple:
        return self.tr.n_kinks[self.mode], self.tr.index[self.mode].size


def kink_blocks(
    tr, cycle: str = "", x_offset: int = 0, g_offset: int = 0, p_offset: int = 0
) -> list:
    """The :class:`KinkBlock` of every mode of one cycle's transcription ``tr`` whose
    variables, rows and parameters (``tr.kink_layout``) start at ``x_offset``, ``g_offset``
    and ``p_offset`` in the NLP."""
    shift = lambda part, at: slice(at + part.start, at + part.stop)  # noqa: E731
    return [
        KinkBlock(
            cycle,
            m,
            tr,
            slice(x_offset, x_offset + tr.n_x),
            shift(tr.rows[f"branch_{m}"], g_offset),
            shift(tr.kink_layout.slice(m), p_offset),
        )
        for m in tr.kink_layout.modes
    ]


@dataclass
class BranchSolve:
    """The Ipopt solves of one branch-fixing loop and the sign pattern of the one kept.

    The solution kept (``final``) is the last solve that succeeded: a pass after flips that
    fails (Ipopt's status not ok) ends the loop and is recorded, but does not replace the
    converged solution before it. Without any success it is the last solve.
    """

    runs: list  # one dict per Ipopt solve (run_ipopt's)
    patterns: dict  # KinkBlock.key -> Kinks of the solve kept
    flipped: int  # sign changes made between the solves up to the one kept
    unsettled: int  # sign changes left: wanted after the solve kept, or that failed
    kept: int = -1  # index in runs of the solve kept

    @property
    def final(self) -> dict:
        return self.runs[self.kept]

    @property
    def failed_after(self) -> bool:
        """A pass after the solve kept failed (its flips were not taken)."""
        return self.kept != -1 and self.kept != len(self.runs) - 1

    @property
    def iterations(self) -> int:
        return sum(r["iterations"] for r in self.runs)

    @property
    def rows_active(self) -> int:
        """Kink rows imposed in the last solve."""
        return sum(int(np.count_nonzero(k.active)) for k in self.patterns.values())


def run_ipopt(
    nlp, opts: dict, verbose: bool, x0, p, lbx, ubx, lbg, ubg, lam=None, expand: bool = False
) -> dict:
    """One Ipopt solve of ``nlp`` (anything with ``solver``, ``n_x``, ``n_g``); never raises
    (a CasADi error becomes the status ``Exception``). ``lam``: (lam_x0, lam_g0) or None."""
    run = {
        "status": "Exception",
        "iterations": 0,
        "message": "",
        "x": x0,
        "f": np.nan,
        "g": np.zeros(nlp.n_g),
        "lam_g": np.zeros(nlp.n_g),
        "lam_x": np.zeros(nlp.n_x),
    }
    try:
        solver = nlp.solver(opts, verbose, expand)
        kwargs = {} if lam is None else {"lam_x0": lam[0], "lam_g0": lam[1]}
        sol = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **kwargs)
        stats = solver.stats()
        run.update(
            status=str(stats.get("return_status", "unknown")),
            iterations=max(int(stats.get("iter_count", 0)), 0),
            x=np.asarray(sol["x"], dtype=float).ravel(),
            f=float(sol["f"]),
            g=np.asarray(sol["g"], dtype=float).ravel(),
            lam_g=np.asarray(sol["lam_g"], dtype=float).ravel(),
            lam_x=np.asarray(sol["lam_x"], dtype=float).ravel(),
        )
    except RuntimeError as exc:
        run["message"] = f"CasADi/Ipopt raised: {str(exc).splitlines()[0] if str(exc) else exc}"
    return run


def solve_branch_fixed(
    nlp,
    blocks,
    p_base_at: Callable,
    x0,
    p,
    lbx,
    ubx,
    lbg,
    ubg,
    opts: dict,
    passes: int,
    *,
    verbose: bool = False,
    expand: bool = False,
    lam=None,
) -> BranchSolve:
    """Solve ``nlp`` with the kinks of ``blocks`` sign-fixed, flipping and re-solving up to
    ``passes`` solves in all.

    ``p`` holds the NLP's parameters with the kink blocks' entries to be written;
    ``p_base_at(x)`` gives, per cycle name, the cycle's demand rows (w_c3 [rad/s], T_c3
    [N m], dt [s]) at the design in x (it may update the blocks' transcriptions to that
    design). ``lbg`` is copied; its branch rows are set per pass (0 where a kink row is
    imposed, -inf where not). Without blocks it is one solve.
    """
    blocks = tuple(blocks)
    p, lbg = np.array(p, dtype=float), np.array(lbg, dtype=float)

    def read(x, keep=None, flips=None):
        base = p_base_at(x)
        return {
            b.key: kink_pattern(
                b.tr,
                b.mode,
                x[b.x],
                base[b.cycle],
                lbx[b.x],
                ubx[b.x],
                keep=None if keep is None else keep[b.key],
                flip=None if flips is None else flips[b.key],
            )
            for b in blocks
        }

    patterns = read(x0)
    runs, flips_made, unsettled = [], [], 0  # flips_made[i]: sign changes after solve i
    kept = None  # (index, patterns) of the last solve that succeeded
    for index in range(passes if blocks else 1):
        for b in blocks:
            kinks = patterns[b.key]
            p[b.p] = kinks.parameters()
            lbg[b.g] = np.where(kinks.active.ravel(order="F"), 0.0, -np.inf)
        run = run_ipopt(
            nlp,
            opts if index == 0 else {**opts, **REPEAT_OPTIONS},
            verbose,
            x0,
            p,
            lbx,
            ubx,
            lbg,
            ubg,
            lam,
            expand,
        )
        runs.append(run)
        if run["status"] not in IPOPT_STATUS_OK:
            if kept is not None:  # the flips tried here stay unsolved
                unsettled = flips_made[-1]
            break
        kept = (index, patterns)
        if not blocks:
            break
        # Active kink rows the solution pushes against: crossing them lowers the objective.
        flips = {
            b.key: kinks_to_flip(
                patterns[b.key],
                run["g"][b.g].reshape(b.shape, order="F"),
                run["lam_g"][b.g].reshape(b.shape, order="F"),
            )
            for b in blocks
        }
        updated = read(run["x"], patterns, flips)
        changed = sum(
            int(np.count_nonzero(updated[k].signs != patterns[k].signs)) for k in patterns
        )
        if changed == 0 or index + 1 == passes:
            unsettled = changed
            break
        flips_made.append(changed)
        patterns, x0, lam = updated, run["x"], (run["lam_x"], run["lam_g"])
    if kept is None:
        return BranchSolve(runs, patterns, sum(flips_made), unsettled, len(runs) - 1)
    index, patterns = kept
    return BranchSolve(runs, patterns, sum(flips_made[:index]), unsettled, index)
