"""A Gymnasium environment of the PS-FHV driving a cycle (the optional extra ``gym``:
``pip install "psfhv-opt[gym]"``).

One episode drives one cycle from ``soc_initial``, one 1 s step of the backward model per
``step``, on the candidates and the model of every strategy here (the controlled pass,
:mod:`psfhv_opt.strategies.controlled`; the harness of ``psfhv-opt benchmark``).

**Observation** (``Box``, float32, 5 values): the step's mean speed [m/s] (0..70), its
acceleration [m/s^2] (-10..10), the flywheel SOC at its start [-] (0..1), the CVT ratio of
the previous step [-] (0 before the first step; 0..n_max) and the time at its start [s]
(0..the cycle's duration). The step's demand (speed and acceleration) is known when the
step is decided, as in the harness's protocol; nothing of the cycle ahead is.

**Actions** (``action_mode``):

* ``"index"`` (default): ``Discrete(M)``, M the size of the full candidate set (engine on
  at every ratio, engine off with regen share 1 and 0, held at every engine speed). Action
  ``a`` applies the admissible candidate number ``a mod n`` (n admissible candidates at
  this step, in the set's column order), so every action is valid; ``info["action_mask"]``
  marks the first n actions (a masked policy picks among them without repeats) and
  ``info["candidates"]`` lists them (a dict of arrays, the fields of
  :class:`~psfhv_opt.strategies.controlled.Candidates`: ``mode`` as an index into
  :data:`~psfhv_opt.strategies.controlled.MODES` (0 engine on, 1 engine off, 2 held),
  ``n_ratio``, ``regen_fraction``, ``fuel_g`` over the step, ``soc_next``, ...).
* ``"continuous"``: ``Box([-1, -1], [1, 1])``, a CVT ratio (-1 at n_min, 1 at n_max,
  linear between) and an engine switch (on where >= 0). It applies the admissible
  candidate of that kind (engine on: free or held; engine off) nearest to the ratio; if
  the kind has none, the nearest of the other.

**Reward**: -fuel [g] over the step. At the last step the terminal term
-s_T (SOC_0 - SOC_end) E_max / LHV [g] is added (``terminal_soc_factor`` s_T, default 2.8,
the design law's s0: a deficit is charged, and a surplus credited, at that factor). An
episode whose next step has no admissible candidate ends there (``terminated``) with
``-infeasible_penalty_g`` and ``info["infeasible"]`` naming the step and the cause.

:meth:`PsfhvEnv.result` replays the episode's decisions (the Result of every strategy), and
:func:`policy_controller` turns a policy ``policy(obs, info) -> action`` into a controller
of the harness, so a policy is scored against DP with ``psfhv-opt benchmark``'s loop.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - the extra is installed in CI
    raise ImportError("psfhv_opt.env needs gymnasium: pip install 'psfhv-opt[gym]'") from exc

from psfhv_opt.cycles import DriveCycle, load_cycle
from psfhv_opt.params import PSFHV, default_params
from psfhv_opt.powertrain import HELD_SPEED_POINTS
from psfhv_opt.result import Result
from psfhv_opt.strategies import ecms
from psfhv_opt.strategies.controlled import MODES, Candidates, StepCandidateSet, StepState
from psfhv_opt.strategies.ecms.candidates import held_ratios
from psfhv_opt.strategies.ecms.exact import stop_details
from psfhv_opt.strategies.ecms.passes import EcmsPass

__all__ = [
    "PsfhvEnv",
    "ACTION_MODES",
    "observation",
    "candidates_info",
    "action_to_index",
    "policy_controller",
    "TERMINAL_SOC_FACTOR",
    "INFEASIBLE_PENALTY_G",
]

ACTION_MODES = ("index", "continuous")
#: s_T [-] of the terminal SOC term (the design law's s0).
TERMINAL_SOC_FACTOR = 2.8
#: [g] charged when the episode reaches a step with no admissible candidate.
INFEASIBLE_PENALTY_G = 1000.0
_SPEED_MAX_MPS, _ACCEL_MAX_MPS2 = 70.0, 10.0


def observation(state: StepState, t_max_s: float, n_max: float) -> np.ndarray:
    """The observation of a step (module docstring), clipped into its box (float32)."""
    n_prev = 0.0 if not math.isfinite(state.n_prev) else state.n_prev
    obs = np.array([state.speed_mps, state.accel_mps2, state.soc, n_prev, state.time_s])
    low = np.array([0.0, -_ACCEL_MAX_MPS2, 0.0, 0.0, 0.0])
    high = np.array([_SPEED_MAX_MPS, _ACCEL_MAX_MPS2, 1.0, n_max, t_max_s])
    return np.clip(obs, low, high).astype(np.float32)


def candidates_info(candidates: Candidates) -> dict:
    """``info["candidates"]``: the fields as arrays, ``mode`` as an index into MODES."""
    out = candidates.as_dict()
    out["mode"] = np.array([MODES.index(m) for m in candidates.mode], dtype=np.int64)
    return out


def action_to_index(
    action, candidates: Candidates, action_mode: str, ratio_range: tuple[float, float] = (0.5, 2.5)
) -> int:
    """The admissible candidate an action applies (module docstring); ``ratio_range`` is
    the design's (n_min, n_max) [-]."""
    n = candidates.size
    if action_mode == "index":
        return int(np.asarray(action).item()) % n
    x, switch = (float(v) for v in np.asarray(action, dtype=float).ravel()[:2])
    lo, hi = ratio_range
    ratio = lo + 0.5 * (min(max(x, -1.0), 1.0) + 1.0) * (hi - lo)
    on = candidates.engine_on
    kind = on if switch >= 0.0 else ~on
    pool = np.flatnonzero(kind) if kind.any() else np.arange(n)
    return int(pool[np.argmin(np.abs(candidates.n_ratio[pool] - ratio))])


