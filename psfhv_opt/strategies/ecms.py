"""Equivalent consumption minimisation (ECMS, paper Sec. 4.4, Eq. 33) over a drive cycle.

At each step the strategy picks, among the feasible candidates,

* engine on at a CVT ratio N from a grid on [N_min, N_max], reachable from the previous N
  within the shift-rate limit,
* engine off with the flywheel taking all of a braking torque (regen_fraction 1), or none
  of it (regen_fraction 0, friction brake only, for a full flywheel),

the one with the least equivalent power

    P_fuel + s * (P_fw + P_spin)   [W],

where P_fw + P_spin = -E_max dSOC/dt is the net power drawn from the flywheel and s [-] is
the equivalence factor. With ``equivalence_factor=None`` s is tuned so that the final SOC
returns to the initial one within ``soc_tol`` (a bracketing Illinois root-finder on the
final-SOC error).

Every candidate is evaluated through :mod:`psfhv_opt.powertrain`. Two methods give the
same decisions:

* ``"exact"`` evaluates the candidates step by step at the SOC reached so far.
* ``"fast"`` (default) evaluates the candidates of a block of steps in one call along a
  guessed SOC trajectory, with a finite-difference SOC slope, chooses step by step on
  that linearisation, keeps the leading steps whose SOC met the guess within 1e-7 (their
  costs, rates, limits and choices are the exact method's) and re-linearises the rest
  around its own trajectory. A block that stops progressing is finished by ``"exact"``.

When s is tuned, the final SOC jumps with s (one flipped decision cascades); if no s lands
within ``soc_tol``, the pass whose SOC ends high has the regeneration share of its last
braking steps lowered until it does (reported in the summary).

The returned Result always comes from :func:`psfhv_opt.simulation.simulate` replaying the
chosen decisions.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from psfhv_opt import kinematics
from psfhv_opt import powertrain as pt
from psfhv_opt.cycles import DriveCycle
from psfhv_opt.params import PSFHV
from psfhv_opt.result import Result
from psfhv_opt.simulation import SHIFT_TOL, SOC_TOL, infeasibility_reason, simulate

__all__ = ["solve", "ratio_grid", "replay_stopped", "DEFAULT_RATIO_POINTS", "DEFAULT_BRACKET",
           "EcmsPass"]

#: CVT ratio grid points for the engine-on candidates (spacing 0.025 on 0.5..2.5).
DEFAULT_RATIO_POINTS = 81
#: Initial bracket for the equivalence factor s [-]. The break-even s is about 1 / (fuel
#: to flywheel efficiency); tuned runs of the default design land at 2.9-3.2 on UDDS and
#: HWFET with either loss model, and 2.85-3.7 over the paper-neighbourhood sweep. The
#: bracket is widened, doubling its width each time, if needed.
DEFAULT_BRACKET = (2.9, 3.2)
_S_LIMITS = (1e-3, 100.0)
_NEAR_EN_POINTS = 16
_NEAR_EN_RATIO = 0.8
_REGEN_FRACTIONS = np.array([1.0, 0.0])
_FD_SOC = 1e-6  # finite-difference step in SOC for the fast method's derivative
_MAX_LINEARISATIONS = 4  # fast method: runs without progress before exact stepping
_BLOCK_STEPS = 64  # fast method: steps linearised together
_OFFSET_TOL = 1e-7  # fast method: a step is settled when its SOC is this close to the guess
_S_RESOLUTION = 1e-3  # relative bracket width at which the root-finder stops at a jump
_TRIM_MAX_SOC = 0.25  # largest final-SOC excess the regeneration trim may remove
_TRIM_BISECTIONS = 40  # bisections of the trim depth t [braking steps]
_TRIM_DEPTH_TOL = 1e-3  # [braking steps]: a depth bracket this narrow ends the trim search
_REPLAY_NEWTON_MAX = 12  # Newton iterations of the vectorised fixed-decision replay
_REPLAY_NEWTON_TOL = 1e-12  # SOC agreement [-] at which that replay is accepted
_TRUST_SOC = 0.05  # fast method: largest SOC offset from the guess it extrapolates over


def ratio_grid(params: PSFHV, points: int) -> np.ndarray:
    """Engine-on CVT ratio candidates [-]: ``points`` evenly spaced on [N_min, N_max], plus
    ``_NEAR_EN_POINTS`` geometrically closer to the engine-neutral point N_en.

    Near N_en the engine speed goes as 1/(N - N_en), so a uniform grid jumps over the
    whole engine speed range there; the extra points step the engine speed by ~25 %.
    """
    if not isinstance(points, (int, np.integer)) or isinstance(points, bool) or points < 2:
        raise ValueError(f"ratio_points = {points!r}: must be an integer >= 2")
    design = params.design
    uniform = np.linspace(design.n_min, design.n_max, int(points))
    n_en, _ = kinematics.mode_points(design.k1, design.k2, design.k3)
    spacing = (design.n_max - design.n_min) / (int(points) - 1)
    offsets = spacing * _NEAR_EN_RATIO ** np.arange(1, _NEAR_EN_POINTS + 1)
    near = np.concatenate([n_en + offsets, n_en - offsets])
    near = near[(near >= design.n_min) & (near <= design.n_max)]
    return np.unique(np.concatenate([uniform, near]))


def _evaluate(params: PSFHV, demand: pt.StepDemand, steps, soc, grid: np.ndarray,
              full: bool = False) -> dict:
    """All candidates at the given steps and SOCs: arrays (len(steps), len(grid) + 2).

    The lean evaluations :func:`powertrain.engine_on_rates_feasible` (only the feasible
    engine-on candidates) and :func:`powertrain.engine_off_rates` give the costs and
    rates; ``full=True`` adds the complete evaluations (``_on``, ``_off``) that an
    infeasibility report needs.
    """
    steps = np.atleast_1d(steps)
    soc = np.atleast_1d(np.asarray(soc, dtype=float))
    col = lambda x: np.asarray(x)[steps][:, None]  # noqa: E731
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc)[:, None]
    omega_c3, torque_c3 = col(demand.omega_c3_rad_s), col(demand.torque_c3_nm)
    off = pt.engine_off_rates(params, omega_c3, torque_c3, omega_c2, _REGEN_FRACTIONS[None, :])
    shape_on = (steps.size, grid.size)
    fuel_w = np.zeros(shape_on)
    rate = np.zeros(shape_on)
    feasible_on = np.zeros(shape_on, dtype=bool)
    # Only feasible candidates come back (the WOT curve and the fuel map are evaluated
    # only where the engine speed and torque can be feasible); the rest stay masked.
    index, fuel_rate, soc_rate = pt.engine_on_rates_feasible(params, omega_c3, torque_c3,
                                                             omega_c2, grid)
    fuel_w.flat[index] = fuel_rate * params.fuel.lower_heating_value_j_per_kg / 1e3
    rate.flat[index] = soc_rate
    feasible_on.flat[index] = True
    shape_off = (steps.size, _REGEN_FRACTIONS.size)
    off_of = lambda key: np.broadcast_to(off[key], shape_off)  # noqa: E731
    rate_all = np.concatenate([rate, off_of("soc_rate_per_s")], axis=1)
    out = {
        "pwr_fuel_w": np.concatenate([fuel_w, np.zeros(shape_off)], axis=1),
        "pwr_net_fw_w": -rate_all * params.flywheel.energy_max_j,
        "soc_rate_per_s": rate_all,
        "n_ratio": np.concatenate([np.broadcast_to(grid, shape_on), off_of("n_ratio")], axis=1),
        "feasible": np.concatenate([feasible_on, off_of("feasible").astype(bool)], axis=1),
    }
    if full:
        pwr_wheel = col(demand.pwr_wheel_w)
        out["_on"] = pt.evaluate_engine_on(params, omega_c3, torque_c3, pwr_wheel, omega_c2,
                                           grid[None, :])
        out["_off"] = pt.evaluate_engine_off(params, omega_c3, torque_c3, pwr_wheel, omega_c2,
                                             _REGEN_FRACTIONS[None, :])
    return out


def _decode(grid: np.ndarray, choice: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate indices -> (engine_on, n_ratio, regen_fraction) per step."""
    choice = np.asarray(choice, dtype=int)
    engine_on = choice < grid.size
    n_ratio = np.where(engine_on, grid[np.minimum(choice, grid.size - 1)], np.nan)
    regen = np.where(engine_on, 1.0, _REGEN_FRACTIONS[np.maximum(choice - grid.size, 0)])
    return engine_on, n_ratio, regen


