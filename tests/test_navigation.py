"""Tests of the m-D navigation task (arena/navigation.py)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from arena.navigation import (
    NavConfig,
    NavigationEnv,
    VectorNavigation,
    env_seeds,
    goal_candidates,
    goal_positions,
    min_pairwise_distance,
    optimal_position,
)
from arena.protocol import BatchedEnv

SMALL = NavConfig(dims=3, num_goals=3, max_steps=12)


def random_actions(rng: np.random.Generator, n: int, nvec: np.ndarray) -> np.ndarray:
    return np.stack([rng.integers(0, k, n) for k in nvec], axis=-1)


@pytest.mark.parametrize(("k", "m"), [(1, 2), (2, 2), (3, 5), (7, 5), (4, 1)])
def test_goals_on_half_sphere_and_seeded(k: int, m: int) -> None:
    goals = goal_positions(k, m, seed=3)
    assert goals.shape == (k, m)
    np.testing.assert_allclose(np.linalg.norm(goals, axis=1), 0.5, rtol=1e-12)
    np.testing.assert_array_equal(goals, goal_positions(k, m, seed=3))
    if m > 1:
        assert not np.array_equal(goals, goal_positions(k, m, seed=4))


def test_goals_beat_every_candidate() -> None:
    cands = goal_candidates(3, 5, seed=0, candidates=1000)
    assert cands.shape == (1000, 3, 5)
    best = goal_positions(3, 5, seed=0)
    scores = min_pairwise_distance(cands)
    assert np.all(min_pairwise_distance(best) >= scores)
    assert any(np.array_equal(best, c) for c in cands)
    # Brute-force check of the min pairwise distance of the chosen set.
    d = [np.linalg.norm(best[i] - best[j]) for i in range(3) for j in range(i + 1, 3)]
    assert min_pairwise_distance(best) == pytest.approx(min(d))
    # K = 2 on a circle: best of 1000 random pairs is nearly antipodal.
    assert min_pairwise_distance(goal_positions(2, 2, seed=0)) > 0.99


def test_barycentre_is_optimal() -> None:
    rng = np.random.default_rng(0)
    goals = goal_positions(4, 5, seed=1)
    for _ in range(20):
        w = rng.dirichlet(np.ones(4))
        x_star = optimal_position(goals, w)

        def score(x: np.ndarray, w: np.ndarray = w) -> np.ndarray:
            return -(w * ((x[..., None, :] - goals) ** 2).sum(-1)).sum(-1)

        nearby = x_star + rng.normal(scale=0.05, size=(200, 5))
        assert np.all(score(x_star) > score(nearby))
    np.testing.assert_allclose(optimal_position(goals, np.eye(4)[2]), goals[2])
    with pytest.raises(ValueError, match="summing to 1"):
        optimal_position(goals, np.ones(4))


def test_protocol_and_shapes() -> None:
    env = VectorNavigation(7, SMALL, seed=0)
    assert isinstance(env, BatchedEnv)
    assert env.observation_size == 3 * 4
    np.testing.assert_array_equal(env.action_nvec, [6, 4, 2])
    assert env.subreward_names == ("goal_0", "goal_1", "goal_2")
    obs = env.reset(seed=1)
    assert obs.shape == (7, 12) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:, 3:], np.tile(env.goals.reshape(-1), (7, 1)), rtol=1e-6)
    assert np.all(np.abs(obs[:, :3]) <= SMALL.start_half_width)
    env.set_weights(np.eye(3)[[0, 1, 2, 0, 1, 2, 0]])
    b = env.step(np.zeros((7, 3), dtype=np.int64))
    assert b.subrewards.shape == (7, 3) and b.subrewards.dtype == np.float32
    np.testing.assert_allclose(b.rewards, b.subrewards[np.arange(7), [0, 1, 2, 0, 1, 2, 0]])
    assert b.active.all() and not b.terminated.any() and b.action_mask.all()
    assert b.action_mask.shape == (7, 12)
    # direction 0 = +axis 0 with stride 0.01
    np.testing.assert_allclose(b.obs[:, 0] - obs[:, 0], 0.01, atol=1e-6)
    x = b.obs[:, :3].astype(np.float64)
    np.testing.assert_allclose(b.subrewards, -((x[:, None] - env.goals) ** 2).sum(-1), rtol=1e-5)


def test_truncation_and_auto_reset() -> None:
    env = VectorNavigation(4, SMALL, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    for t in range(1, 2 * SMALL.max_steps + 1):
        b = env.step(random_actions(rng, 4, env.action_nvec))
        ends = t % SMALL.max_steps == 0
        assert b.truncated.all() == ends and b.episode_start.all() == ends
        assert not b.terminated.any()
        if ends:  # obs is the first of the new episode, final_obs the last of the old
            assert np.all(np.abs(b.obs[:, :3]) <= SMALL.start_half_width)
            assert not np.array_equal(b.obs, b.final_obs)


def test_same_seed_bit_identical_and_batch_member_equals_batch_of_one() -> None:
    n, steps = 5, 30
    rng = np.random.default_rng(0)
    acts = [random_actions(rng, n, SMALL.action_nvec) for _ in range(steps)]

    def run(env: VectorNavigation, cols: slice) -> list[np.ndarray]:
        out = [env.reset()]
        for a in acts:
            b = env.step(a[cols])
            out += [b.obs, b.subrewards, b.rewards]
        return out

    a_run = run(VectorNavigation(n, SMALL, seed=42), slice(None))
    b_run = run(VectorNavigation(n, SMALL, seed=42), slice(None))
    for x, y in zip(a_run, b_run, strict=True):
        np.testing.assert_array_equal(x, y)
    c_run = run(VectorNavigation(n, SMALL, seed=43), slice(None))
    assert not np.array_equal(a_run[0], c_run[0])
    seeds = env_seeds(42, n)
    for i in (0, 3):
        single = run(VectorNavigation(1, SMALL, seed=[seeds[i]]), slice(i, i + 1))
        for x, y in zip(a_run, single, strict=True):
            np.testing.assert_array_equal(x[i : i + 1], y)


def test_gym_env_matches_batched_episodes() -> None:
    w = np.array([0.2, 0.5, 0.3])
    vec = VectorNavigation(3, SMALL, seed=7)
    vec.set_weights(w)
    gym_env = NavigationEnv(SMALL, weights=w)
    rng = np.random.default_rng(1)
    obs_v = vec.reset()
    obs_g, info = gym_env.reset(seed=7)
    np.testing.assert_array_equal(obs_g, np.concatenate([obs_v[0], w.astype(np.float32)]))
    assert obs_g in gym_env.observation_space
    for _ in range(3):  # three episodes, the Gym env reset() between them
        for t in range(SMALL.max_steps):
            a = random_actions(rng, 3, SMALL.action_nvec)
            b = vec.step(a)
            obs_g, r, term, trunc, info = gym_env.step(a[0])
            np.testing.assert_array_equal(obs_g[:12], (b.obs if b.final_obs is None
                                                      else b.final_obs)[0])
            np.testing.assert_array_equal(info["subrewards"], b.subrewards[0])
            assert r == float(b.rewards[0]) and not term
            assert trunc == (t == SMALL.max_steps - 1)
        obs_g, _ = gym_env.reset()
        np.testing.assert_array_equal(obs_g[:12], b.obs[0])


def test_gym_weights_option_and_check_env() -> None:
    env = NavigationEnv(NavConfig(dims=2, num_goals=2, max_steps=20))
    np.testing.assert_allclose(env.weights, [0.5, 0.5])
    obs, info = env.reset(seed=0, options={"weights": [1.0, 0.0]})
    np.testing.assert_array_equal(obs[-2:], [1.0, 0.0])
    _, r, _, _, info = env.step(np.array([0, 3, 1]))
    assert r == pytest.approx(info["subrewards"][0])
    with pytest.raises(ValueError, match="non-negative"):
        env.reset(options={"weights": [1.5, -0.5]})
    check_env(NavigationEnv(), skip_render_check=True)


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        (np.zeros((3, 3), dtype=np.int64), "shape"),
        (np.zeros((4, 2), dtype=np.int64), "shape"),
        (np.array([[6, 0, 0]] * 4), "outside"),
        (np.array([[0, -1, 0]] * 4), "outside"),
        (np.array([[0, 0, 2]] * 4), "outside"),
        (np.full((4, 3), np.nan), "NaN"),
        (np.full((4, 3), 0.5), "whole numbers"),
        (np.zeros((4, 3), dtype=bool), "dtype"),
        (np.array([["a", "b", "c"]] * 4), "dtype"),
    ],
)
def test_bad_actions_rejected_without_state_change(actions: np.ndarray, match: str) -> None:
    env = VectorNavigation(4, SMALL, seed=0)
    env.reset()
    env.step(np.ones((4, 3), dtype=np.int64))
    before = env.state_dict()
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    after = env.state_dict()
    for key in before:
        np.testing.assert_array_equal(before[key], after[key])
    env.step(np.ones((4, 3)))  # integral floats are accepted


def test_bad_config_and_weights() -> None:
    for kwargs, match in [
        ({"dims": 0}, "dims"),
        ({"num_goals": 1.5}, "num_goals"),
        ({"max_steps": -3}, "max_steps"),
        ({"strides": ()}, "strides"),
        ({"strides": (0.1, -0.2)}, "strides"),
        ({"start_half_width": 0.7}, "start_half_width"),
        ({"goal_seed": "x"}, "goal_seed"),
    ]:
        with pytest.raises(ValueError, match=match):
            NavConfig(**kwargs)
    env = VectorNavigation(2, SMALL, seed=0)
    with pytest.raises(ValueError, match="3 values"):
        env.set_weights(np.ones((2, 2)) / 2)
    with pytest.raises(ValueError, match="num_envs"):
        VectorNavigation(0, SMALL)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros((2, 3), dtype=np.int64))


def test_every_goal_reachable_and_barycentre_approachable() -> None:
    """Greedy axis moves from the start reach any target well within max_steps."""
    cfg = NavConfig()
    env = VectorNavigation(4, cfg, seed=0)
    targets = np.vstack([env.goals[:2], optimal_position(env.goals, np.ones(3) / 3)[None]] * 2)[:4]
    obs = env.reset()
    strides = np.asarray(cfg.strides)
    for _ in range(60):
        x = obs[:, : cfg.dims].astype(np.float64)
        err = targets - x
        axis = np.abs(err).argmax(1)
        e = err[np.arange(4), axis]
        stride = np.array([np.flatnonzero(strides <= abs(v) + 1e-9).max(initial=0) for v in e])
        obs = env.step(np.stack([axis * 2 + (e < 0), stride, np.zeros(4, int)], 1)).obs
    assert np.abs(obs[:, : cfg.dims] - targets).max() <= 0.01
