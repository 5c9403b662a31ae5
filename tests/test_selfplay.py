"""Bots, the self-play schedule, the training script's checkpoints, resume and policy loading."""

import numpy as np
import pytest
import torch

from arena import OBSERVATION_NAMES, VectorArena
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.checkpoint import load_policy, save_policy
from selfplay.policy import ContextualActorCritic
from selfplay.schedule import SelfPlayConfig, SelfPlayOpponent, learner_rows
from selfplay.train import load_arena_policy, main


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
    argv = ["--out", str(tmp), "--arenas", "2", "--total-steps", str(steps), "--quiet",
            "--eval-episodes", "2", "--eval-every", "0", "--checkpoint-every", "1",
            "--threads", "1", "--refresh-every", "1"]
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