@dataclass
class EcmsPass:
    """One ECMS pass at a fixed s: the decisions, the SOC reached and, if it stopped, why."""

    equivalence_factor: float
    choice: np.ndarray  # candidate index per step (-1 after a stop)
    soc: np.ndarray  # SOC at the start of each step, and after the last one
    stopped_at: int = -1  # step with no admissible candidate, or -1
    reason: str = ""
    soc_bound: int = 0  # at a stop: -1 if the SOC would fall below 0, +1 above 1, else 0

    @property
    def ok(self) -> bool:
        return self.stopped_at < 0

    @property
    def soc_final(self) -> float:
        return float(self.soc[-1])


def _admissible(feasible, n_ratio, soc_next, n_prev: float, dn_limit: float):
    """Candidate mask: feasible, reachable within the shift limit, SOC kept in [0, 1]."""
    mask = feasible & (soc_next >= -SOC_TOL) & (soc_next <= 1.0 + SOC_TOL)
    if math.isfinite(n_prev):
        mask &= np.abs(n_ratio - n_prev) <= dn_limit + SHIFT_TOL
    return mask


def _no_candidate_reason(params: PSFHV, row: dict, feasible, n_ratio, soc_next, n_prev: float,
                         dn_limit: float, n_grid: int) -> str:
    """Why no candidate of one step is admissible (limits, shift rate or SOC range)."""
    if feasible.any():
        reachable = feasible & ((~math.isfinite(n_prev))
                                | (np.abs(n_ratio - n_prev) <= dn_limit + SHIFT_TOL))
        if not reachable.any():
            return (f"no feasible candidate is reachable from N = {n_prev:.3f} within the "
                    f"shift limit {dn_limit:g}")
        return (f"every feasible candidate would push the flywheel SOC outside [0, 1] "
                f"(reachable range {soc_next[reachable].min():.4f}..{soc_next[reachable].max():.4f})")
    off_reason = infeasibility_reason(params, row["_off"], (0, 0))
    on = row["_on"]
    # Report the engine-on candidate nearest to feasible: the one with the most torque headroom
    # among those at a legal speed, else the one nearest the legal speed range.
    eng = params.engine
    omega_e = np.asarray(on["omega_e_rad_s"])[0]
    speed_ok = (omega_e >= eng.omega_idle_rad_s) & (omega_e <= eng.omega_max_rad_s)
    if speed_ok.any():
        torque = np.asarray(on["torque_e_nm"])[0]
        j = int(np.flatnonzero(speed_ok)[np.argmin(torque[speed_ok])])
    else:
        distance = np.maximum(eng.omega_idle_rad_s - omega_e, omega_e - eng.omega_max_rad_s)
        distance = np.where(np.isfinite(distance), distance, np.inf)
        j = int(np.argmin(distance))
    on_reason = infeasibility_reason(params, on, (0, j))
    return (f"no feasible candidate: engine off: {off_reason}; engine on (best of {n_grid} "
            f"ratios): {on_reason}")


