"""Bots, the self-play schedule, the training script's checkpoints, resume and policy loading."""

import json

import numpy as np
import pytest
import torch

from arena import OBSERVATION_NAMES, PAPER, VectorArena
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.checkpoint import load_policy, save_policy
from selfplay.context import ContextSampler, context_sampler, simplex_grid
from selfplay.policy import ContextualActorCritic
from selfplay.schedule import SelfPlayConfig, SelfPlayOpponent, learner_rows
from selfplay.train import load_arena_policy, main
from selfplay.training import TrainConfig, policy_arena_config


def make_policy(seed=0):
    return ContextualActorCritic(64, 2, np.array([5, 5, 5, 4, 8]), seed=seed)


def same_params(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


def test_refresh_copies_the_learner_at_the_interval_and_not_between():
    learner = make_policy()
    opp = SelfPlayOpponent(learner, num_arenas=2, config=SelfPlayConfig(refresh_every=3))
    copied_at = []
    for update in range(1, 8):
        with torch.no_grad():
            for p in learner.parameters():
                p.add_(0.01)
        if opp.maybe_refresh(learner, update):
            copied_at.append(update)
        assert same_params(opp.snapshots[0].module, learner) == (update in (3, 6))
    assert copied_at == [3, 6]


def test_pool_keeps_snapshots_and_assigns_arenas():
    learner = make_policy()
    opp = SelfPlayOpponent(learner, num_arenas=8,
                           config=SelfPlayConfig(mode="pool", refresh_every=1, pool_size=3))
    for update in range(1, 6):
        opp.maybe_refresh(learner, update)
    assert len(opp.snapshots) == 3
    assert set(opp.assignment) <= {0, 1, 2}
    env = VectorArena(8, seed=0)
    obs = env.reset()
    rows = np.setdiff1d(np.arange(48), learner_rows(8, "pool"))
    acts = opp(obs[rows], np.full((len(rows), 2), 0.5), env.action_mask()[rows])
    assert acts.shape == (40, 5)


def test_learner_rows_one_per_arena_or_all():
    assert learner_rows(3, "frozen").tolist() == [0, 7, 14]
    assert learner_rows(2, "shared").tolist() == list(range(12))


def test_heuristic_bot_focuses_nearest_enemy_and_strikes_when_close():
    obs = np.zeros((2, 64), np.float32)
    d = [OBSERVATION_NAMES.index(f"Enemy{i}Distance") for i in (1, 2, 3)]
    obs[0, d] = [0.5, 0.05, 0.9]  # enemy 2 within Talons' 2 units
    obs[1, d] = [0.4, 0.3, 0.2]  # enemy 3 nearest but far
    acts = HeuristicBot()(obs)
    assert acts[0, 4] == 6 and acts[0, 3] == 1
    assert acts[1, 4] == 7 and acts[1, 3] == 0


def test_random_bot_respects_the_mask():
    env = VectorArena(4, seed=0)
    env.reset()
    env.state.cooldown_left[:, :, 2] = 100  # heal on cooldown everywhere
    mask = env.action_mask()
    acts = RandomBot(seed=1)(np.zeros((24, 64)), None, mask)
    assert not np.any(acts[:, 3] == 3) and not np.any(acts[:, 3] == 2)


def run(tmp, steps, resume=False):
    """The paper's self-play (one learner per arena against a frozen copy refreshed every
    update, the derk preset's 4 episodes per update), so resuming must restore the copy."""
    argv = ["--out", str(tmp), "--arenas", "2", "--total-steps", str(steps), "--quiet",
            "--eval-episodes", "2", "--eval-every", "0", "--checkpoint-every", "1",
            "--threads", "1", "--mode", "frozen", "--refresh-every", "1", "--ppo"]
    assert main(argv + (["--resume"] if resume else [])) == 0
    return load_policy(tmp / "policy.pt")[0]


def test_resume_continues_from_the_saved_update(tmp_path):
    per_update = 4 * 150 * 2
    straight = run(tmp_path / "a", 3 * per_update)
    run(tmp_path / "b", 2 * per_update)
    resumed = run(tmp_path / "b", 3 * per_update, resume=True)
    assert same_params(straight, resumed)
    lines = (tmp_path / "b" / "progress.csv").read_text().strip().splitlines()
    assert [int(line.split(",")[0]) for line in lines[1:]] == [1, 2, 3]


def test_loading_checks_the_arena(tmp_path):
    policy = make_policy()
    save_policy(tmp_path / "p.pt", policy, {"observation_names": list(OBSERVATION_NAMES),
                                            "subreward_names": ["dmg", "heal"]})
    loaded = load_arena_policy(tmp_path / "p.pt")
    obs = np.zeros((3, 64), np.float32)
    assert loaded(obs, np.full((3, 2), 0.5), None).shape == (3, 5)
    save_policy(tmp_path / "q.pt", policy, {"observation_names": list(OBSERVATION_NAMES),
                                            "subreward_names": ["goal_0", "goal_1"]})
    with pytest.raises(ValueError, match="subreward_names"):
        load_arena_policy(tmp_path / "q.pt")


def test_the_trained_subrewards_are_a_choice_stored_in_the_checkpoint(tmp_path):
    """--subrewards picks phi; the arena, the logs, the evaluation and the card follow it."""
    out = tmp_path / "events"
    argv = ["--out", str(out), "--arenas", "2", "--total-steps", "1200", "--quiet",
            "--eval-episodes", "2", "--eval-every", "0", "--mode", "shared",
            "--subrewards", "dmg_fixed,heal_fixed", "--context", "mix"]
    assert main(argv) == 0
    policy = load_arena_policy(out / "policy.pt")  # checked against its own stored arena
    assert policy.subreward_names == ["dmg_fixed", "heal_fixed"]
    assert policy.metadata["arena_config"]["subrewards"] == ["dmg_fixed", "heal_fixed"]
    assert policy.metadata["context"] == "mix"
    assert policy_arena_config(policy).subrewards == ("dmg_fixed", "heal_fixed")
    header = (out / "progress.csv").read_text().splitlines()[0].split(",")
    assert "dmg_fixed_archetype_r_dmg_fixed" in header
    assert "heal_fixed_archetype_r_dmg_fixed" in header
    assert not any(name.startswith("damage_to_units") for name in header)  # not the default
    rows = json.loads((out / "eval.json").read_text())["evaluation"]
    assert {"r_dmg_fixed", "r_heal_fixed", "damage", "healed"} <= set(rows[0])
    with pytest.raises(ValueError, match="subreward_names"):
        load_arena_policy(out / "policy.pt", PAPER)  # the paper's arena: names differ


def test_unknown_subrewards_or_contexts_are_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="ALL_SUBREWARDS|subrewards"):
        TrainConfig(out=str(tmp_path), subrewards=("dmg", "nonsense"))
    with pytest.raises(ValueError, match="context"):
        TrainConfig(out=str(tmp_path), context="uniformish")
    assert TrainConfig(out="x", arena="paper_fixed").arena_config().subrewards == (
        "dmg_fixed", "heal_fixed")


def test_a_mixture_of_corners_and_dirichlet_draws():
    w = context_sampler("mix", 2, seed=0).sample(4000)
    corner = np.isclose(w.max(axis=1), 1.0)
    assert 0.45 < corner.mean() < 0.55  # half one-hot, half Dirichlet(1)
    interior = w[~corner, 0]
    assert 0.2 < interior.mean() < 0.8 and interior.std() > 0.2
    assert np.allclose(w.sum(axis=1), 1.0)
    # A share of 0 leaves the Dirichlet stream as it was.
    a = ContextSampler(2, alpha=1.0, seed=5).sample(10)
    b = ContextSampler(2, alpha=1.0, one_hot_share=0.0, seed=5).sample(10)
    assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="one_hot_share"):
        ContextSampler(2, one_hot_share=0.5)
    grid = context_sampler("grid", 3, seed=0).fixed
    assert grid.shape == (66, 3) and np.allclose(grid.sum(axis=1), 1.0)
    assert simplex_grid(2)[:, 0].tolist() == [i / 10 for i in range(11)]
