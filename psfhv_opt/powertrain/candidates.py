"""The candidate set of one step, and the mode dispatch, written once.

Every optimiser of the package chooses among the same candidates per step (ECMS, every DP
builder, the compiled path), and the replay evaluates the chosen one with the same
dispatch:

* **engine on** at each CVT ratio of ``ratio_nodes`` (R columns), the flywheel free: at
  the speed of its SOC, or, at rest (SOC <= :data:`~psfhv_opt.powertrain.held.SOC_REST`),
  at the mean speed of a start from rest per ratio
  (:func:`~psfhv_opt.powertrain.engine_on.omega_c2_from_rest_rad_s`; nan where no start
  is consistent: infeasible);
* **engine off** with the flywheel taking all of a braking torque (regen share 1) or
  none of it (0): the next two columns (:data:`REGEN_FRACTIONS`);
* **engine on, flywheel held** at the engine speeds ``held_speeds_rad_s`` (H columns,
  their N per step from :func:`~psfhv_opt.powertrain.held.held_ratio`), entered by the
  flywheel brake where it can stop the rotor: the last columns.

:class:`CandidateSet` evaluates them on any array namespace ``xp`` (numpy, JAX) as three
parts or as one (..., R + 2 + H) table, has lean numpy forms for the optimisers' hot
paths (the same bodies), and decodes a chosen column into (engine on, N, regen share,
held). :func:`free_flywheel_speed` (free at its SOC, or started from rest) and
:func:`decision_rates` (one decision per step, the replay) are the dispatch the set and
:func:`~psfhv_opt.powertrain.modes.evaluate` share; a new mode is one edit here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psfhv_opt.backend import NUMPY
from psfhv_opt.params import PSFHV
from psfhv_opt.powertrain.demand import omega_c2_rad_s_from_soc
from psfhv_opt.powertrain.engine_off import engine_off_rates
from psfhv_opt.powertrain.engine_on import (
    engine_on_fuel_bound,
    engine_on_rates,
    engine_on_rates_feasible,
    omega_c2_from_rest_rad_s,
)
from psfhv_opt.powertrain.held import (
    HELD_SPEED_POINTS,
    SOC_REST,
    flywheel_brake,
    held_engine_speeds_rad_s,
    held_rates_feasible,
    held_ratio,
)

__all__ = ["REGEN_FRACTIONS", "CandidateSet", "Part", "free_flywheel_speed", "decision_rates"]

#: Regeneration shares [-] of the two engine-off candidates, in column order.
REGEN_FRACTIONS = np.array([1.0, 0.0])


def free_flywheel_speed(params: PSFHV, soc, omega_start_rad_s=None, *, xp=NUMPY):
    """Carrier-2 speed [rad/s] of an engine-on candidate with the flywheel free at SOC [-],
    and whether that state is consistent: the speed of the SOC, or where the flywheel is
    at rest (SOC <= SOC_REST) the start from rest ``omega_start_rad_s`` [rad/s] (None: no
    flywheel at rest among ``soc``). Where no start is consistent (the start is nan),
    ``consistent`` is False, and the speed is nan in numpy (every evaluation at it is
    infeasible, and the replay's report says why) and 0 when traced: XLA may compute a
    mask more than once with different rounding inside its fusions, so every consumer of
    a traced evaluation reads this mask, taken from an input, and the values stay finite.

    numpy returns the SOC's speed alone (and True) when no SOC is at rest."""
    omega_c2 = omega_c2_rad_s_from_soc(params, soc, xp=xp)
    if omega_start_rad_s is None:
        return omega_c2, True
    from_rest = soc <= SOC_REST
    if xp.is_numpy and not np.any(from_rest):
        return omega_c2, True
    consistent = omega_start_rad_s == omega_start_rad_s
    start = omega_start_rad_s if xp.is_numpy else xp.where(consistent, omega_start_rad_s, 0.0)
    return xp.where(from_rest, start, omega_c2), xp.logical_or(soc > SOC_REST, consistent)


@dataclass(frozen=True)
class Part:
    """One part of a step's candidates (engine on, engine off or held), broadcast to
    (..., columns): fuel rate [g/s], SOC rate [1/s], feasible, CVT ratio N [-]."""

    fuel_rate_g_s: object
    soc_rate_per_s: object
    feasible: object
    n_ratio: object


@dataclass(frozen=True)
class CandidateSet:
    """The candidates of a step: engine on at ``ratio_nodes`` (R,) [-], engine off at
    :data:`REGEN_FRACTIONS`, held at ``held_speeds_rad_s`` (H,) [rad/s], in this column
    order. The nodes may be traced arrays (the compiled paths build the set inside
    ``jax.jit``). Decoding needs the ratio nodes only (``held_speeds_rad_s`` None)."""

    ratio_nodes: object
    held_speeds_rad_s: object = None

    @classmethod
    def for_ratios(
        cls, params: PSFHV, ratio_nodes, held_points: int = HELD_SPEED_POINTS
    ) -> "CandidateSet":
        """The set on the engine-on ratios ``ratio_nodes`` [-] with the held candidates at
        :func:`~psfhv_opt.powertrain.held.held_engine_speeds_rad_s`."""
        return cls(ratio_nodes, held_engine_speeds_rad_s(params, held_points))

    # -- layout ---------------------------------------------------------------------------

    @property
    def n_on(self) -> int:
        return int(np.shape(self.ratio_nodes)[-1])

    @property
    def n_off(self) -> int:
        return int(REGEN_FRACTIONS.size)

    @property
    def n_held(self) -> int:
        return int(np.shape(self.held_speeds_rad_s)[-1])

    @property
    def size(self) -> int:
        """Candidates per step, R + 2 + H."""
        return self.n_on + self.n_off + self.n_held

    @property
    def off_start(self) -> int:
        return self.n_on

    @property
    def held_start(self) -> int:
        return self.n_on + self.n_off

    def is_held(self, choice):
        """Whether each column index is a held candidate (numpy)."""
        return np.asarray(choice, dtype=int) >= self.held_start

    def decode(self, choice, held_n=None):
        """Column indices -> (engine_on, n_ratio [-], regen share [-], held) per entry
        (numpy): engine_on includes the held columns; n_ratio is nan where the engine is
        off and the held ratio where the flywheel is held (``held_n`` (..., H), the
        step's :meth:`held_ratios`, needed when a held column is chosen); the regen share
        is 1 where the engine runs."""
        choice = np.asarray(choice, dtype=int)
        ratio = np.asarray(self.ratio_nodes)
        free_on = choice < self.n_on
        held = self.is_held(choice)
        n_ratio = np.where(free_on, ratio[np.clip(choice, 0, self.n_on - 1)], np.nan)
        if held.any():
            if held_n is None:
                raise ValueError("decode: a held column was chosen; pass held_n (held_ratios)")
            column = np.clip(choice - self.held_start, 0, np.shape(held_n)[-1] - 1)
            held_n = np.broadcast_to(held_n, choice.shape + np.shape(held_n)[-1:])
            n_ratio = np.where(
                held, np.take_along_axis(held_n, column[..., None], -1)[..., 0], n_ratio
            )
        engine_on = free_on | held
        regen = np.where(
            engine_on, 1.0, REGEN_FRACTIONS[np.clip(choice - self.off_start, 0, self.n_off - 1)]
        )
        return engine_on, n_ratio, regen, held

    # -- per-step inputs ------------------------------------------------------------------

    def held_ratios(self, params: PSFHV, omega_c3_rad_s, *, xp=NUMPY):
        """The held candidates' CVT ratios N [-] at carrier-3 speeds [rad/s] (a scalar, or
        an array with a trailing axis of length 1): shape (H,) or (..., H)."""
        return held_ratio(params, omega_c3_rad_s, self.held_speeds_rad_s, xp=xp)

    def start_speeds(self, params: PSFHV, omega_c3_rad_s, torque_c3_nm, dt_s, *, xp=NUMPY):
        """Carrier-2 speed [rad/s] of a free flywheel started from rest at each ratio
        node (..., R), for a demand of scalars or (..., 1) columns (nan where no start is
        consistent). Evaluated in float64: its root test needs it (numpy: whatever the
        nodes' dtype)."""
        ratio = np.asarray(self.ratio_nodes, dtype=np.float64) if xp.is_numpy else self.ratio_nodes
        return omega_c2_from_rest_rad_s(params, omega_c3_rad_s, torque_c3_nm, ratio, dt_s, xp=xp)

    # -- evaluation on any namespace -------------------------------------------------------

    def engine_on(
        self, params: PSFHV, omega_c3_rad_s, torque_c3_nm, soc, omega_start=None, *, xp=NUMPY
    ) -> Part:
        """The engine-on part at SOC [-] (scalar or (..., 1)), the flywheel free
        (:func:`free_flywheel_speed`; ``omega_start`` (..., R) from :meth:`start_speeds`
        where a SOC may be at rest): the lean evaluation (the values of the full one)."""
        omega_c2, consistent = free_flywheel_speed(params, soc, omega_start, xp=xp)
        on = engine_on_rates(
            params, omega_c3_rad_s, torque_c3_nm, omega_c2, self.ratio_nodes, xp=xp
        )
        feasible = (
            on["feasible"] if consistent is True else xp.logical_and(on["feasible"], consistent)
        )
        return Part(on["fuel_rate_g_s"], on["soc_rate_per_s"], feasible, self.ratio_nodes)

    def engine_off(self, params: PSFHV, omega_c3_rad_s, torque_c3_nm, soc, *, xp=NUMPY) -> Part:
        """The engine-off part at SOC [-] (no fuel: zeros; N is the kinematic one), in the
        precision of ``soc``."""
        omega_c2 = omega_c2_rad_s_from_soc(params, soc, xp=xp)
        regen = xp.asarray(REGEN_FRACTIONS, dtype=getattr(soc, "dtype", None))
        off = engine_off_rates(params, omega_c3_rad_s, torque_c3_nm, omega_c2, regen, xp=xp)
        rate = off["soc_rate_per_s"]
        return Part(xp.zeros_like(rate), rate, off["feasible"], off["n_ratio"])

    def held(
        self, params: PSFHV, omega_c3_rad_s, torque_c3_nm, soc, dt_s, held_n=None, *, xp=NUMPY
    ) -> Part:
        """The held part at SOC [-] over ``dt_s`` [s], at the held ratios ``held_n``
        (default :meth:`held_ratios` of the demand): the engine with carrier 2 at rest
        (its fuel does not depend on the SOC) and the flywheel brake stopping the rotor
        from the SOC (:func:`~psfhv_opt.powertrain.held.flywheel_brake`)."""
        held_n = self.held_ratios(params, omega_c3_rad_s, xp=xp) if held_n is None else held_n
        fuel_rate, soc_rate, engine_ok = self.held_engine(
            params, omega_c3_rad_s, torque_c3_nm, held_n, xp=xp
        )
        brake_ok, brake_rate = flywheel_brake(params, soc, dt_s, xp=xp)
        return Part(fuel_rate, soc_rate - brake_rate, xp.logical_and(engine_ok, brake_ok), held_n)

    def held_engine(self, params: PSFHV, omega_c3_rad_s, torque_c3_nm, held_n, *, xp=NUMPY):
        """The engine side of the held candidates, the same from every SOC (carrier 2 at
        rest): (fuel rate [g/s], SOC rate [1/s] without the brake, feasible), (..., H)."""
        zero = 0.0 * omega_c3_rad_s
        on = engine_on_rates(params, omega_c3_rad_s, torque_c3_nm, zero, held_n, xp=xp)
        return on["fuel_rate_g_s"], on["soc_rate_per_s"], on["feasible"]

    def evaluate(
        self,
        params: PSFHV,
        omega_c3_rad_s,
        torque_c3_nm,
        dt_s,
        soc,
        *,
        held_n=None,
        omega_start=None,
        xp=NUMPY,
    ) -> tuple[Part, Part, Part]:
        """The three parts (engine on, engine off, held) at SOC [-]: demand scalars or
        (..., 1) columns, ``soc`` a scalar or (..., 1). ``omega_start`` (..., R): the
        starts from rest (numpy computes them where a SOC is at rest; traced callers
        pass them, evaluated in float64)."""
        if omega_start is None and (not xp.is_numpy or np.any(np.asarray(soc) <= SOC_REST)):
            omega_start = self.start_speeds(params, omega_c3_rad_s, torque_c3_nm, dt_s, xp=xp)
        return (
            self.engine_on(params, omega_c3_rad_s, torque_c3_nm, soc, omega_start, xp=xp),
            self.engine_off(params, omega_c3_rad_s, torque_c3_nm, soc, xp=xp),
            self.held(params, omega_c3_rad_s, torque_c3_nm, soc, dt_s, held_n, xp=xp),
        )

    def table(self, parts, shape, *, concatenate=np.concatenate, broadcast=np.broadcast_to):
        """The parts as one table per field, (*shape, R + 2 + H): (fuel rate [g/s], SOC rate
        [1/s], feasible, N [-]); ``concatenate``/``broadcast`` of the namespace's arrays."""
        widths = (self.n_on, self.n_off, self.n_held)
        return tuple(
            concatenate(
                [
                    broadcast(getattr(part, name), tuple(shape) + (width,))
                    for part, width in zip(parts, widths)
                ],
                axis=-1,
            )
            for name in ("fuel_rate_g_s", "soc_rate_per_s", "feasible", "n_ratio")
        )

    # -- lean numpy forms -----------------------------------------------------------------

    def engine_on_feasible(
        self,
        params: PSFHV,
        omega_c3_rad_s,
        torque_c3_nm,
        soc,
        omega_start=None,
        dtype=None,
        candidates=None,
    ):
        """The feasible engine-on candidates on the (S, R) grid of SOC rows ``soc`` (S, 1)
        [-] (numpy): ``(index, fuel_rate_g_s, soc_rate_per_s)``, the ascending flat
        indices and their rates, with the values of :meth:`engine_on`
        (:func:`~psfhv_opt.powertrain.engine_on.engine_on_rates_feasible` on the rows at
        their SOC's speed, and again on the rows at rest at their starts from rest
        ``omega_start`` (rows at rest, R), computed where not given). The demand is the
        step's scalars or (S, 1) columns; ``dtype`` the working precision (default that
        of ``soc``). ``candidates``: ascending flat indices into the (S, R) grid, the
        only candidates of the rows not at rest to evaluate (:meth:`engine_on_bound`
        rules the others out); the rows at rest are evaluated whole."""
        soc = np.asarray(soc)
        dtype = soc.dtype if dtype is None else dtype
        ratio = np.asarray(self.ratio_nodes).astype(dtype, copy=False)
        omega_c2 = omega_c2_rad_s_from_soc(params, soc.astype(dtype, copy=False))
        index, fuel_rate, soc_rate = engine_on_rates_feasible(
            params, omega_c3_rad_s, torque_c3_nm, omega_c2, ratio, candidates
        )
        rest = np.flatnonzero(soc[:, 0] <= SOC_REST)
        if not rest.size:
            return index, fuel_rate, soc_rate
        r = ratio.size
        row = lambda a: a if np.ndim(a) == 0 else np.asarray(a)[rest]  # noqa: E731
        if omega_start is None:
            raise ValueError("engine_on_feasible: SOC rows at rest need omega_start")
        index_rest, fuel_rest, rate_rest = engine_on_rates_feasible(
            params,
            row(omega_c3_rad_s),
            row(torque_c3_nm),
            np.asarray(omega_start).astype(dtype, copy=False),
            ratio,
        )
        index_rest = rest[index_rest // r] * r + index_rest % r
        moving = ~np.isin(index // r, rest)
        index = np.concatenate([index_rest, index[moving]])
        fuel_rate = np.concatenate([fuel_rest, fuel_rate[moving]])
        soc_rate = np.concatenate([rate_rest, soc_rate[moving]])
        if rest[-1] != rest.size - 1:  # the rows at rest are not the leading ones
            order = np.argsort(index, kind="stable")
            index, fuel_rate, soc_rate = index[order], fuel_rate[order], soc_rate[order]
        return index, fuel_rate, soc_rate

    def engine_on_bound(
        self, params: PSFHV, omega_c3_rad_s, torque_c3_nm, soc, dtype=None, *, xp=NUMPY
    ):
        """For a step that does not brake: the engine-on candidates' SOC rate [1/s] (the
        values of :meth:`engine_on_feasible`) and a lower bound of their fuel rate [g/s]
        (+inf where infeasible by the engine speed) on the (S, R) grid of SOC rows ``soc``
        (S, 1) [-] with the flywheel free at the SOC's speed, from the lever alone
        (:func:`~psfhv_opt.powertrain.engine_on.engine_on_fuel_bound`; numpy, or traced
        with the set's ratio nodes of any shape broadcasting with ``soc``); None where no
        bound holds. A candidate whose bound plus cost-to-go exceeds a total reached
        already cannot be a node's best: the DP evaluates only the others."""
        if not xp.is_numpy:
            omega_c2 = omega_c2_rad_s_from_soc(params, soc, xp=xp)
            return engine_on_fuel_bound(
                params, omega_c3_rad_s, torque_c3_nm, omega_c2, self.ratio_nodes, xp=xp
            )
        soc = np.asarray(soc)
        dtype = soc.dtype if dtype is None else dtype
        ratio = np.asarray(self.ratio_nodes).astype(dtype, copy=False)
        omega_c2 = omega_c2_rad_s_from_soc(params, soc.astype(dtype, copy=False))
        return engine_on_fuel_bound(params, omega_c3_rad_s, torque_c3_nm, omega_c2, ratio)

    def held_feasible(self, params: PSFHV, omega_c3_rad_s, torque_c3_nm, held_n, soc, dt_s):
        """The feasible held candidates on the (S, H) grid of SOC rows ``soc`` (S, 1) [-] at
        the held ratios ``held_n`` (S, H) (numpy): ``(index, fuel_rate_g_s,
        soc_rate_per_s)``, the values of :meth:`held`
        (:func:`~psfhv_opt.powertrain.held.held_rates_feasible`)."""
        return held_rates_feasible(params, omega_c3_rad_s, torque_c3_nm, held_n, soc, dt_s)


def decision_rates(
    params: PSFHV, omega_c3_rad_s, torque_c3_nm, dt_s, soc, engine_on, n_ratio, regen_fraction, held
):
    """SOC rate [1/s] and feasibility of one decision per entry (numpy, broadcasting):
    engine on at N with the flywheel free (:func:`free_flywheel_speed`), engine off at the
    regen share, or held (``held``, the engine on); the lean values of
    :func:`~psfhv_opt.powertrain.modes.evaluate`."""
    held = np.asarray(held, dtype=bool)
    omega_c2 = omega_c2_rad_s_from_soc(params, soc)
    from_rest = np.asarray(engine_on, dtype=bool) & ~held & (soc <= SOC_REST)
    start = (
        omega_c2_from_rest_rad_s(params, omega_c3_rad_s, torque_c3_nm, n_ratio, dt_s)
        if from_rest.any()
        else None
    )
    omega_c2_on, consistent = free_flywheel_speed(params, soc, start)
    on = engine_on_rates(params, omega_c3_rad_s, torque_c3_nm, omega_c2_on, n_ratio)
    off = engine_off_rates(params, omega_c3_rad_s, torque_c3_nm, omega_c2, regen_fraction)
    rate = np.where(engine_on, on["soc_rate_per_s"], off["soc_rate_per_s"])
    feasible = np.where(engine_on, on["feasible"] & consistent, off["feasible"])
    if held.any():
        kept = engine_on_rates(params, omega_c3_rad_s, torque_c3_nm, 0.0 * omega_c2, n_ratio)
        brake_ok, brake_rate = flywheel_brake(params, soc, dt_s)
        rate = np.where(held, kept["soc_rate_per_s"] - brake_rate, rate)
        feasible = np.where(held, kept["feasible"] & brake_ok, feasible)
    return rate, feasible