@dataclass
class _Block:
    """Decisions and SOC over steps [start, stop) of one pass."""

    choice: np.ndarray
    soc: np.ndarray  # SOC at each step start, and after the last step
    n_last: float  # CVT ratio of the last step taken
    stopped_at: int = -1
    reason: str = ""
    soc_bound: int = 0


def _exact_block(params: PSFHV, demand: pt.StepDemand, start: int, stop: int,
                 soc_start: float, n_prev: float, s, grid: np.ndarray) -> _Block:
    """ECMS step by step, each step evaluated at the SOC reached so far.

    ``s`` is the equivalence factor [-], or a callable s(soc) for a SOC-feedback factor.
    """
    factor = s if callable(s) else (lambda _soc, value=float(s): value)
    dn_max = params.design.dn_max_per_s
    choice = np.full(stop - start, -1, dtype=int)
    soc = np.full(stop - start + 1, np.nan)
    soc[0] = soc_start
    for i, k in enumerate(range(start, stop)):
        row = _evaluate(params, demand, k, soc[i], grid)
        dt = float(demand.dt_s[k])
        feasible = row["feasible"][0]
        soc_next = soc[i] + row["soc_rate_per_s"][0] * dt
        mask = _admissible(feasible, row["n_ratio"][0], soc_next, n_prev, dn_max * dt)
        if not mask.any():
            row = _evaluate(params, demand, k, soc[i], grid, full=True)
            reason = _no_candidate_reason(params, row, feasible, row["n_ratio"][0], soc_next,
                                          n_prev, dn_max * dt, grid.size)
            bound = 0
            if feasible.any() and np.all(soc_next[feasible] < 0.0):
                bound = -1
            elif feasible.any() and np.all(soc_next[feasible] > 1.0):
                bound = 1
            return _Block(choice, soc, n_prev, stopped_at=k, reason=reason, soc_bound=bound)
        cost = np.where(mask, row["pwr_fuel_w"][0] + factor(soc[i]) * row["pwr_net_fw_w"][0],
                        np.inf)
        j = int(np.argmin(cost))
        choice[i] = j
        soc[i + 1] = soc_next[j]
        n_prev = float(row["n_ratio"][0, j])
    return _Block(choice, soc, n_prev)


