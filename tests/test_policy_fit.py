"""The action test (irl/policy_fit.py): does a player act like the policy at their w? And
the ensemble's spread for the players it flags (irl.infer_weights' ``widen``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

import irl
from arena import VectorArena
from irl.amortised import AmortisedEstimator
from irl.ensemble import UNLIKE_SCALE, default_own_models, member_files, members_for
from irl.policy_fit import (
    _joint_log_q,
    level_rate,
    policy_fit,
    step_terms,
    widen_unlike,
    with_action_test,
)
from irl.population import DERK_POPULATION, record_population, sample_weights
from irl.response import load_response
from irl.response.rationality import RandomActing
from irl.shipped import DATA, DEFAULT_POLICY
from selfplay.bots import BOTS, HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config

OTHER = DATA / "derk_policy_v2_seed1.pt"  # a member: v2's recipe, another seed


@pytest.fixture(scope="module")
def v2() -> ContextualPolicy:
    return ContextualPolicy.load(DEFAULT_POLICY)


def players(policy, episodes: int = 8, deterministic: bool = False, seed: int = 3):
    w, _ = sample_weights(DERK_POPULATION, 2, seed)
    w = w[::5]  # 9 players
    config = policy_arena_config(ContextualPolicy.load(DEFAULT_POLICY))
    pop = record_population(policy, lambda n: VectorArena(n, config), w, episodes, seed=seed,
                            bot=HeuristicBot(), deterministic=deterministic)
    return pop


def test_the_policys_own_players_pass_and_another_policys_fail(v2) -> None:
    own = players(v2)
    fit = policy_fit(v2, own.trajectories, own.user_ids, own.weights)
    assert not fit.unlike.any()
    assert abs(fit.z.mean()) < 1.5 and fit.z.std() < 2.0  # standard normal, 9 draws
    assert np.all(fit.steps > 8 * 20)
    other = players(ContextualPolicy.load(OTHER))
    fit = policy_fit(v2, other.trajectories, other.user_ids, other.weights)
    assert fit.unlike.all() and np.all(fit.z < -8)


def test_each_rationality_level_is_tested_as_itself(v2) -> None:
    greedy = players(v2, deterministic=True)
    fit = policy_fit(v2, greedy.trajectories, greedy.user_ids, greedy.weights,
                     ("sampled", "greedy"))
    np.testing.assert_array_equal(fit.greedy_share, 1.0)
    assert not fit.unlike.any()
    noisy = players(RandomActing(v2, 0.25))
    alone = policy_fit(v2, noisy.trajectories, noisy.user_ids, noisy.weights, ("sampled",))
    assert alone.unlike.all()  # a quarter of random actions is not the policy itself
    both = policy_fit(v2, noisy.trajectories, noisy.user_ids, noisy.weights,
                      ("sampled", "random0.25"))
    assert not both.unlike.any()


def test_joint_outcomes_at_rate_zero_equal_the_sum_over_components() -> None:
    gen = torch.Generator().manual_seed(0)
    lps = [torch.log_softmax(torch.randn(50, n, generator=gen), -1) for n in (5, 3, 4)]
    chosen = torch.stack([torch.randint(0, lp.shape[1], (50,), generator=gen) for lp in lps], -1)
    d0, v0 = step_terms(lps, chosen, 0.0)
    tiny = step_terms(lps, chosen, 1e-12)  # the joint path, at a rate that changes nothing
    np.testing.assert_allclose(d0.numpy(), tiny[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(v0.numpy(), tiny[1].numpy(), atol=1e-6)
    lq = _joint_log_q([lp.double() for lp in lps], 0.3)
    np.testing.assert_allclose(lq.exp().sum(-1).numpy(), 1.0, atol=1e-6)


def test_level_names_and_bad_input(v2) -> None:
    assert level_rate("sampled#own") == 0.0 and level_rate("random0.25") == 0.25
    assert level_rate("greedy@bot:random") is None
    with pytest.raises(ValueError, match="unknown rationality level"):
        level_rate("sleepy")
    own = players(v2, episodes=2)
    with pytest.raises(ValueError, match="one row per user"):
        policy_fit(v2, own.trajectories, own.user_ids, own.weights[:3])
    floats = replace(own.trajectories, actions=own.trajectories.actions.astype(np.float32))
    with pytest.raises(ValueError, match="discrete actions"):
        policy_fit(v2, floats, own.user_ids, own.weights)


def test_only_the_flagged_players_are_widened(v2) -> None:
    own, other = players(v2, episodes=32), players(ContextualPolicy.load(OTHER), episodes=32,
                                                   seed=4)
    demos = irl.Trajectories.concat([own.trajectories, replace(
        other.trajectories, users=other.trajectories.users + 100)])  # fmt: skip
    models = default_own_models()
    post = with_action_test(v2, demos, AmortisedEstimator(models).infer_demos(demos))
    flags = post.unlike_policy
    assert flags.tolist() == [False] * 9 + [True] * 9
    members = [load_response(p) for p in member_files().values()]
    wide = widen_unlike(post, AmortisedEstimator(models, ensemble=members,
                                                 spread_scale=UNLIKE_SCALE), demos)
    for name in ("mean", "lower", "upper"):
        np.testing.assert_array_equal(getattr(wide, name)[:9], getattr(post, name)[:9])
    width = (wide.upper - wide.lower)[:, 0], (post.upper - post.lower)[:, 0]
    assert np.all(width[0][9:] > width[1][9:])
    # The public call does the same by default, with the shipped members.
    assert list(members_for(v2)) == ["seed1", "seed2"]
    assert members_for(ContextualPolicy.load(OTHER)) == {}
    public = irl.infer_weights(demos, v2, progress=False, ignore_coplayers=True,
                               from_actions=False)
    np.testing.assert_allclose(public.lower, wide.lower)
    assert any("do not act like the policy" in n for n in public.notes)
    assert "unlike_policy" in public.columns()
    with pytest.raises(ValueError, match="widen must be one of"):
        irl.infer_weights(demos, v2, widen="some")


def test_players_in_another_world_are_flagged_but_not_widened(v2) -> None:
    """The members' spread is measured against heuristic bots: against other co-players
    (the check overridden) it describes nothing, so the flagged players keep their
    intervals and the note says why."""
    w, _ = sample_weights(DERK_POPULATION, 2, 5)
    config = policy_arena_config(v2)
    pop = record_population(ContextualPolicy.load(OTHER), lambda n: VectorArena(n, config),
                            w[::9], 16, seed=5, bot=BOTS["random"]())
    kept = irl.infer_weights(pop.trajectories, v2, ignore_coplayers=True, progress=False)
    plain = irl.infer_weights(pop.trajectories, v2, ignore_coplayers=True, progress=False,
                              widen="none")
    assert kept.unlike_policy.all()
    np.testing.assert_array_equal(kept.lower, plain.lower)
    assert any("were not widened" in n for n in kept.notes)
