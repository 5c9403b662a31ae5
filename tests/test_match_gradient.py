"""Gradient IRL on a match log (irl/match_gradient.py): every simulated episode replays one
of the user's logged lineups with the co-players at their current estimates."""

from __future__ import annotations

import json

import numpy as np
import pytest

import irl
from arena import VectorArena
from irl.gradient import IRLConfig
from irl.infer import main as infer_main
from irl.match_gradient import BOT_SEAT, UNSOLVED, seat_sources, solve_matches
from irl.matches import deal, play_matches
from irl.population import record_population
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import HeuristicBot
from selfplay.training import load_arena_policy, policy_arena_config

FAST = IRLConfig(iterations=3, n_sim=2, n_w=4, n_expert=4)


@pytest.fixture(scope="module")
def game():
    policy = load_arena_policy(DEFAULT_POLICY)
    config = policy_arena_config(policy)
    return policy, (lambda n: VectorArena(n, config))


@pytest.fixture(scope="module")
def log(game):
    policy, factory = game
    ids = np.arange(8)
    w = {int(u): np.array([u / 7, 1 - u / 7]) for u in ids}
    return play_matches(policy, factory, deal(ids, 3, "random", seed=6, bots=2), w, seed=6,
                        bot=HeuristicBot())  # fmt: skip


def test_every_seat_takes_its_w_from_the_player_who_sat_there(log) -> None:
    src = seat_sources(log, [3, 5, 1])
    e = np.arange(log.num_episodes)
    bots = log.lineup == "bot:heuristic"
    assert np.all(src[bots] == BOT_SEAT)
    own = src[e, log.units]
    want = np.select([log.users == 3, log.users == 5, log.users == 1], [0, 1, 2], UNSOLVED)
    np.testing.assert_array_equal(own, want)
    assert set(np.unique(src[~bots])) == {UNSOLVED, 0, 1, 2}


def test_solve_matches_is_seeded_and_moves_every_user(game, log) -> None:
    policy, factory = game
    a = solve_matches(log, policy, factory, FAST, seed=3, progress=False)
    b = solve_matches(log, policy, factory, FAST, seed=3, progress=False)
    np.testing.assert_array_equal(a.w_history, b.w_history)
    assert list(a.user_ids) == list(range(8)) and a.w_history.shape == (4, 8, 2)
    assert np.all(a.learner_steps > 0)
    assert np.all(np.abs(a.w_history[-1] - a.w_history[0]).sum(axis=1) > 0)
    # The co-players' estimates are part of every user's simulation: solving fewer users
    # (the others at the mean estimate) changes the result.
    part = solve_matches(log, policy, factory, FAST, seed=3, user_ids=[0, 1], progress=False)
    assert not np.array_equal(part.weights, a.select([0, 1]).weights)
    np.testing.assert_array_equal(a.select([5, 2]).user_ids, [5, 2])


def test_a_log_of_bots_only_is_refused(game) -> None:
    policy, factory = game
    bots_only = record_population(policy, factory, np.array([[0.5, 0.5]]), 2,
                                  bot=HeuristicBot()).trajectories  # fmt: skip
    with pytest.raises(ValueError, match="no other unit"):
        solve_matches(bots_only, policy, factory, FAST, progress=False)


def test_the_command_line_solves_a_match_log_by_gradient(log, tmp_path) -> None:
    demos = irl.save_demos(tmp_path / "log.npz", log)
    out = tmp_path / "g"
    assert infer_main(["--demos", str(demos), "--match-model", "--method", "gradient",
                       "--iterations", "2", "--irl", "n_sim=2", "n_w=2", "n_expert=2",
                       "--no-progress", "--out", str(out), "--users", "4", "2"]) == 0
    payload = json.loads((out / "recovered_weights.json").read_text())
    assert [r["user_id"] for r in payload["users"]] == [4, 2]
    assert "current estimate" in payload["summary"]["coplayers"]["assumed"]