class PsfhvEnv(gym.Env):
    """The PS-FHV on one cycle (module docstring). ``cycle`` is a built-in name, a CSV
    path or a :class:`~psfhv_opt.cycles.DriveCycle`; ``params`` the design (default the
    paper's). ``reset(options={"soc_initial": x})`` starts an episode from another SOC."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        cycle: str | DriveCycle = "UDDS",
        params: PSFHV | None = None,
        soc_initial: float = 0.6,
        action_mode: str = "index",
        terminal_soc_factor: float = TERMINAL_SOC_FACTOR,
        infeasible_penalty_g: float = INFEASIBLE_PENALTY_G,
        ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
    ) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(
                f"action_mode = {action_mode!r}: allowed values are " + ", ".join(ACTION_MODES)
            )
        self._check_soc(soc_initial)
        for name, value in (
            ("terminal_soc_factor", terminal_soc_factor),
            ("infeasible_penalty_g", infeasible_penalty_g),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r}: must be a finite number >= 0")
        self.cycle = cycle if isinstance(cycle, DriveCycle) else load_cycle(cycle)
        self.params = default_params() if params is None else params
        self.soc_initial, self.action_mode = float(soc_initial), action_mode
        self.terminal_soc_factor = float(terminal_soc_factor)
        self.infeasible_penalty_g = float(infeasible_penalty_g)
        self.ratio_points = int(ratio_points)
        self._steps = StepCandidateSet(self.params, self.cycle, ratio_points)
        d = self.params.design
        self._t_max = float(self.cycle.time_s[-1])
        self.observation_space = spaces.Box(
            low=np.array([0.0, -_ACCEL_MAX_MPS2, 0.0, 0.0, 0.0], dtype=np.float32),
            high=np.array(
                [_SPEED_MAX_MPS, _ACCEL_MAX_MPS2, 1.0, d.n_max, self._t_max], dtype=np.float32
            ),
            dtype=np.float32,
        )
        self.n_candidates = int(self._steps.mode.size)
        if action_mode == "index":
            self.action_space = spaces.Discrete(self.n_candidates)
        else:
            self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self._g_per_soc = (
            self.params.flywheel.energy_max_j * 1e3 / self.params.fuel.lower_heating_value_j_per_kg
        )
        self._begin(self.soc_initial)

    @staticmethod
    def _check_soc(soc) -> None:
        if isinstance(soc, bool) or not (isinstance(soc, (int, float)) and 0.0 <= soc <= 1.0):
            raise ValueError(f"soc_initial = {soc!r}: allowed range is [0, 1]")

    def _begin(self, soc: float) -> None:
        n = self._steps.n_steps
        self._k, self._n_prev, self._soc0 = 0, math.nan, float(soc)
        self._choice = np.full(n, -1, dtype=int)
        self._soc = np.full(n + 1, np.nan)
        self._soc[0] = soc
        self._stopped, self._reason = -1, ""
        self._candidates = self._steps.at(0, soc, math.nan)

    def _info(self) -> dict:
        c = self._candidates
        mask = np.zeros(self.n_candidates, dtype=np.int8)
        mask[: c.size] = 1
        return {
            "step": self._k,
            "candidates": candidates_info(c),
            "action_mask": mask,
            "soc": float(self._soc[self._k]),
        }

    def _observation(self) -> np.ndarray:
        state = self._steps.state(
            min(self._k, self._steps.n_steps - 1), self._soc[self._k], self._n_prev
        )
        return observation(state, self._t_max, self.params.design.n_max)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start the cycle again (the cycle and the model are deterministic: ``seed`` only
        seeds ``np_random``); ``options`` may set ``soc_initial``."""
        super().reset(seed=seed)
        soc = self.soc_initial
        if options:
            unknown = sorted(set(options) - {"soc_initial"})
            if unknown:
                raise ValueError(f"reset options {unknown}: allowed key is soc_initial")
            soc = options.get("soc_initial", soc)
            self._check_soc(soc)
        self._begin(float(soc))
        if self._candidates.size == 0:
            self._stop()
        return self._observation(), self._info()

    def _stop(self) -> None:
        k = self._k
        self._stopped = k
        self._reason, _ = stop_details(
            self.params, self._steps.demand, k, self._soc[k], self._n_prev, self._steps.grid
        )

    def step(self, action):
        if self._k >= self._steps.n_steps or self._stopped >= 0:
            raise RuntimeError("the episode has ended: call reset()")
        c = self._candidates
        d = self.params.design
        i = action_to_index(action, c, self.action_mode, (d.n_min, d.n_max))
        k = self._k
        self._choice[k] = c.column[i]
        self._soc[k + 1] = c.soc_next[i]
        self._n_prev = float(c.n_ratio[i])
        reward = -float(c.fuel_g[i])
        info_step = {
            "fuel_g": float(c.fuel_g[i]),
            "mode": str(c.mode[i]),
            "n_ratio": float(c.n_ratio[i]),
        }
        self._k += 1
        terminated = False
        if self._k == self._steps.n_steps:
            terminated = True
            deficit = self._soc0 - float(self._soc[self._k])
            reward -= self.terminal_soc_factor * deficit * self._g_per_soc
            self._candidates = Candidates(*(np.empty(0),) * 8)
        else:
            self._candidates = self._steps.at(self._k, self._soc[self._k], self._n_prev)
            if self._candidates.size == 0:
                self._stop()
                terminated = True
                reward -= self.infeasible_penalty_g
        info = {**self._info(), **info_step}
        if self._stopped >= 0:
            t = self.cycle.time_s[self._stopped]
            info["infeasible"] = f"step {self._stopped} (t = {t:g} s): {self._reason}"
        return self._observation(), reward, terminated, False, info

    def result(self, strategy: str = "gym-episode") -> Result:
        """The episode's decisions so far replayed through the model (the Result of every
        strategy: fuel, SOC, energy closure); ``infeasible`` if it stopped."""
        n = self._steps.n_steps
        stopped = self._stopped if self._stopped >= 0 else (-1 if self._k == n else self._k)
        chosen = EcmsPass(
            math.nan,
            self._steps.grid,
            self._choice,
            self._soc,
            np.full(n, math.nan),
            stopped_at=stopped,
            reason=self._reason or "the episode has not reached this step",
            held_n=held_ratios(self.params, self._steps.demand, np.arange(n)),
        )
        return ecms.pass_result(
            self.params,
            self.cycle,
            chosen,
            self._soc0,
            strategy=strategy,
            soc_trajectory=self._soc if chosen.ok else None,
        )