class _Linearisation:
    """Candidate tables of steps [start, stop) along a guessed SOC trajectory, with their
    finite-difference SOC derivatives (the fast method)."""

    _KEYS = ("pwr_fuel_w", "pwr_net_fw_w", "soc_rate_per_s", "n_ratio")

    def __init__(self, params: PSFHV, demand: pt.StepDemand, start: int, stop: int,
                 soc_guess: np.ndarray, grid: np.ndarray) -> None:
        steps = np.arange(start, stop)
        self.soc_guess = np.clip(np.asarray(soc_guess, dtype=float), 0.0, 1.0)
        step = np.where(self.soc_guess + _FD_SOC <= 1.0, _FD_SOC, -_FD_SOC)
        both = _evaluate(params, demand, np.concatenate([steps, steps]),
                         np.concatenate([self.soc_guess, self.soc_guess + step]), grid)
        m = steps.size
        self.feasible = both["feasible"][:m]
        self.value = {key: both[key][:m] for key in self._KEYS}
        # Only candidates feasible at both points have a slope; elsewhere it is 0 (the
        # infeasible ones are masked, and a step kept lies within 1e-7 of the guess).
        both_feasible = self.feasible & both["feasible"][m:]
        self.slope = {key: np.where(both_feasible, (both[key][m:] - both[key][:m]) / step[:, None],
                                    0.0) for key in self._KEYS}
        self.dt_s = np.asarray(demand.dt_s, dtype=float)[start:stop]
        self.dn_limit = params.design.dn_max_per_s * self.dt_s

    @classmethod
    def stacked(cls, parts) -> "_Linearisation":
        """The leading ``count`` rows of each (table, count) in ``parts``, one after another:
        the tables a block's settled steps were decided on (no evaluation)."""
        table = cls.__new__(cls)
        join = lambda get: np.concatenate([get(t)[:n] for t, n in parts])  # noqa: E731
        table.soc_guess = join(lambda t: t.soc_guess)
        table.feasible = join(lambda t: t.feasible)
        table.value = {key: join(lambda t, key=key: t.value[key]) for key in cls._KEYS}
        table.slope = {key: join(lambda t, key=key: t.slope[key]) for key in cls._KEYS}
        table.dt_s = join(lambda t: t.dt_s)
        table.dn_limit = join(lambda t: t.dn_limit)
        return table

    def run(self, soc_start: float, n_prev: float, s: float):
        """Step-by-step choice on the linearised tables.

        Returns (choice, soc, n_path, settled): the CVT ratio taken at each step, and the
        number of leading steps that met the SOC within ``_OFFSET_TOL`` of the guess with
        an admissible candidate; their choices are those of the exact method. Beyond
        them the tables only generate the next guess: the SOC offset is clipped to
        +-``_TRUST_SOC``, and a step with no admissible candidate takes the cheapest one
        feasible at the guess.
        """
        cost = self.value["pwr_fuel_w"] + s * self.value["pwr_net_fw_w"]
        dcost = self.slope["pwr_fuel_w"] + s * self.slope["pwr_net_fw_w"]
        masked = np.where(self.feasible, cost, np.inf)
        best = np.argmin(masked, axis=1)
        rows = np.arange(best.size)
        has_best = np.isfinite(masked[rows, best])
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
        rate_b, drate_b, ratio_b, dratio_b = (a[rows, best].tolist()
                                              for a in (rate, drate, ratio, dratio))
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
                fast = (-SOC_TOL <= x_next <= 1.0 + SOC_TOL
                        and (n_prev != n_prev or abs(n_j - n_prev) <= dn_l[k] + SHIFT_TOL))
            if not fast:
                soc_next = x + (rate[k] + drate[k] * delta) * dt_l[k]
                n_row = ratio[k] + dratio[k] * delta
                mask = _admissible(self.feasible[k], n_row, soc_next, n_prev, dn_l[k])
                if not mask.any():
                    settled = min(settled, k)
                    mask = self.feasible[k] if self.feasible[k].any() else np.ones_like(mask)
                j = int(np.argmin(np.where(mask, cost[k] + dcost[k] * delta, np.inf)))
                x_next, n_j = min(max(float(soc_next[j]), 0.0), 1.0), float(n_row[j])
            choice[k] = j
            x = x_next
            soc[k + 1] = x
            n_prev = n_j
            n_path[k] = n_j
        choice, soc, n_path = np.array(choice, dtype=int), np.array(soc), np.array(n_path)
        return choice, soc, n_path, settled


def _fast_block(params: PSFHV, demand: pt.StepDemand, start: int, stop: int,
                soc_start: float, n_prev: float, s: float, grid: np.ndarray,
                guess: np.ndarray, counter: dict) -> _Block:
    """Steps [start, stop) by repeated linearisation.

    Each linearised run keeps the leading steps it settled (exact) and re-linearises the
    rest around its own trajectory; after ``_MAX_LINEARISATIONS`` runs without progress
    the exact method finishes the block.
    """
    choice = np.full(stop - start, -1, dtype=int)
    soc = np.full(stop - start + 1, np.nan)
    soc[0] = soc_start
    first, stalled = start, 0
    guess = np.asarray(guess, dtype=float)
    tables = counter.setdefault("tables", {})
    settled_on = []  # (table, steps it settled), in step order
    previous = tables.get(start)
    while first < stop and stalled < _MAX_LINEARISATIONS:
        reused = previous is not None
        if reused:
            # The tables the last pass settled this block on, exact at its trajectory: a
            # free first run (its settled steps, if any, are as exact as any other) whose
            # trajectory is a better first guess than the shifted last pass.
            table, previous = previous, None
            counter["reused_tables"] = counter.get("reused_tables", 0) + 1
        else:
            table = _Linearisation(params, demand, first, stop, guess[first - start:], grid)
            counter["linearisations"] += 1
        part, part_soc, n_path, settled = table.run(soc[first - start], n_prev, s)
        if settled > 0:
            i = first - start
            choice[i:i + settled] = part[:settled]
            soc[i:i + settled + 1] = part_soc[:settled + 1]
            n_prev = float(n_path[settled - 1])
            first += settled
            stalled = 0
            settled_on.append((table, settled))
        elif not reused:
            stalled += 1
        # Only the steps still to settle need a guess: the run's own trajectory.
        guess = guess.copy()
        guess[first - start:] = part_soc[settled:-1] if settled < part.size else guess[first - start:]
    if first >= stop:
        tables[start] = _Linearisation.stacked(settled_on)
    if first < stop:
        counter["exact_blocks"] += 1
        rest = _exact_block(params, demand, first, stop, soc[first - start], n_prev, s, grid)
        i = first - start
        choice[i:] = rest.choice
        soc[i:] = rest.soc
        return _Block(choice, soc, rest.n_last, stopped_at=rest.stopped_at, reason=rest.reason,
                      soc_bound=rest.soc_bound)
    return _Block(choice, soc, n_prev)


