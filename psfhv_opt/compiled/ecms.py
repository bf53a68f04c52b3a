"""ECMS passes at many equivalence factors at once, compiled by JAX, and the batched search.

:func:`batched_passes` is the exact method of :mod:`psfhv_opt.strategies.ecms` (every
candidate evaluated through the shared model at the SOC reached; the admissible one
with the least P_fuel + s P_storage; ties to the lowest index) for a vector of constant
factors s: one ``jax.lax.scan`` over the steps, every factor's pass advanced together
(float64). The candidate set is the exact method's: engine on at
:func:`~psfhv_opt.strategies.ecms.ratio_grid` (a free flywheel at rest started from
rest), the two engine-off candidates, and engine on with the flywheel held at the
:data:`~psfhv_opt.powertrain.HELD_SPEED_POINTS` engine speeds; the admissibility rule is
:func:`~psfhv_opt.strategies.ecms.candidates.admissible`'s.

:func:`find_factor_batched` tunes s for charge sustenance with it: a batch of factors
across the bracket, then a batch inside the pair of neighbours whose final-SOC errors
change sign, and so on, each round narrowing the bracket by the batch size + 1, instead
of one pass per iterate (:func:`~psfhv_opt.strategies.ecms.tuning.find_equivalence_factor`).
It lands on an s as valid as the sequential search's (|error| <= tol), not necessarily the
same one (the error is a step function of s, docs/assumptions.md E5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psfhv_opt.compiled import model, require_jax
from psfhv_opt.compiled.dp import wheel_inputs
from psfhv_opt.kernels import ecms as kernel
from psfhv_opt.params import PSFHV

jax, jnp = require_jax()
XP = model.XP

__all__ = ["BatchedPasses", "batched_passes", "BatchedSearch", "find_factor_batched", "BATCH"]

#: Factors per batched pass (one round of the search).
BATCH = 8


@dataclass
class BatchedPasses:
    """Passes at ``factors`` (B,): choice (B, n) (-1 from a stop on), SOC (B, n + 1) (held
    after a stop), the CVT ratio [-] chosen at each step (B, n), the stuck step per pass
    (-1 if none) and its SOC bound (-1: every feasible candidate would empty the flywheel,
    +1: overfill it, 0: neither)."""

    factors: np.ndarray
    choice: np.ndarray
    soc: np.ndarray
    n_ratio: np.ndarray
    stopped_at: np.ndarray
    soc_bound: np.ndarray


def _passes_impl(
    base: PSFHV,
    grid_size: int,
    design,
    grid,
    grid_valid,
    omega_wheel,
    torque_wheel,
    dt_s,
    soc_initial,
    factors,
):
    params = model.traced_params(base, design)
    omega_c3, torque_c3 = model.c3_demand(params, omega_wheel, torque_wheel)
    lhv = params.fuel.lower_heating_value_j_per_kg
    energy_max = params.flywheel.energy_max_j
    dn_max = params.design.dn_max_per_s
    batch = factors.shape[0]
    cset = model.candidate_set(params, grid)
    # per step, before the loop: the held candidates' ratios and the starts from rest
    held_n = cset.held_ratios(params, omega_c3[:, None], xp=XP)
    start = cset.start_speeds(params, omega_c3[:, None], torque_c3[:, None], dt_s[:, None], xp=XP)
    n_valid = grid_valid.sum()
    s = factors[:, None]

    def body(carry, x):
        soc, n_prev, stopped, bound = carry
        w3, t3, dt, n_held, omega_start, k = x
        on, off, held = cset.evaluate(
            params, w3, t3, dt, soc[:, None], held_n=n_held, omega_start=omega_start[None, :], xp=XP
        )
        parts = []
        # the numpy candidate table: fuel power from the fuel rate, 0 where infeasible;
        # the parts kept apart (no concatenation in the loop); the grid's padding entries
        # are never chosen
        for part, valid in ((on, grid_valid), (off, True), (held, True)):
            shape = jnp.broadcast_shapes(
                jnp.shape(part.soc_rate_per_s), jnp.shape(part.feasible), (batch, 1)
            )
            feasible = jnp.broadcast_to(part.feasible & valid, shape)
            fuel_w = jnp.where(feasible, part.fuel_rate_g_s * lhv / 1e3, 0.0)
            rate = jnp.where(feasible, part.soc_rate_per_s, 0.0)
            soc_next = soc[:, None] + rate * dt
            n_ratio = jnp.broadcast_to(part.n_ratio, shape)
            ok = kernel.admissible(feasible, n_ratio, soc_next, n_prev[:, None], dn_max * dt)
            cost = kernel.equivalent_power_w(fuel_w, -rate * energy_max, s)
            parts.append((cost, ok, feasible, soc_next, n_ratio))
        best, _ = kernel.select([p[0] for p in parts], [p[1] for p in parts], xp=XP)
        widths = np.cumsum([0] + [p[0].shape[1] for p in parts])

        def pick(i):
            """Field i of the chosen candidate of each pass."""
            out = 0.0
            for j in range(len(parts) - 1, -1, -1):
                column = jnp.clip(best - widths[j], 0, widths[j + 1] - widths[j] - 1)
                value = jnp.take_along_axis(parts[j][i], column[:, None], axis=1)[:, 0]
                out = value if j == len(parts) - 1 else jnp.where(best < widths[j + 1], value, out)
            return out

        stuck = ~(parts[0][1].any(axis=1) | parts[1][1].any(axis=1) | parts[2][1].any(axis=1))
        stuck = stuck & (stopped < 0)
        # the SOC bound of a stop, as exact.stop_details reports it
        any_feasible = jnp.stack([p[2].any(axis=1) for p in parts]).any(axis=0)
        below = (
            jnp.stack([jnp.all(jnp.where(p[2], p[3] < 0.0, True), axis=1) for p in parts]).all(
                axis=0
            )
            & any_feasible
        )
        above = (
            jnp.stack([jnp.all(jnp.where(p[2], p[3] > 1.0, True), axis=1) for p in parts]).all(
                axis=0
            )
            & any_feasible
        )
        bound = jnp.where(stuck, jnp.where(below, -1, jnp.where(above, 1, 0)), bound)
        stopped = jnp.where(stuck, k, stopped)
        live = stopped < 0
        soc = jnp.where(live, pick(3), soc)
        n_prev = jnp.where(live, pick(4), n_prev)
        # the index in the unpadded candidate table
        chosen = jnp.where(best < grid_size, best, best - grid_size + n_valid)
        return (soc, n_prev, stopped, bound), (jnp.where(live, chosen, -1), soc, n_prev)

    steps = jnp.arange(omega_c3.shape[0])
    initial = (
        jnp.full(batch, soc_initial),
        jnp.full(batch, jnp.nan),
        jnp.full(batch, -1, dtype=steps.dtype),
        jnp.zeros(batch, dtype=steps.dtype),
    )
    (_, _, stopped, bound), (choice, soc, n_chosen) = jax.lax.scan(
        body, initial, (omega_c3, torque_c3, dt_s, held_n, start, steps)
    )
    return choice.T, soc.T, n_chosen.T, stopped, bound


_passes_jit = jax.jit(_passes_impl, static_argnums=(0, 1))


def _padded_size(size: int) -> int:
    """The grid length a compiled pass is built for: the next multiple of 32 (the ratio
    grid's length varies with the design, through the points near N_en; one compilation
    then serves every design of a sweep)."""
    return 32 * (-(-size // 32))


def batched_passes(params: PSFHV, cycle, soc_initial: float, factors, grid) -> BatchedPasses:
    """ECMS passes (the exact method) from ``soc_initial`` [-] at every factor s [-] of
    ``factors`` at once, on the engine-on ratios ``grid`` [-]; float64."""
    model.check_supported(params)
    omega_wheel, torque_wheel, dt_s = wheel_inputs(params, cycle)
    factors = np.asarray(factors, dtype=float)
    grid = np.asarray(grid, dtype=float)
    size = _padded_size(grid.size)
    padded = np.concatenate([grid, np.full(size - grid.size, grid[-1])])
    valid = np.arange(size) < grid.size
    with jax.enable_x64(True):
        out = _passes_jit(
            model.static_base(params),
            size,
            model.design_vector(params),
            padded,
            valid,
            omega_wheel,
            torque_wheel,
            dt_s,
            float(soc_initial),
            factors,
        )
        choice, soc, n_ratio, stopped, bound = (np.asarray(a) for a in out)
    soc = np.concatenate([np.full((factors.size, 1), float(soc_initial)), soc], axis=1)
    return BatchedPasses(
        factors, choice.astype(int), soc, n_ratio, stopped.astype(int), bound.astype(int)
    )


def _errors(passes: BatchedPasses, soc_target: float) -> np.ndarray:
    """Final-SOC error [-] per pass, as the sequential tuner counts it: a pass stopped by an
    empty (full) flywheel ends at SOC 0 (1); other stops are nan."""
    bound_error = np.where(passes.soc_bound < 0, 0.0, 1.0) - soc_target
    at_bound = np.where(passes.soc_bound != 0, bound_error, np.nan)
    return np.where(passes.stopped_at >= 0, at_bound, passes.soc[:, -1] - soc_target)


def _inside(lo: float, hi: float, error_lo: float, error_hi: float, batch: int) -> np.ndarray:
    """``batch`` factors strictly inside (lo, hi), clustered around the secant root of the
    two errors (geometrically spaced, each step a quarter of the last): were the error
    linear in s, the root would be among them; it is a step function (E5), so they also
    reach out to the pair's ends."""
    root = lo - error_lo * (hi - lo) / (error_hi - error_lo)
    width = hi - lo
    half = (batch - 1) // 2
    offsets = width * 0.5 * 0.25 ** np.arange(half)
    points = np.concatenate([[root], root - offsets, root + offsets[: batch - 1 - half]])
    points = np.clip(points, lo + 1e-3 * width, hi - 1e-3 * width)
    return np.unique(points)


