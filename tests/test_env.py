"""psfhv_opt.env: the Gymnasium environment (extra ``gym``; CI installs it with the tests)."""

import math

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from psfhv_opt.env import PsfhvEnv, policy_controller  # noqa: E402
from psfhv_opt.strategies.controlled import MODES, run_controller  # noqa: E402


@pytest.fixture(scope="module")
def head(udds):
    return udds.head(60)


@pytest.mark.parametrize("action_mode", ["index", "continuous"])
def test_the_gymnasium_checker_passes(head, action_mode):
    env = PsfhvEnv(head, action_mode=action_mode)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert obs[2] == pytest.approx(0.6) and obs[3] == 0.0  # SOC, no previous ratio yet


def _episode(env, policy):
    obs, info = env.reset()
    total, done = 0.0, False
    while not done:
        obs, reward, done, truncated, info = env.step(policy(obs, info))
        assert not truncated
        total += reward
    return total, info


def rule_based(obs, info):
    """Engine off when braking or while the flywheel holds 0.15; else the least fuel that
    keeps the SOC up."""
    c = info["candidates"]
    off = np.flatnonzero(c["mode"] == MODES.index("engine_off"))
    if off.size and (obs[1] < 0 or obs[2] > 0.15):
        return int(off[0])
    keep = np.flatnonzero(c["soc_next"] >= obs[2])
    pool = keep if keep.size else np.arange(c["fuel_g"].size)
    return int(pool[np.argmin(c["fuel_g"][pool])])


def test_rewards_are_minus_fuel_and_the_terminal_soc_term(params, head):
    env = PsfhvEnv(head, terminal_soc_factor=2.8)
    total, info = _episode(env, rule_based)
    result = env.result()
    s = result.summary
    assert s["status"] == "ok" and "infeasible" not in info
    g_per_soc = params.flywheel.energy_max_j * 1e3 / params.fuel.lower_heating_value_j_per_kg
    expected = -s["fuel_g"] - 2.8 * (0.6 - s["soc_final"]) * g_per_soc
    assert total == pytest.approx(expected, rel=1e-9)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)


def test_an_action_is_an_index_into_the_admissible_set(head):
    env = PsfhvEnv(head)
    obs, info = env.reset()
    n = int(info["action_mask"].sum())
    assert 0 < n <= env.action_space.n and info["action_mask"][:n].all()
    # the action past the admissible ones wraps around: action n is candidate 0
    a = env.step(0)[4]
    env.reset()
    b = env.step(n)[4]
    assert a["fuel_g"] == b["fuel_g"] and a["mode"] == b["mode"]


def test_a_policy_scores_the_same_in_the_env_and_in_the_harness(params, head):
    env = PsfhvEnv(head)
    total, _ = _episode(env, rule_based)
    via_env = env.result().summary
    via_harness = run_controller(
        policy_controller(rule_based)(params), params, head, 0.6, name="rule"
    ).summary
    assert via_harness["fuel_g"] == pytest.approx(via_env["fuel_g"], rel=1e-12)
    assert via_harness["soc_final"] == pytest.approx(via_env["soc_final"], abs=1e-12)


def test_a_dead_end_ends_the_episode_with_the_penalty(params):
    from psfhv_opt.cycles import DriveCycle

    t = np.arange(0.0, 8.0)
    absurd = DriveCycle("absurd", t, np.array([0, 0, 8, 16, 24, 32, 32, 32.0]), np.zeros(8))
    env = PsfhvEnv(absurd, soc_initial=0.0, infeasible_penalty_g=500.0)
    total, info = _episode(env, lambda obs, info: 0)
    assert "infeasible" in info and total <= -500.0
    assert env.result().summary["status"] == "infeasible"


def test_bad_input(head):
    with pytest.raises(ValueError, match="action_mode"):
        PsfhvEnv(head, action_mode="box")
    with pytest.raises(ValueError, match="soc_initial"):
        PsfhvEnv(head, soc_initial=1.5)
    env = PsfhvEnv(head)
    with pytest.raises(ValueError, match="soc_initial"):
        env.reset(options={"soc": 0.5})
    assert math.isfinite(env.reset(options={"soc_initial": 0.2})[0][2])