def _run_pass(params: PSFHV, demand: pt.StepDemand, soc_initial: float, s: float,
              grid: np.ndarray, method: str, state: dict) -> EcmsPass:
    """One ECMS pass over the cycle at equivalence factor s, block by block.

    The fast method starts each block from the previous pass's trajectory, shifted to the
    SOC this pass reached at the block start.
    """
    n = demand.n_steps
    choice = np.full(n, -1, dtype=int)
    soc = np.full(n + 1, np.nan)
    soc[0] = soc_initial
    n_prev = math.nan
    previous = state.get("trajectory")
    for start in range(0, n, _BLOCK_STEPS):
        stop = min(start + _BLOCK_STEPS, n)
        if method == "exact":
            block = _exact_block(params, demand, start, stop, soc[start], n_prev, s, grid)
        else:
            if previous is None:
                guess = np.full(stop - start, soc[start])
            else:
                guess = previous[start:stop] + (soc[start] - previous[start])
            block = _fast_block(params, demand, start, stop, soc[start], n_prev, s, grid,
                                guess, state)
        choice[start:stop] = block.choice
        soc[start:stop + 1] = block.soc
        if block.stopped_at >= 0:
            return EcmsPass(s, choice, soc, stopped_at=block.stopped_at, reason=block.reason,
                            soc_bound=block.soc_bound)
        n_prev = block.n_last
    state["trajectory"] = soc
    return EcmsPass(s, choice, soc)


def _illinois(func, lo: float, hi: float, f_lo: float, f_hi: float, tol: float,
              max_iter: int, is_proxy=lambda x: False):
    """Bracketed root of a monotone, possibly stepwise function (Illinois regula falsi).

    ``is_proxy(x)`` says that f(x) is only a sign (a pass stopped by an empty or full
    flywheel), not an error to interpolate on; such a bracket end is bisected instead.
    Returns (x, f(x), iterations, converged) with |f(x)| <= tol when converged, else the
    bracket end whose SOC ends high.
    """
    side = 0
    for iteration in range(1, max_iter + 1):
        x = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not lo < x < hi or is_proxy(lo) or is_proxy(hi):
            x = 0.5 * (lo + hi)
        fx = func(x)
        if abs(fx) <= tol:
            return x, fx, iteration, True
        if fx < 0:
            lo, f_lo = x, fx
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, fx
            if side == 1:
                f_lo *= 0.5
            side = 1
        if hi - lo <= _S_RESOLUTION * hi:
            break
    # Collapsed on a jump: return the end with a positive error (the SOC ends high), which
    # the regeneration trim can bring down.
    return hi, func(hi), max_iter, False