class _PolicyController:
    """A policy(obs, info) -> action as a controller of the harness."""

    def __init__(
        self, policy, params: PSFHV, action_mode: str, t_max_s: float, n_candidates: int
    ) -> None:
        self.policy, self.params, self.action_mode = policy, params, action_mode
        self.t_max_s, self.n_candidates = t_max_s, n_candidates

    def choose(self, state: StepState, candidates: Candidates) -> int:
        mask = np.zeros(self.n_candidates, dtype=np.int8)
        mask[: candidates.size] = 1
        info = {
            "step": state.step,
            "candidates": candidates_info(candidates),
            "action_mask": mask,
            "soc": state.soc,
        }
        obs = observation(state, self.t_max_s, self.params.design.n_max)
        d = self.params.design
        return action_to_index(
            self.policy(obs, info), candidates, self.action_mode, (d.n_min, d.n_max)
        )


def policy_controller(
    policy,
    action_mode: str = "index",
    t_max_s: float = 1e5,
    ratio_points: int = ecms.DEFAULT_RATIO_POINTS,
):
    """A harness factory ``factory(params)`` that runs ``policy(obs, info) -> action`` as
    the environment would (the same observation, candidates and action mapping; the time
    is clipped at ``t_max_s`` [s])."""
    if action_mode not in ACTION_MODES:
        raise ValueError(
            f"action_mode = {action_mode!r}: allowed values are " + ", ".join(ACTION_MODES)
        )

    def factory(params: PSFHV) -> _PolicyController:
        size = ecms.ratio_grid(params, ratio_points).size + 2 + HELD_SPEED_POINTS
        return _PolicyController(policy, params, action_mode, t_max_s, size)

    return factory
