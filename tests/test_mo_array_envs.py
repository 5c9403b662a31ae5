"""arena.mo_array_envs: MO-Gymnasium envs stepped as arrays, held to the per-copy envs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mo_gymnasium")

from arena.mo_array_envs import MOContinuousMountainCarArrays, MOMountainCarArrays  # noqa: E402
from arena.mo_gymnasium_env import MOGymnasiumBatch  # noqa: E402

DISCRETE = ("mo-mountaincar-v0", "mo-mountaincar-3d-v0", "mo-mountaincar-timemove-v0",
            "mo-mountaincar-timespeed-v0")


def pumping(env: MOGymnasiumBatch, rng: np.random.Generator) -> np.ndarray:
    """Push along the velocity (reaches the goal) most of the time, at random otherwise."""
    push_right = env._obs[:, 1] > 0
    if env.action_box is not None:
        a = np.where(push_right, 1.0, -1.0) * rng.uniform(0.2, 1.6, env.num_agents)
        return a[:, None]
    a = np.where(push_right, 2, 0)
    explore = rng.random(env.num_agents) < 0.3
    return np.where(explore, rng.integers(0, 3, env.num_agents), a)[:, None]


def episodes(env_id: str, vectorization: str, steps: int = 700, n: int = 12,
             limit: int = 150) -> tuple[list[np.ndarray], dict[str, int]]:
    env = MOGymnasiumBatch(env_id, n, vectorization=vectorization, max_episode_steps=limit)
    rng = np.random.default_rng(7)
    out = [env.reset(seed=3)]
    counts = {"terminated": 0, "truncated": 0, "max_speed": 0, "left_wall": 0}
    for t in range(steps):
        b = env.step(pumping(env, rng))
        out += [b.obs, b.subrewards, b.rewards, b.terminated, b.truncated, b.episode_start]
        if b.final_obs is not None:
            out.append(b.final_obs)
        counts["terminated"] += int(b.terminated.sum())
        counts["truncated"] += int(b.truncated.sum())
        counts["max_speed"] += int((np.abs(b.obs[:, 1]) == 1).sum())  # scaled: +-0.07 -> +-1
        counts["left_wall"] += int((b.obs[:, 0] == -1).sum())
        if t == 300:
            out.append(env.reset())  # the copies go on from their generators
        if t == 500:
            out.append(env.reset(seed=11))
    env.close()
    return out, counts


@pytest.mark.parametrize("env_id", [*DISCRETE, "mo-mountaincarcontinuous-v0"])
def test_array_env_plays_the_per_copy_episodes_bit_for_bit(env_id: str) -> None:
    fast, counts = episodes(env_id, "array")
    slow, _ = episodes(env_id, "sync")
    assert len(fast) == len(slow)
    for a, b in zip(fast, slow, strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    # the episodes reach the goal, the time limit and the left wall, and the continuous car
    # the speed limit (the discrete car's force cannot)
    assert counts["terminated"] > 0 and counts["truncated"] > 0 and counts["left_wall"] > 0
    assert counts["max_speed"] > 0 or env_id in DISCRETE


def test_auto_vectorization_picks_the_array_env_where_one_exists() -> None:
    assert MOGymnasiumBatch("mo-mountaincar-v0", 2)._vector is not None
    assert MOGymnasiumBatch("mo-mountaincar-v0", 2, vectorization="sync")._vector is None
    assert MOGymnasiumBatch("deep-sea-treasure-v0", 2)._vector is None
    with pytest.raises(ValueError, match="deep-sea-treasure-v0 has no array-stepping env"):
        MOGymnasiumBatch("deep-sea-treasure-v0", 2, vectorization="array")
    with pytest.raises(ValueError, match="vectorization: expected 'auto', 'sync' or 'array'"):
        MOGymnasiumBatch("mo-mountaincar-v0", 2, vectorization="async")
    # the configuration, hence checkpoints and demos, do not depend on the stepping
    a = MOGymnasiumBatch("mo-mountaincar-3d-v0", 2)
    b = MOGymnasiumBatch("mo-mountaincar-3d-v0", 2, vectorization="sync")
    assert a.config_dict() == b.config_dict()
    assert a.single_observation_space == b.single_observation_space
    assert a.reward_space == b.reward_space and a.subreward_names == b.subreward_names


def test_array_env_is_a_gymnasium_vector_env_with_same_step_autoreset() -> None:
    env = MOMountainCarArrays(3, max_episode_steps=2, merge_move_penalty=True)
    obs, info = env.reset(seed=5)
    assert obs.shape == (3, 2) and obs.dtype == np.float32 and info == {}
    assert env.observation_space.shape == (3, 2) and env.action_space.shape == (3,)
    obs1, r, term, trunc, info = env.step(np.array([0, 1, 2]))
    assert r.shape == (3, 2) and r[:, 1].tolist() == [-1.0, 0.0, -1.0]
    assert not trunc.any() and info == {}
    obs2, _, _, trunc, info = env.step(np.array([1, 1, 1]))
    assert trunc.all() and info["_final_obs"].all()
    assert np.stack(info["final_obs"]).shape == (3, 2)
    assert np.all(obs2[:, 1] == 0)  # restarted at rest
    with pytest.raises(RuntimeError, match="reset"):
        MOContinuousMountainCarArrays(1).step(np.zeros((1, 1), np.float32))


def test_array_env_refuses_bad_actions_and_arguments() -> None:
    env = MOMountainCarArrays(2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"2 integers in \[0, 3\)"):
        env.step(np.array([0, 3]))
    cont = MOContinuousMountainCarArrays(2)
    cont.reset(seed=0)
    with pytest.raises(ValueError, match=r"float32 values in \[-1, 1\]"):
        cont.step(np.array([[0.5], [2.0]], np.float32))
    with pytest.raises(ValueError, match="num_envs"):
        MOMountainCarArrays(0)
    with pytest.raises(ValueError, match="does not render"):
        MOMountainCarArrays(1, render_mode="human")
    with pytest.raises(ValueError, match="expected 2 seeds"):
        env.reset(seed=[1, 2, 3])


def test_an_array_env_of_your_own_is_registered_by_id_or_entry_point() -> None:
    import gymnasium as gym

    from arena.mo_array_envs import ARRAY_ENVS, register_array_env

    # a new id of MO-Gymnasium's mountain car is covered by its entry point ...
    gym.register("CrlirlTestCar-v0", entry_point="mo_gymnasium.envs.mountain_car."
                 "mountain_car:MOMountainCar", max_episode_steps=30)
    assert MOGymnasiumBatch("CrlirlTestCar-v0", 2)._vector is not None
    # ... and an id of another entry point by its id
    gym.register("CrlirlTestTreasure-v0", entry_point="mo_gymnasium.envs.deep_sea_treasure."
                 "deep_sea_treasure:DeepSeaTreasure", max_episode_steps=30)
    assert MOGymnasiumBatch("CrlirlTestTreasure-v0", 2)._vector is None
    try:
        register_array_env("CrlirlTestTreasure-v0", MOMountainCarArrays)
        assert MOGymnasiumBatch("CrlirlTestTreasure-v0", 2, vectorization="sync")._vector is None
        assert isinstance(MOGymnasiumBatch("CrlirlTestTreasure-v0", 2)._vector,
                          MOMountainCarArrays)
    finally:
        ARRAY_ENVS.pop("CrlirlTestTreasure-v0", None)
    with pytest.raises(ValueError, match="VectorEnv subclass"):
        register_array_env("x-v0", MOGymnasiumBatch)

    class NextStep(MOMountainCarArrays):
        metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    with pytest.raises(ValueError, match="SAME_STEP"):
        register_array_env("x-v0", NextStep)


@pytest.mark.parametrize("env_id,vectorization", [("mo-mountaincar-v0", "array"),
                                                  ("mo-mountaincarcontinuous-v0", "array"),
                                                  ("mo-mountaincarcontinuous-v0", "sync")])
def test_the_episode_queue_plays_the_fixed_batches_episodes(env_id: str,
                                                            vectorization: str) -> None:
    """reset_slots refills a copy with the next job's episode, seeded as reset seeds it, so a
    response model's returns do not depend on the queue (irl.episode_queue)."""
    import functools

    from irl.response import DesignConfig
    from irl.response.design import design_points
    from irl.response.simulate import _jobs, _simulate_chunk, _simulate_queue
    from selfplay.mo_training import new_policy

    factory = functools.partial(MOGymnasiumBatch, env_id, max_episode_steps=90,
                                vectorization=vectorization)
    env = factory(1)
    policy = new_policy(env, (16, 16), seed=0)
    design = design_points(len(env.subreward_names), 3)
    config = DesignConfig(grid=3, episodes=4, max_slots=5)
    jobs = _jobs(list(range(len(design))), config)
    queued, _ = _simulate_queue(policy, factory, None, design, config, jobs)
    batched, _ = _simulate_chunk(policy, factory, None, design, config, jobs)
    assert queued.shape == (len(jobs), len(env.subreward_names))
    assert np.array_equal(queued, batched)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="one per slot"):
        env.reset_slots(np.array([0]), [1])
    with pytest.raises(ValueError, match=r"indices in \[0, 1\)"):
        env.reset_slots(np.array([1]), [np.random.SeedSequence(0)])