class _Tuner:
    """Evaluates soc_final(s) - target through one method, counting and caching the passes."""

    def __init__(self, run_pass, soc_target: float, progress: bool) -> None:
        self.run_pass = run_pass
        self.soc_target = soc_target
        self.passes: dict[float, EcmsPass] = {}
        self.history: list[tuple[float, float]] = []
        self.bar = None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(desc="ECMS tuning s", unit="pass", leave=False)

    def error(self, result: EcmsPass) -> float:
        """Final-SOC error [-]; a pass stopped by an empty (full) flywheel counts as the
        SOC ending at 0 (1), so the root-finder moves s up (down); nan for other stops."""
        if result.ok:
            return result.soc_final - self.soc_target
        if result.soc_bound:
            return (0.0 if result.soc_bound < 0 else 1.0) - self.soc_target
        return math.nan

    def is_proxy(self, s: float) -> bool:
        """True if the pass at s stopped at an SOC bound (its error is only a sign)."""
        result = self.passes.get(s)
        return result is not None and not result.ok

    def __call__(self, s: float) -> float:
        if s not in self.passes:
            result = self.run_pass(s)
            self.passes[s] = result
            self.history.append((s, self.error(result)))
            if self.bar is not None:
                self.bar.update(1)
                self.bar.set_postfix(s=f"{s:.4f}", soc_error=f"{self.history[-1][1]:+.2e}")
        return self.error(self.passes[s])

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _tune(tuner: _Tuner, bracket: tuple[float, float], soc_tol: float, max_iter: int):
    """Find s with |soc error| <= soc_tol; returns (s, converged, message)."""
    lo, hi = bracket
    f_lo, f_hi = tuner(lo), tuner(hi)
    for f, s in ((f_lo, lo), (f_hi, hi)):
        if math.isnan(f):
            return s, False, "infeasible"
        if abs(f) <= soc_tol:
            return s, True, ""
    # Widen by doubling the bracket width each time: tuned factors cluster near the
    # default bracket, and a narrow first bracket saves bisections.
    width = hi - lo
    while f_lo > 0 and lo > _S_LIMITS[0]:
        hi, f_hi = lo, f_lo
        width *= 2.0
        lo = max(lo - width, _S_LIMITS[0])
        f_lo = tuner(lo)
        if math.isnan(f_lo):
            return lo, False, "infeasible"
        if abs(f_lo) <= soc_tol:
            return lo, True, ""
    while f_hi < 0 and hi < _S_LIMITS[1]:
        lo, f_lo = hi, f_hi
        width *= 2.0
        hi = min(hi + width, _S_LIMITS[1])
        f_hi = tuner(hi)
        if math.isnan(f_hi):
            return hi, False, "infeasible"
        if abs(f_hi) <= soc_tol:
            return hi, True, ""
    if not f_lo < 0 < f_hi:
        return (lo if f_lo > 0 else hi), False, (
            f"no bracket: the SOC error is {f_lo:+.4f} at s = {lo:g} and {f_hi:+.4f} at "
            f"s = {hi:g} (s searched in [{_S_LIMITS[0]:g}, {_S_LIMITS[1]:g}]); "
            "the cycle cannot be driven charge-sustaining")
    s, f, _, converged = _illinois(tuner, lo, hi, f_lo, f_hi, soc_tol, max_iter,
                                   is_proxy=tuner.is_proxy)
    if converged:
        return s, True, ""
    return s, False, (f"the final-SOC error jumps across +-{soc_tol:g} near s = {s:.6g} "
                      f"(from {f:+.2e} to below -{soc_tol:g})")


def _decision_rates(params: PSFHV, demand: pt.StepDemand, soc, engine_on, n_ratio, regen):
    """SOC rate [1/s] and feasibility of fixed decisions at SOC [-] (arrays over steps),
    from the lean model evaluations (the values of :func:`powertrain.evaluate`)."""
    omega_c2 = pt.omega_c2_rad_s_from_soc(params, soc)
    on = pt.engine_on_rates(params, demand.omega_c3_rad_s, demand.torque_c3_nm, omega_c2, n_ratio)
    off = pt.engine_off_rates(params, demand.omega_c3_rad_s, demand.torque_c3_nm, omega_c2, regen)
    return (np.where(engine_on, on["soc_rate_per_s"], off["soc_rate_per_s"]),
            np.where(engine_on, on["feasible"], off["feasible"]))


def _replay_soc(params: PSFHV, demand: pt.StepDemand, start: int, soc_start: float,
                engine_on, n_ratio, regen, guess=None) -> tuple[np.ndarray, bool]:
    """SOC [-] at steps start..n for fixed decisions, replayed from soc_start; and whether
    every step was feasible (if not, the SOC up to the first infeasible step).

    Solves x[k+1] = x[k] + rate_k(x[k]) dt_k for the whole tail at once by Newton
    iterations: each evaluates the tail's decisions along the current trajectory (and
    1e-6 above it, for the slope) in one vectorised call, then integrates the linearised
    rates. The recursion is causal, so the trajectory converges up to the first step that
    is infeasible on it; it is accepted when the exact rates at it reproduce it to 1e-12.
    If it does not converge, the step loop decides.
    """
    steps = np.arange(start, demand.n_steps)
    if steps.size == 0:
        return np.array([soc_start]), True
    tail = demand.at(steps)
    twice = tail.at(np.concatenate([np.arange(steps.size)] * 2))
    dt_s = np.asarray(tail.dt_s, dtype=float)
    decisions = (np.asarray(engine_on)[steps], np.asarray(n_ratio)[steps],
                 np.asarray(regen)[steps])
    doubled = tuple(np.tile(d, 2) for d in decisions)
    x = (np.full(steps.size + 1, soc_start) if guess is None
         else np.array(guess, dtype=float, copy=True))
    x[0] = soc_start
    for _ in range(_REPLAY_NEWTON_MAX):
        at = np.clip(x[:-1], 0.0, 1.0)
        step = np.where(at + _FD_SOC <= 1.0, _FD_SOC, -_FD_SOC)
        rate, _ = _decision_rates(params, twice, np.concatenate([at, at + step]), *doubled)
        value, slope = rate[:steps.size], (rate[steps.size:] - rate[:steps.size]) / step
        moved = x.copy()
        # Linearised rates: x[k+1] = x[k] + (rate + slope (x[k] - at)) dt, a scalar recursion.
        for k in range(steps.size):
            moved[k + 1] = moved[k] + (value[k] + slope[k] * (moved[k] - at[k])) * dt_s[k]
        change = float(np.max(np.abs(moved - x)))
        x = moved
        if change <= _REPLAY_NEWTON_TOL:
            rate, feasible = _decision_rates(params, tail, np.clip(x[:-1], 0.0, 1.0), *decisions)
            ok = feasible & (x[:-1] >= -SOC_TOL) & (x[:-1] <= 1.0 + SOC_TOL)
            bad = np.flatnonzero(~ok)
            last = int(bad[0]) if bad.size else steps.size
            residual = x[1:last + 1] - x[:last] - rate[:last] * dt_s[:last]
            if residual.size == 0 or float(np.max(np.abs(residual))) <= _REPLAY_NEWTON_TOL:
                if bad.size:
                    return x[:last + 1], False
                return x, bool(-SOC_TOL <= x[-1] <= 1.0 + SOC_TOL)
            break
    soc = [soc_start]
    for k in steps:
        out = pt.evaluate(params, demand.at(k), soc[-1], engine_on[k], n_ratio[k], regen[k])
        if not bool(out["feasible"]) or not -SOC_TOL <= soc[-1] <= 1.0 + SOC_TOL:
            return np.array(soc), False
        soc.append(soc[-1] + float(out["soc_rate_per_s"]) * float(demand.dt_s[k]))
    soc = np.array(soc)
    return soc, bool(-SOC_TOL <= soc[-1] <= 1.0 + SOC_TOL)