@dataclass
class BatchedSearch:
    """The outcome of :func:`find_factor_batched`."""

    s: float
    converged: bool
    message: str
    history: list  # (s, error) of every pass, in the order of the rounds
    rounds: int
    passes: BatchedPasses  # the round that holds ``s``
    index: int  # ``s``'s pass in it


def find_factor_batched(
    params: PSFHV,
    cycle,
    soc_initial: float,
    soc_target: float,
    grid,
    *,
    bracket: tuple[float, float],
    tol: float,
    limits: tuple[float, float],
    resolution: float,
    batch: int = BATCH,
    max_rounds: int = 12,
) -> BatchedSearch:
    """The s [-] in ``limits`` whose pass ends within ``tol`` of ``soc_target`` [-].

    Round 1 spans ``bracket`` widened to three times its width; while the errors do not
    change sign the span doubles towards the side that needs it (within ``limits``); then
    each round evaluates ``batch`` factors inside the neighbours whose errors change
    sign. The pass with the least |error| <= tol wins; when the bracket is narrower than
    ``resolution`` * s without one, the end whose SOC ends high is returned (as the
    sequential search does, for the regeneration trim).
    """
    lo, hi = bracket
    width = hi - lo
    lo, hi = max(lo - width, limits[0]), min(hi + width, limits[1])
    history = []
    factors_next = np.linspace(lo, hi, batch)
    for rounds in range(1, max_rounds + 1):
        factors = factors_next
        passes = batched_passes(params, cycle, soc_initial, factors, grid)
        errors = _errors(passes, soc_target)
        history.extend(zip(factors.tolist(), errors.tolist()))
        good = np.flatnonzero(np.abs(errors) <= tol)
        if good.size:
            i = int(good[np.argmin(np.abs(errors[good]))])
            return BatchedSearch(float(factors[i]), True, "", history, rounds, passes, i)
        finite = np.isfinite(errors)
        if not finite.any():
            return BatchedSearch(float(factors[0]), False, "infeasible", history, rounds, passes, 0)
        change = np.flatnonzero(finite[:-1] & finite[1:] & (errors[:-1] < 0) & (errors[1:] > 0))
        if change.size:
            i = int(change[0])
            if factors[i + 1] - factors[i] <= resolution * factors[i + 1]:
                return BatchedSearch(
                    float(factors[i + 1]),
                    False,
                    (
                        f"the final-SOC error jumps across +-{tol:g} near s = {factors[i + 1]:.6g} "
                        f"(from {errors[i + 1]:+.2e} to {errors[i]:+.2e})"
                    ),
                    history,
                    rounds,
                    passes,
                    i + 1,
                )
            factors_next = _inside(factors[i], factors[i + 1], errors[i], errors[i + 1], batch)
            continue
        lo, hi = factors[0], factors[-1]
        span = hi - lo
        # move outward, without the end already evaluated
        if np.nanmin(errors) > 0 and lo > limits[0]:
            factors_next = np.linspace(max(lo - 2.0 * span, limits[0]), lo, batch + 1)[:-1]
        elif np.nanmax(errors) < 0 and hi < limits[1]:
            factors_next = np.linspace(hi, min(hi + 2.0 * span, limits[1]), batch + 1)[1:]
        else:
            i = int(np.nanargmax(errors))
            return BatchedSearch(
                float(factors[i]),
                False,
                (
                    f"no bracket: the SOC error is {np.nanmin(errors):+.4f} .. "
                    f"{np.nanmax(errors):+.4f} for s in [{factors[0]:g}, {factors[-1]:g}] (s "
                    f"searched in [{limits[0]:g}, {limits[1]:g}]); the cycle cannot be driven "
                    "charge-sustaining"
                ),
                history,
                rounds,
                passes,
                i,
            )
    i = int(np.nanargmax(np.where(errors > 0, -errors, -np.inf)))
    return BatchedSearch(
        float(factors[i]),
        False,
        f"no s within {tol:g} after {max_rounds} rounds",
        history,
        max_rounds,
        passes,
        i,
    )
