"""One-episode jobs through a queue of slots (irl.episode_queue, VectorArena.reset_slots): a
slot refilled the step its learner's episode ends plays every job exactly as a batch of its
own would, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from arena import PAPER, VectorArena
from arena.navigation import VectorNavigation
from arena.rollout import Rollout
from irl.episode_queue import can_queue, simulate_jobs
from irl.rollouts import simulate_returns
from irl.trajectories import default_learner_rows
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.policy import ContextualActorCritic


@pytest.fixture(scope="module")
def policy() -> ContextualActorCritic:
    env = VectorArena(1, PAPER)
    return ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=3)


@pytest.mark.parametrize("bot", [HeuristicBot(), RandomBot()], ids=["heuristic", "random"])
def test_queued_jobs_equal_a_batch_of_their_own(policy, bot) -> None:
    n = 30
    w0 = np.linspace(0, 1, n)
    weights = np.stack([w0, 1 - w0], 1)
    seeds = [np.random.SeedSequence(7, spawn_key=(j, 5, 0)) for j in range(n)]
    env = VectorArena(n, PAPER)
    batch = simulate_returns(env, policy, weights, learner_rows=default_learner_rows(env, 0),
                             bot=bot, seed=seeds)  # fmt: skip
    ticks: list[int] = []
    queued = simulate_jobs(VectorArena(4, PAPER), policy, weights, seeds, bot=bot,
                           tick=ticks.append)  # fmt: skip
    np.testing.assert_array_equal(queued.returns, batch.returns)
    np.testing.assert_array_equal(queued.lengths, batch.lengths)
    assert sum(ticks) == n
    # Slots were refilled as learners finished: fewer slot-steps than playing every
    # arena to its time limit, unless no learner ever died early.
    died_early = (batch.lengths < PAPER.max_steps).any()
    assert (queued.env_steps * 4 < batch.env_steps * n) or not died_early


def test_more_slots_than_jobs_and_bad_input(policy) -> None:
    seeds = [np.random.SeedSequence(1, spawn_key=(j,)) for j in range(3)]
    weights = np.full((3, 2), 0.5)
    few = simulate_jobs(VectorArena(5, PAPER), policy, weights, seeds, bot=HeuristicBot())
    env = VectorArena(3, PAPER)
    ref = simulate_returns(env, policy, weights, learner_rows=default_learner_rows(env, 0),
                           bot=HeuristicBot(), seed=seeds)  # fmt: skip
    np.testing.assert_array_equal(few.returns, ref.returns)
    with pytest.raises(ValueError, match="weights"):
        simulate_jobs(VectorArena(2, PAPER), policy, weights[:2], seeds, bot=HeuristicBot())
    with pytest.raises(ValueError, match="bot"):
        simulate_jobs(VectorArena(2, PAPER), policy, weights, seeds)
    six = np.full((3, 6, 2), 0.5)
    with pytest.raises(ValueError, match="learner_units"):
        simulate_jobs(VectorArena(2, PAPER), policy, six, seeds, learner_units=[0] * 6)
    with pytest.raises(ValueError, match="focal"):
        simulate_jobs(VectorArena(2, PAPER), policy, six, seeds, learner_units=range(6),
                      focal=np.array([0, 1, 6]))  # fmt: skip
    arena = VectorArena(2, PAPER)
    with pytest.raises(RuntimeError, match="reset"):
        arena.reset_slots(np.array([0]), seeds[:1])
    arena.reset(seed=0)
    with pytest.raises(ValueError, match="slots"):
        arena.reset_slots(np.array([2]), seeds[:1])
    with pytest.raises(ValueError, match="SeedSequences"):
        arena.reset_slots(np.array([0, 1]), seeds[:1])
    with pytest.raises(RuntimeError, match="restart_slots"):
        Rollout(arena, [(np.arange(12), HeuristicBot())]).restart_slots(np.array([0]), seeds[:1])


def test_reset_slots_matches_a_fresh_reset() -> None:
    """A slot reset mid-run sees what a fresh env seeded the same way sees, and the other
    slots see what they would have without it."""
    seeds = [np.random.SeedSequence(4, spawn_key=(j,)) for j in range(3)]
    rng = np.random.default_rng(0)
    env, plain = VectorArena(2, PAPER), VectorArena(2, PAPER)
    env.reset(seeds[:2])
    plain.reset(seeds[:2])
    for _ in range(5):
        a = rng.integers(0, env.action_nvec, (env.num_agents, len(env.action_nvec)))
        np.testing.assert_array_equal(env.step(a).obs, plain.step(a).obs)
    obs, mask = env.reset_slots(np.array([1]), seeds[2:])
    fresh = VectorArena(1, PAPER)
    np.testing.assert_array_equal(obs, fresh.reset([seeds[2]]))
    np.testing.assert_array_equal(mask, fresh.action_mask())
    a = rng.integers(0, env.action_nvec, (env.num_agents, len(env.action_nvec)))
    got = env.step(a).obs
    np.testing.assert_array_equal(got[:6], plain.step(a).obs[:6])
    np.testing.assert_array_equal(got[6:], fresh.step(a[6:]).obs)


def test_only_envs_that_restart_slots_queue() -> None:
    assert can_queue(VectorArena(1, PAPER), HeuristicBot())
    assert can_queue(VectorArena(1, PAPER), RandomBot())
    assert not can_queue(VectorNavigation(1), None)