def _trim_regen(params: PSFHV, demand: pt.StepDemand, result: EcmsPass, grid: np.ndarray,
                soc_target: float, soc_tol: float):
    """Cut the regeneration of the last braking steps so the SOC ends on target.

    ECMS's final SOC jumps with s (one flipped decision cascades), so no s may land within
    ``soc_tol``. From the pass whose SOC ends high, the last ``floor(t)`` engine-off
    braking steps send their braking torque to the friction brake and the one before
    them sends a share 1 - frac(t); all other decisions are kept. The final SOC falls
    with the cut t [steps]; t is found by doubling, then bisection. A cut whose replay
    is infeasible (the flywheel runs too low for a later decision) counts as too deep.
    Returns (regen, t, steps, soc) or None if no cut lands within ``soc_tol``.
    """
    engine_on, n_ratio, regen = _decode(grid, result.choice)
    n_ratio = np.nan_to_num(n_ratio, nan=1.0)
    braking = np.flatnonzero(~engine_on & (np.asarray(demand.torque_c3_nm) < 0) & (regen > 0))
    if braking.size == 0:
        return None
    soc_pass = np.asarray(result.soc, dtype=float)

    def cut(t: float):
        whole = min(int(math.floor(t)), braking.size)
        share = t - whole if whole < braking.size else 0.0
        trial = regen.copy()
        steps = braking[braking.size - whole:]
        trial[steps] = 0.0
        if share > 0.0:
            partial = braking[braking.size - whole - 1]
            trial[partial] = 1.0 - share
            steps = np.concatenate([[partial], steps])
        return trial, steps

    tried = {}

    def error(t: float) -> float:
        trial, steps = cut(t)
        start = int(steps[0])
        tail, ok = _replay_soc(params, demand, start, float(soc_pass[start]), engine_on,
                               n_ratio, trial, guess=soc_pass[start:])
        tried[t] = (trial, steps, np.concatenate([soc_pass[:start], tail]) if ok else None)
        return float(tail[-1]) - soc_target if ok else math.nan

    def done(t: float):
        trial, steps, trajectory = tried[t]
        return trial, t, steps, trajectory

    lo, t = 0.0, 1.0
    while True:
        f = error(t)
        if not math.isnan(f) and abs(f) <= soc_tol:
            return done(t)
        if math.isnan(f) or f < 0.0:
            hi = t
            break
        if t >= braking.size:
            return None  # even cutting every braking step leaves the SOC high
        lo, t = t, min(2.0 * t, float(braking.size))
    for _ in range(_TRIM_BISECTIONS):
        if hi - lo <= _TRIM_DEPTH_TOL:
            break  # the error jumps across the window here (or the cut turns infeasible)
        t = 0.5 * (lo + hi)
        f = error(t)
        if not math.isnan(f) and abs(f) <= soc_tol:
            return done(t)
        if math.isnan(f) or f < 0.0:
            hi = t
        else:
            lo = t
    return None


def _check_inputs(soc_initial, soc_tol, equivalence_factor, method, soc_target, bracket):
    if not isinstance(soc_initial, (int, float)) or not 0.0 <= soc_initial <= 1.0:
        raise ValueError(f"soc_initial = {soc_initial!r}: allowed range is [0, 1]")
    if not isinstance(soc_tol, (int, float)) or not 0.0 < soc_tol <= 0.1:
        raise ValueError(f"soc_tol = {soc_tol!r}: allowed range is (0, 0.1]")
    if equivalence_factor is not None and not (
            isinstance(equivalence_factor, (int, float))
            and 0.0 <= equivalence_factor <= _S_LIMITS[1]):
        raise ValueError(f"equivalence_factor = {equivalence_factor!r}: allowed range is "
                         f"[0, {_S_LIMITS[1]:g}] or None (tune for charge sustenance)")
    if method not in ("fast", "exact"):
        raise ValueError(f"method = {method!r}: allowed values are 'fast' and 'exact'")
    if soc_target is not None and not (isinstance(soc_target, (int, float))
                                       and 0.0 <= soc_target <= 1.0):
        raise ValueError(f"soc_target = {soc_target!r}: allowed range is [0, 1]")
    lo, hi = bracket
    if not _S_LIMITS[0] <= lo < hi <= _S_LIMITS[1]:
        raise ValueError(f"bracket = {bracket!r}: needs {_S_LIMITS[0]:g} <= lo < hi <= "
                         f"{_S_LIMITS[1]:g}")


