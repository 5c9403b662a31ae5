"""The arena as one Gymnasium vector env of all its units (RLlib's vector route): rows,
contexts, masks, rewards, the episode's end and Gymnasium's next-step reset. Plain Gymnasium: no Ray
needed."""

from __future__ import annotations

import numpy as np
import pytest

from arena import ArenaConfig, VectorArena
from selfplay.rllib_vector_env import ContextualArenaVector, make_vector_env

CONFIG = ArenaConfig(subrewards=("damage_to_units", "hp_healed"), max_steps=30)
OBS, W = 64, 66  # a row: obs[:64], w[64:66], the action mask[66:]


def _actions(env: ContextualArenaVector, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, env.single_action_space.nvec, size=(env.num_envs, 5))


def test_rows_are_units_with_their_w_and_reward_w_dot_phi() -> None:
    env = ContextualArenaVector(2, CONFIG, context="dirichlet")
    obs, _ = env.reset(seed=7)
    assert env.num_envs == 12 and env.observation_space.contains(obs)
    w = obs[:, OBS:W]
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-6)
    # A twin arena, seeded as the vector seeds its arenas, stepped with the same actions
    # and weights: the rewards are w . phi of the arena's own steps.
    twin = VectorArena(2, CONFIG, autoreset=False, weights=env.core.weights.copy())
    twin.reset(np.random.SeedSequence(7).spawn(2)[0])
    np.testing.assert_array_equal(twin.observe(), obs[:, :OBS])
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = _actions(env, rng)
        obs, rewards, term, trunc, _ = env.step(a)
        batch = twin.step(a)
        np.testing.assert_array_equal(rewards, batch.rewards)
        np.testing.assert_array_equal(obs[:, :OBS], batch.obs)
        np.testing.assert_array_equal(obs[:, W:], batch.action_mask.astype(np.float32))
        assert not term.any() and not trunc.any()  # a unit that dies stays a row


def test_episodes_end_together_then_restart_on_the_next_step_with_new_w() -> None:
    env = ContextualArenaVector(2, CONFIG)
    obs, _ = env.reset(seed=1)
    first_w = obs[:, OBS:W].copy()
    rng = np.random.default_rng(1)
    for t in range(CONFIG.max_steps):
        obs, rewards, term, trunc, _ = env.step(_actions(env, rng))
        assert (term.any() or trunc.any()) == (t == CONFIG.max_steps - 1)
    alive = env.core.alive
    np.testing.assert_array_equal(term, ~alive)  # the dead end terminated, the rest truncated
    np.testing.assert_array_equal(trunc, alive)
    last = obs.copy()
    # Gymnasium's NEXT_STEP: this step's actions are ignored; it starts the next episodes.
    obs, rewards, term, trunc, _ = env.step(_actions(env, rng))
    assert not rewards.any() and not term.any() and not trunc.any()
    assert np.all(env.core.state.t == 0)
    assert not np.array_equal(obs[:, :OBS], last[:, :OBS])
    assert not np.array_equal(obs[:, OBS:W], first_w)  # fresh contexts
    env.step(_actions(env, rng))
    assert np.all(env.core.state.t == 1)


def test_the_same_seed_gives_the_same_rows() -> None:
    runs = []
    for _ in range(2):
        env = ContextualArenaVector(1, CONFIG, context="dirichlet")
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(3)
        seen = [obs]
        for _ in range(CONFIG.max_steps + 3):
            seen.append(env.step(_actions(env, rng))[0])
        runs.append(np.stack(seen))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_entry_point_refuses_a_row_count_that_is_not_whole_arenas() -> None:
    cfg = {"arena_config": CONFIG.to_dict(), "context": "one_hot", "seed": 0}
    assert make_vector_env({**cfg, "num_envs": 12}).num_envs == 12
    with pytest.raises(ValueError, match="multiple of the arena's 6 units"):
        make_vector_env({**cfg, "num_envs": 8})
