"""The fast method of an ECMS pass on the PS-FHV (docs/assumptions.md E6): the candidates
of a block of steps evaluated in one call along a guessed SOC trajectory, with a
finite-difference SOC slope, and chosen step by step on that linearisation.

The leading steps whose SOC met the guess within 1e-7 keep their choices (their costs,
rates, limits and choices are the exact method's); the rest is re-linearised around its
own trajectory. A block that stops progressing is finished by the exact method. A factor
law (s a function of the step and the SOC) or a candidate filter is applied step by step
on the linearised rows at the SOC reached, so laws and filters run on the fast method too
(a law may then be called more than once per step, and must be a function of its
arguments). A
:class:`PassCache` carries a pass's trajectory and settled tables to the next pass at
another s, as the first guess and a free first run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from psfhv_opt import powertrain as pt
from psfhv_opt.params import PSFHV
from psfhv_opt.kernels import ecms as kernel
from psfhv_opt.strategies.ecms.candidates import admissible, evaluate_candidates
from psfhv_opt.strategies.ecms.exact import Block, exact_block
from psfhv_opt.strategies.ecms.step_loop import CandidateFilter

__all__ = ["PassCache", "Linearisation", "fast_block"]

_FD_SOC = 1e-6  # finite-difference step in SOC [-] for the slope
_MAX_LINEARISATIONS = 4  # runs without progress before exact stepping
_OFFSET_TOL = 1e-7  # a step is settled when its SOC [-] is this close to the guess
_TRUST_SOC = 0.05  # largest SOC offset [-] from the guess it extrapolates over


@dataclass
class PassCache:
    """What the fast method hands from one pass to the next (pass one object to the
    passes of one tuning), and what it counted."""

    trajectory: np.ndarray | None = None  # SOC [-] of the last pass that finished the cycle
    tables: dict = field(default_factory=dict)  # block start -> the tables it settled on
    linearisations: int = 0  # candidate tables evaluated
    exact_blocks: int = 0  # blocks finished by the exact method
    reused_tables: int = 0  # blocks whose first run re-used the last pass's tables


class Linearisation:
    """Candidate tables of steps [start, stop) along a guessed SOC trajectory, with their
    finite-difference SOC derivatives."""

    _KEYS = ("pwr_fuel_w", "pwr_net_fw_w", "soc_rate_per_s", "n_ratio")

    def __init__(
        self,
        params: PSFHV,
        demand: pt.StepDemand,
        start: int,
        stop: int,
        soc_guess: np.ndarray,
        grid: np.ndarray,
    ) -> None:
        steps = np.arange(start, stop)
        self.steps = steps
        self.soc_guess = np.clip(np.asarray(soc_guess, dtype=float), 0.0, 1.0)
        step = np.where(self.soc_guess + _FD_SOC <= 1.0, _FD_SOC, -_FD_SOC)
        both = evaluate_candidates(
            params,
            demand,
            np.concatenate([steps, steps]),
            np.concatenate([self.soc_guess, self.soc_guess + step]),
            grid,
        )
        m = steps.size
        self.feasible = both["feasible"][:m]
        self.value = {key: both[key][:m] for key in self._KEYS}
        # Only candidates feasible at both points have a slope; elsewhere it is 0 (the
        # infeasible ones are masked, and a step kept lies within 1e-7 of the guess).
        both_feasible = self.feasible & both["feasible"][m:]
        self.slope = {
            key: np.where(both_feasible, (both[key][m:] - both[key][:m]) / step[:, None], 0.0)
            for key in self._KEYS
        }
        self.dt_s = np.asarray(demand.dt_s, dtype=float)[start:stop]
        self.dn_limit = params.design.dn_max_per_s * self.dt_s

    @classmethod
    def stacked(cls, parts) -> "Linearisation":
        """The leading ``count`` rows of each (table, count) in ``parts``, one after another:
        the tables a block's settled steps were decided on (no evaluation)."""
        table = cls.__new__(cls)
        join = lambda get: np.concatenate([get(t)[:n] for t, n in parts])  # noqa: E731
        table.steps = join(lambda t: t.steps)
        table.soc_guess = join(lambda t: t.soc_guess)
        table.feasible = join(lambda t: t.feasible)
        table.value = {key: join(lambda t, key=key: t.value[key]) for key in cls._KEYS}
        table.slope = {key: join(lambda t, key=key: t.slope[key]) for key in cls._KEYS}
        table.dt_s = join(lambda t: t.dt_s)
        table.dn_limit = join(lambda t: t.dn_limit)
        return table

    def run(self, soc_start: float, n_prev: float, s: float):
        """Step-by-step choice on the linearised tables at equivalence factor s [-].

        Returns (choice, soc, n_path, settled): the CVT ratio taken at each step, and the
        number of leading steps that met the SOC within ``_OFFSET_TOL`` of the guess with
        an admissible candidate; their choices are those of the exact method. Beyond
        them the tables only generate the next guess: the SOC offset is clipped to
        +-``_TRUST_SOC``, and a step with no admissible candidate takes the cheapest one
        feasible at the guess.
        """
        cost = kernel.equivalent_power_w(self.value["pwr_fuel_w"], self.value["pwr_net_fw_w"], s)
        dcost = kernel.equivalent_power_w(self.slope["pwr_fuel_w"], self.slope["pwr_net_fw_w"], s)
        best, least = kernel.select([cost], [self.feasible])
        rows = np.arange(best.size)
        has_best = np.isfinite(least)
        valid = self.feasible & has_best[:, None]
        gap = np.where(valid, cost - cost[rows, best][:, None], 0.0)
        dgap = np.where(valid, dcost - dcost[rows, best][:, None], 0.0)
        # The best candidate at the guess stays best while SOC - guess lies in (lo, hi).
        crossing = -gap / np.where(dgap != 0.0, dgap, 1.0)
        hi = np.min(np.where(valid & (dgap < 0.0), crossing, np.inf), axis=1)
        lo = np.max(np.where(valid & (dgap > 0.0), crossing, -np.inf), axis=1)
        rate, drate = self.value["soc_rate_per_s"], self.slope["soc_rate_per_s"]
        ratio, dratio = self.value["n_ratio"], self.slope["n_ratio"]
        n = best.size
        # The best candidate's entries as Python floats: the loop below is scalar code.
        rate_b, drate_b, ratio_b, dratio_b = (
            a[rows, best].tolist() for a in (rate, drate, ratio, dratio)
        )
        guess = self.soc_guess.tolist()
        best_l, lo_l, hi_l, ok_l = best.tolist(), lo.tolist(), hi.tolist(), has_best.tolist()
        dt_l, dn_l = self.dt_s.tolist(), self.dn_limit.tolist()
        x = float(soc_start)
        settled = n
        choice, soc, n_path = [0] * n, [x] * (n + 1), [0.0] * n
        for k in range(n):
            offset = x - guess[k]
            if settled == n and abs(offset) > _OFFSET_TOL:
                settled = k
            delta = min(max(offset, -_TRUST_SOC), _TRUST_SOC)
            j = best_l[k]
            fast = ok_l[k] and lo_l[k] < delta < hi_l[k]
            if fast:
                x_next = x + (rate_b[k] + drate_b[k] * delta) * dt_l[k]
                n_j = ratio_b[k] + dratio_b[k] * delta
                fast = bool(kernel.admissible(True, n_j, x_next, n_prev, dn_l[k]))
            if not fast:
                soc_next = x + (rate[k] + drate[k] * delta) * dt_l[k]
                n_row = ratio[k] + dratio[k] * delta
                mask = admissible(self.feasible[k], n_row, soc_next, n_prev, dn_l[k])
                if not mask.any():
                    settled = min(settled, k)
                    mask = self.feasible[k] if self.feasible[k].any() else np.ones_like(mask)
                j = int(kernel.select([cost[k] + dcost[k] * delta], [mask])[0])
                x_next, n_j = min(max(float(soc_next[j]), 0.0), 1.0), float(n_row[j])
            choice[k] = j
            x = x_next
            soc[k + 1] = x
            n_prev = n_j
            n_path[k] = n_j
        choice, soc, n_path = np.array(choice, dtype=int), np.array(soc), np.array(n_path)
        return choice, soc, n_path, settled

    def run_law(self, soc_start: float, n_prev: float, law, allow: CandidateFilter | None):
        """:meth:`run` with s = ``law(k, soc)`` [-] at the SOC reached and the admissible
        candidates narrowed by ``allow`` (released where it keeps none), step by step on
        the rows linearised at that SOC. Returns (choice, soc, n_path, settled, released),
        ``released`` a bool per step."""
        fuel, dfuel = self.value["pwr_fuel_w"], self.slope["pwr_fuel_w"]
        net, dnet = self.value["pwr_net_fw_w"], self.slope["pwr_net_fw_w"]
        rate, drate = self.value["soc_rate_per_s"], self.slope["soc_rate_per_s"]
        ratio, dratio = self.value["n_ratio"], self.slope["n_ratio"]
        guess, steps = self.soc_guess.tolist(), self.steps.tolist()
        dt_l, dn_l = self.dt_s.tolist(), self.dn_limit.tolist()
        n = len(steps)
        x = float(soc_start)
        settled = n
        choice, soc, n_path = [0] * n, [x] * (n + 1), [0.0] * n
        released = np.zeros(n, dtype=bool)
        for k in range(n):
            offset = x - guess[k]
            if settled == n and abs(offset) > _OFFSET_TOL:
                settled = k
            delta = min(max(offset, -_TRUST_SOC), _TRUST_SOC)
            soc_next = x + (rate[k] + drate[k] * delta) * dt_l[k]
            n_row = ratio[k] + dratio[k] * delta
            mask = admissible(self.feasible[k], n_row, soc_next, n_prev, dn_l[k])
            if not mask.any():
                settled = min(settled, k)
                mask = self.feasible[k] if self.feasible[k].any() else np.ones_like(mask)
            elif allow is not None:
                kept = mask & allow(steps[k], x, soc_next)
                if kept.any():
                    mask = kept
                else:
                    released[k] = True
            s = law(steps[k], x)
            cost = kernel.equivalent_power_w(
                fuel[k] + dfuel[k] * delta, net[k] + dnet[k] * delta, s
            )
            j = int(kernel.select([cost], [mask])[0])
            x = min(max(float(soc_next[j]), 0.0), 1.0)
            n_prev = float(n_row[j])
            choice[k] = j
            soc[k + 1] = x
            n_path[k] = n_prev
        return (np.array(choice, dtype=int), np.array(soc), np.array(n_path), settled, released)