def replay_stopped(params: PSFHV, cycle: DriveCycle, demand: pt.StepDemand, grid: np.ndarray,
                   stopped: EcmsPass, soc_initial: float, extra: dict, strategy: str) -> Result:
    """The Result of a pass that found no admissible candidate at some step: the decisions
    are replayed up to that step, and the status and message say where and why."""
    k = stopped.stopped_at
    choice = stopped.choice.copy()
    choice[k:] = grid.size  # engine off from the stuck step: the replay stops there
    engine_on, n_ratio, regen = _decode(grid, choice)
    result = simulate(params, cycle, soc_initial, engine_on, np.nan_to_num(n_ratio, nan=1.0),
                      regen, strategy=strategy, extra=extra)
    where = f"step {k} (t = {cycle.time_s[k]:g} s, v = {demand.speed_mps[k] * 3.6:.1f} km/h)"
    result.summary["status"] = "infeasible"
    result.summary["message"] = f"{where}: {stopped.reason}"
    return result


def solve(params: PSFHV, cycle: DriveCycle, soc_initial: float, *,
          equivalence_factor: float | None = None, soc_tol: float = 1e-3,
          soc_target: float | None = None, ratio_points: int = DEFAULT_RATIO_POINTS,
          method: str = "fast", bracket: tuple[float, float] = DEFAULT_BRACKET,
          max_iterations: int = 60, progress: bool = False) -> Result:
    """ECMS on ``cycle`` from ``soc_initial`` [-]; returns the replayed Result.

    ``equivalence_factor`` s [-] fixes the factor; ``None`` tunes it so that
    |SOC_final - soc_target| <= ``soc_tol`` [-] (``soc_target`` defaults to
    ``soc_initial``). Failures are results: status ``infeasible`` (a step with no
    admissible candidate, named in the message) or ``failed`` (no s sustains the charge).
    """
    start = time.perf_counter()
    _check_inputs(soc_initial, soc_tol, equivalence_factor, method, soc_target, tuple(bracket))
    grid = ratio_grid(params, ratio_points)
    target = soc_initial if soc_target is None else float(soc_target)
    demand = pt.cycle_demand(params, cycle)
    state = {"linearisations": 0, "exact_blocks": 0}

    def run_pass(s: float) -> EcmsPass:
        return _run_pass(params, demand, soc_initial, s, grid, method, state)

    tuner = _Tuner(run_pass, target, progress)
    try:
        if equivalence_factor is None:
            s, converged, message = _tune(tuner, tuple(bracket), soc_tol, max_iterations)
        else:
            s, converged, message = float(equivalence_factor), True, ""
            tuner(s)
    finally:
        tuner.close()
    chosen = tuner.passes[s]
    extra = {
        "equivalence_factor": s,
        "tuned": equivalence_factor is None,
        "tuning_iterations": len(tuner.history),
        "tuning_history": [[a, b] for a, b in tuner.history],
        "soc_target": target,
        "soc_tol": soc_tol,
        "ratio_points": int(ratio_points),
        "ecms_method": method,
        "linearisations": state["linearisations"],
        "exact_blocks": state["exact_blocks"],
    }
    if not chosen.ok:
        result = replay_stopped(params, cycle, demand, grid, chosen, soc_initial, extra, "ecms")
        result.summary["wall_s"] = time.perf_counter() - start
        return result
    engine_on, n_ratio, regen = _decode(grid, chosen.choice)
    trajectory = chosen.soc
    extra.update(regen_trim_depth_steps=0.0, regen_trim_steps=0)
    if not converged and 0.0 < chosen.soc_final - target <= _TRIM_MAX_SOC:
        trim = _trim_regen(params, demand, chosen, grid, target, soc_tol)
        if trim is not None:
            regen, depth, steps, trajectory = trim
            extra.update(regen_trim_depth_steps=depth, regen_trim_steps=int(steps.size),
                         soc_final_untrimmed=chosen.soc_final)
            converged, message = True, ""
    result = simulate(params, cycle, soc_initial, engine_on, np.nan_to_num(n_ratio, nan=1.0),
                      regen, strategy="ecms", extra=extra, soc_final_target=target,
                      soc_trajectory=trajectory)
    if result.summary["status"] == "ok" and not converged:
        result.summary["status"] = "failed"
        result.summary["message"] = message
    result.summary["wall_s"] = time.perf_counter() - start
    return result