def fast_block(
    params: PSFHV,
    demand: pt.StepDemand,
    start: int,
    stop: int,
    soc_start: float,
    n_prev: float,
    s: float,
    grid: np.ndarray,
    guess: np.ndarray,
    cache: PassCache,
    law=None,
    allow: CandidateFilter | None = None,
) -> Block:
    """Steps [start, stop) at equivalence factor s [-] by repeated linearisation, from
    ``soc_start`` [-] after CVT ratio ``n_prev`` [-], first linearised along ``guess``.
    ``law(k, soc)`` [-], if given, replaces the constant s; ``allow`` filters the
    admissible candidates (:meth:`Linearisation.run_law`).

    Each linearised run keeps the leading steps it settled (exact) and re-linearises the
    rest around its own trajectory; after ``_MAX_LINEARISATIONS`` runs without progress
    the exact method finishes the block.
    """
    choice = np.full(stop - start, -1, dtype=int)
    soc = np.full(stop - start + 1, np.nan)
    soc[0] = soc_start
    first, stalled = start, 0
    guess = np.asarray(guess, dtype=float)
    settled_on = []  # (table, steps it settled), in step order
    stepwise = law is not None or allow is not None
    if law is None:
        law = lambda _k, _soc: s  # noqa: E731
    released = 0
    previous = cache.tables.get(start)
    while first < stop and stalled < _MAX_LINEARISATIONS:
        reused = previous is not None
        if reused:
            # The tables the last pass settled this block on, exact at its trajectory: a
            # free first run (its settled steps, if any, are as exact as any other) whose
            # trajectory is a better first guess than the shifted last pass.
            table, previous = previous, None
            cache.reused_tables += 1
        else:
            table = Linearisation(params, demand, first, stop, guess[first - start :], grid)
            cache.linearisations += 1
        if stepwise:
            part, part_soc, n_path, settled, freed = table.run_law(
                soc[first - start], n_prev, law, allow
            )
            released += int(freed[:settled].sum())
        else:
            part, part_soc, n_path, settled = table.run(soc[first - start], n_prev, s)
        if settled > 0:
            i = first - start
            choice[i : i + settled] = part[:settled]
            soc[i : i + settled + 1] = part_soc[: settled + 1]
            n_prev = float(n_path[settled - 1])
            first += settled
            stalled = 0
            settled_on.append((table, settled))
        elif not reused:
            stalled += 1
        # Only the steps still to settle need a guess: the run's own trajectory.
        guess = guess.copy()
        guess[first - start :] = (
            part_soc[settled:-1] if settled < part.size else guess[first - start :]
        )
    factor = np.full(stop - start, np.nan)
    settled_steps = np.flatnonzero(choice >= 0)
    factor[settled_steps] = [law(start + i, soc[i]) for i in settled_steps] if stepwise else s
    if first >= stop:
        cache.tables[start] = Linearisation.stacked(settled_on)
        return Block(choice, soc, factor, n_prev, released=released)
    cache.exact_blocks += 1
    rest = exact_block(
        params, demand, first, stop, soc[first - start], n_prev, law, grid, allow=allow
    )
    i = first - start
    choice[i:] = rest.choice
    soc[i:] = rest.soc
    factor[i:] = rest.factor
    return Block(
        choice,
        soc,
        factor,
        rest.n_last,
        stopped_at=rest.stopped_at,
        reason=rest.reason,
        soc_bound=rest.soc_bound,
        released=released + rest.released,
    )
