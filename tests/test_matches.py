"""Players among players (irl/matches.py, irl/match_model.py): dealing players into whole
matches, recording every unit, and inference whose other units are the population."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import irl
from arena import VectorArena
from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.compat import env_factory_from_config
from irl.ensemble import member_files, returns_spread
from irl.infer import main as infer_main
from irl.lineup import world
from irl.match_model import (
    MATCH_WORLD,
    SLICES,
    MatchConfig,
    build_match_response,
    check_match_log,
    coplayer_draws,
    infer_matches,
    infer_with_teammates,
    mixed_model,
    teammate_mix,
    teammate_shares,
    teammate_slices,
    teammate_spread,
)
from irl.match_play import play_batch, play_queue
from irl.match_teams import closed_teams, infer_teams
from irl.match_worlds import OTHERS, MixedWorlds, world_mixture
from irl.matches import BOT, deal, play_matches
from irl.population import record_population
from irl.response import DesignConfig, load_response
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import HeuristicBot
from selfplay.training import load_arena_policy, policy_arena_config

TINY = DesignConfig(episodes=6, grid=5)


@pytest.fixture(scope="module")
def game():
    policy = load_arena_policy(DEFAULT_POLICY)
    config = policy_arena_config(policy)
    return policy, (lambda n: VectorArena(n, config))


def test_deal_gives_every_player_every_round_and_keeps_teams() -> None:
    ids = np.arange(100, 112)
    for lineup in ("random", "teams"):
        m = deal(ids, 5, lineup, seed=3)
        assert m.shape == (10, 6)
        for r in range(5):
            assert sorted(m[2 * r:2 * r + 2].reshape(-1)) == list(ids)
    teams = deal(ids, 5, "teams", seed=3)
    mates = {frozenset(row[:3]) for row in teams} | {frozenset(row[3:]) for row in teams}
    assert len(mates) == 4  # the same four teams of three, every round
    assert len({frozenset(r[:3]) for r in deal(ids, 5, "random", seed=3)}) > 4
    np.testing.assert_array_equal(deal(ids, 5, "random", 3), deal(ids, 5, "random", 3))
    with pytest.raises(ValueError, match="multiple of 6"):
        deal(np.arange(7), 1)
    with pytest.raises(ValueError, match="lineup"):
        deal(ids, 1, "parties")


def test_a_match_log_records_every_unit_as_a_player(game) -> None:
    policy, factory = game
    ids = np.arange(12)
    w = {int(u): np.array([u / 11, 1 - u / 11]) for u in ids}
    log = play_matches(policy, factory, deal(ids, 2, "random", seed=0), w, seed=0,
                       max_matches=3)  # fmt: skip
    assert log.num_episodes == 24 and set(log.matches.tolist()) == set(range(4))
    seen = world(log.lineup, log.units, ("home",) * 3 + ("away",) * 3)
    assert set(seen) == {MATCH_WORLD.cells}
    for e in range(log.num_episodes):
        np.testing.assert_array_equal(log.weights[e], w[int(log.users[e])])
    # Batching does not change the matches.
    again = play_matches(policy, factory, deal(ids, 2, "random", seed=0), w, seed=0,
                         max_matches=4)  # fmt: skip
    np.testing.assert_array_equal(again.subrewards, log.subrewards)
    with pytest.raises(ValueError, match="no weights for users"):
        play_matches(policy, factory, deal(ids, 1), {0: w[0]})


def test_co_players_follow_the_posterior_and_move_smoothly() -> None:
    rng = np.random.default_rng(0)
    z, u = rng.standard_normal((20000, 2)), rng.random((20000, 2))
    post = Posterior(mean=np.array([[0.8, 0.2], [0.3, 0.7]]), sd=np.full((2, 2), 0.05),
                     lower=None, upper=None, wide=None, count=np.ones(2), rationality=None,
                     level=0.9)  # fmt: skip
    who = np.zeros(20000, int)
    d = coplayer_draws(post, who, z, u)[:, 0]
    assert abs(d.mean() - 0.8) < 0.01 and abs(d.std() - 0.05) < 0.01
    shifted = replace(post, mean=post.mean + [[0.01, -0.01], [0.0, 0.0]])
    moved = coplayer_draws(shifted, who, z, u)[:, 0]
    assert np.abs(moved - d).max() < 0.05  # the same random numbers: a small shift
    prior = coplayer_draws(None, who, z, u)[:, 0]
    assert np.histogram(prior, bins=4, range=(0, 1))[0].min() > 4500  # uniform


def test_the_match_model_simulates_the_population_world(game) -> None:
    policy, factory = game
    model = build_match_response(policy, factory, TINY, None, seed=1, progress=False)
    assert model.design.shape == (5, 2) and model.returns.shape == (5, 6, 2)
    assert model.info["world"]["cells"] == list(MATCH_WORLD.cells)
    same = build_match_response(policy, factory, TINY, None, seed=1, progress=False)
    np.testing.assert_array_equal(same.returns, model.returns)
    mate = build_match_response(policy, factory, TINY, None, seed=1, progress=False,
                                teammates=np.array([1.0, 0.0]))  # fmt: skip
    assert not np.array_equal(mate.returns, model.returns)
    # Batches of 2 matches over two processes: every match is seeded by itself.
    plain = env_factory_from_config({"env": "VectorArena",
                                     **policy_arena_config(policy).to_dict()})
    split = build_match_response(policy, plain, replace(TINY, max_slots=12, workers=2), None,
                                 seed=1, progress=False)  # fmt: skip
    np.testing.assert_array_equal(split.returns, model.returns)
    # The teammate slices play as one batch: each slice as if played alone.
    slices = teammate_slices(policy, factory, TINY, None, seed=1, progress=False,
                             slices=(1.0, 0.5))  # fmt: skip
    np.testing.assert_array_equal(slices[0].returns, mate.returns)
    half = build_match_response(policy, factory, TINY, None, seed=1, progress=False,
                                teammates=np.array([0.5, 0.5]))  # fmt: skip
    np.testing.assert_array_equal(slices[1].returns, half.returns)
    # A mixture takes each slice's episodes in proportion.
    mix = mixed_model([model, mate], np.array([0.5, 0.5]))
    np.testing.assert_array_equal(mix.returns[:, :3], model.returns[:, :3])
    np.testing.assert_array_equal(mix.returns[:, 3:], mate.returns[:, :3])


def test_queued_matches_equal_batches_of_their_own(game) -> None:
    """The match model plays through a queue of arenas (the next match starts the step the
    player's unit is done): each match's player returns are those of a fixed batch."""
    policy, factory = game
    rng = np.random.default_rng(5)
    n = 14
    jg, je, focal = np.arange(n) % 3, np.arange(n), np.arange(n) % 6
    w0 = rng.uniform(0, 1, (n, 6))
    w = np.stack([w0, 1 - w0], axis=-1)
    no_bots = np.zeros((n, 6), bool)
    fixed, _ = play_batch(policy, factory, None, 3, jg, je, w, no_bots, focal)
    queued, steps = play_queue(policy, factory, None, 3, 4, jg, je, w, no_bots, focal)
    np.testing.assert_array_equal(queued, fixed)
    assert steps < n * 150  # slot-steps: arenas were refilled as players' units fell


def test_infer_matches_end_to_end(game) -> None:
    policy, factory = game
    ids = np.arange(12)
    w = {int(u): np.array([0.9, 0.1]) if u % 2 else np.array([0.2, 0.8]) for u in ids}
    log = play_matches(policy, factory, deal(ids, 6, "teams", seed=2), w, seed=2)
    with pytest.raises(ValueError, match="co-players differ"):
        irl.infer_weights(log)  # the shipped models assume heuristic bots
    config = MatchConfig(mean_field=TINY, design=TINY, amortised=AmortisedConfig(
        features="returns"))  # fmt: skip
    result = infer_matches(log, policy, factory, config, progress=False)
    post = result.posterior
    assert list(post.players) == list(ids) and len(result.models) == 1 + len(SLICES)
    assert "co-players: the population itself" in post.notes[-1]
    share = teammate_mix(log, post)
    np.testing.assert_allclose(share.sum(axis=1), 1.0)
    assert np.all((post.lower <= post.mean) & (post.mean <= post.upper))
    # Fixed teams are read jointly, in one pass over the slices.
    slices = list(result.models[1:])
    assert result.converged and result.moves == () and "4 fixed teams read jointly" in \
        post.notes[-1]  # fmt: skip
    np.testing.assert_array_equal(closed_teams(log), np.sort(np.unique(
        [np.sort(row[:3]) for row in deal(ids, 6, "teams", seed=2)], axis=0), axis=1))
    joint = infer_teams(log, closed_teams(log), lambda s: mixed_model(slices, s), SLICES,
                        config.amortised)  # fmt: skip
    np.testing.assert_array_equal(joint.mean, post.mean)
    # Damping keeps part of the last mixture; none at all is the undamped iteration, which
    # infer_matches runs when fixed teams are not read jointly.
    first = AmortisedEstimator(result.models[0], config.amortised).infer_demos(log)
    plain, moves = infer_with_teammates(log, slices, first, config.amortised, seed=0)
    iterated = infer_matches(log, policy, factory, replace(config, joint_teams=False),
                             progress=False).posterior  # fmt: skip
    np.testing.assert_array_equal(plain.mean, iterated.mean)
    damped, _ = infer_with_teammates(log, slices, first, config.amortised, damping=0.5)
    assert damped.mean.shape == post.mean.shape
    with pytest.raises(ValueError, match="damping"):
        infer_with_teammates(log, slices, first, config.amortised, damping=1.0)
    # A fixed team's teammates bring one w to all of a player's episodes: the spread of
    # their draws joins the model error, widens the intervals, and vanishes with certainty.
    shares = teammate_shares(log, post)
    assert shares.shape == (len(ids), 64, len(SLICES))
    np.testing.assert_allclose(shares.sum(axis=2), 1.0)
    np.testing.assert_allclose(shares.mean(axis=1), share)
    spread = teammate_spread(slices, shares, share, config.amortised)
    assert spread.shape == (len(ids), 2, 2)
    assert np.all(np.linalg.eigvalsh(spread) > -1e-12) and spread.max() > 0
    sure = replace(post, sd=post.sd * 1e-9)
    certain = teammate_spread(slices, teammate_shares(log, sure), share, config.amortised)
    assert np.abs(certain).max() < 1e-6 * spread.max()
    narrow, _ = infer_with_teammates(log, slices, first, config.amortised, spread=False)
    assert np.mean(plain.upper - plain.lower) > np.mean(narrow.upper - narrow.lower)
    # Another policy's spread (MatchConfig.policy_spread) joins every player's error too.
    wider, _ = infer_with_teammates(log, slices, first, config.amortised,
                                    extra_error=1e3 * np.eye(2))  # fmt: skip
    assert np.mean(wider.upper - wider.lower) > np.mean(plain.upper - plain.lower)
    with pytest.raises(ValueError, match="extra_error"):
        AmortisedEstimator(slices[0], config.amortised, extra_error=np.eye(3))
    with pytest.raises(ValueError, match="extra_error"):
        AmortisedEstimator(slices[0], config.amortised, extra_error=-np.eye(2))
    # Without the slices the same log gets mean-field rounds, round 0 the same model.
    rounds = infer_matches(log, policy, factory, replace(config, teammate_slices=False,
                                                         rounds=2, tol=1e-12), progress=False)
    assert len(rounds.models) == 2 and "mean field, 2 rounds" in rounds.posterior.notes[-1]
    np.testing.assert_array_equal(rounds.models[0].returns, result.models[0].returns)


def test_infer_cli_match_model(game, tmp_path) -> None:
    policy, factory = game
    ids = np.arange(12)
    w = {int(u): np.array([u / 11, 1 - u / 11]) for u in ids}
    log = irl.save_demos(tmp_path / "log.npz", play_matches(
        policy, factory, deal(ids, 3, "random", seed=4), w, seed=4))  # fmt: skip
    args = ["--demos", str(log), "--match-model", "--design", "episodes=4", "grid=4",
            "--no-progress"]
    assert infer_main([*args, "--out", str(tmp_path / "m"), "--users", "3", "5"]) == 0
    payload = json.loads((tmp_path / "m" / "recovered_weights.json").read_text())
    assert [r["user_id"] for r in payload["users"]] == [3, 5]
    assert payload["summary"]["method"] == "match_model" and payload["summary"]["rounds"] == 6
    notes = payload["summary"]["coplayers"]["notes"]
    assert any("co-players: the population itself" in n for n in notes)
    report = (tmp_path / "m" / "report.html").read_text()  # irl.report's page of the rows
    assert report.count("<tr><td data-v=") == 2 and "method: match_model" in report
    # A log of players against bots is no match log: refused before any simulation.
    bots = irl.save_demos(tmp_path / "bots.npz", record_population(
        policy, factory, np.array([[0.5, 0.5]]), 2, bot=HeuristicBot()).trajectories)
    assert infer_main(["--demos", str(bots), "--match-model", "--out",
                       str(tmp_path / "b")]) == 2
    assert not (tmp_path / "b").exists()
    with pytest.raises(SystemExit):
        infer_main([*args, "--out", str(tmp_path / "c"), "--shard-size", "4"])
    # Players who may not be the policy: the shipped ensemble's spread joins the error of the
    # players the action test flags (here none: every unit is the policy), or with --widen
    # all every player's (that it widens the intervals: tests/test_match_teams.py).
    assert payload["summary"]["widen"] == "unlike"
    assert payload["summary"]["ensemble"] == [str(p) for p in member_files().values()]
    np.testing.assert_allclose(payload["summary"]["policy_spread"], returns_spread())
    assert not any(r["unlike_policy"] for r in payload["users"])
    # Every unit is the policy: every player is read from their own actions, unless told.
    assert all(r["from_actions"] for r in payload["users"])
    assert infer_main([*args, "--out", str(tmp_path / "r"), "--users", "3", "5",
                       "--returns-only"]) == 0
    returns = json.loads((tmp_path / "r" / "recovered_weights.json").read_text())
    assert "from_actions" not in returns["users"][0]
    assert returns["users"][0]["lower_damage_to_units"] != payload["users"][0][
        "lower_damage_to_units"]
    member = str(member_files()["seed1"])
    assert infer_main([*args, "--out", str(tmp_path / "e"), "--users", "3", "5",
                       "--ensemble", member, "--widen", "all"]) == 0
    wide = json.loads((tmp_path / "e" / "recovered_weights.json").read_text())
    spread = np.asarray(wide["summary"]["policy_spread"])
    np.testing.assert_allclose(spread, returns_spread(others=[load_response(member)]))
    assert infer_main([*args, "--out", str(tmp_path / "n"), "--users", "3", "5",
                       "--widen", "none"]) == 0
    plain = json.loads((tmp_path / "n" / "recovered_weights.json").read_text())
    assert plain["summary"]["policy_spread"] is None
    with pytest.raises(SystemExit):  # --response only as --ensemble's reference
        infer_main([*args, "--out", str(tmp_path / "f"), "--response", member])
    with pytest.raises(SystemExit):  # gradient IRL has no intervals to widen
        infer_main([*args, "--out", str(tmp_path / "g"), "--ensemble", member, "--method",
                    "gradient"])
    sd = [[r["sd_damage_to_units"] for r in p["users"]] for p in (payload, wide, plain)]
    assert not np.allclose(sd[0], sd[1])  # the spread reached the estimator
    np.testing.assert_array_equal(sd[0], sd[2])  # no one flagged: no one widened


# ---- mixed logs: some seats bots, the others players --------------------------------------
def test_deal_with_bot_seats_fills_every_match_and_keeps_the_players_deal() -> None:
    ids = np.arange(8)
    table = deal(ids, 3, "random", seed=5, bots=2)
    assert table.shape == (6, 6) and np.all((table == BOT).sum(axis=1) == 2)
    for r in range(3):
        assert sorted(table[2 * r:2 * r + 2][table[2 * r:2 * r + 2] != BOT]) == list(ids)
    with pytest.raises(ValueError, match="only with random lineups"):
        deal(np.arange(6), 2, "teams", bots=1)
    with pytest.raises(ValueError, match="multiple of 4"):
        deal(np.arange(6), 2, "random", bots=2)


def test_a_mixed_log_names_its_bots_and_the_match_model_plays_their_worlds(game) -> None:
    policy, factory = game
    ids = np.arange(8)
    w = {int(u): np.array([u / 7, 1 - u / 7]) for u in ids}
    with pytest.raises(ValueError, match="give the bot"):
        play_matches(policy, factory, deal(ids, 2, bots=2), w)
    log = play_matches(policy, factory, deal(ids, 4, "random", seed=3, bots=2), w, seed=3,
                       bot=HeuristicBot())  # fmt: skip
    assert log.num_episodes == 4 * 8 and set(log.metadata["bots"]) == {"heuristic"}
    assert np.all((log.lineup == "bot:heuristic").sum(axis=1) == 2)
    worlds = MixedWorlds.of(log)
    assert worlds is not None and worlds.bot_name == "heuristic"
    # Two bots among the five other seats: 0, 1 or 2 of them teammates.
    assert all(t + o == 2 for t, o in worlds.classes)
    check_match_log(log)
    # The simulated episodes put that many bots at a player's side and across.
    episode = np.arange(30)
    focal = episode % 6
    seats = worlds.bot_seats(episode, focal, seed=0)
    rel = np.take_along_axis(seats, OTHERS[focal], axis=1)
    want = worlds.classes[episode % len(worlds.classes)]
    np.testing.assert_array_equal(rel[:, :2].sum(axis=1), want[:, 0])
    np.testing.assert_array_equal(rel[:, 2:].sum(axis=1), want[:, 1])
    assert not np.any(seats[episode, focal])
    np.testing.assert_array_equal(worlds.bot_seats(episode, focal, seed=0), seats)
    share = worlds.shares(log, ids)
    np.testing.assert_allclose(share.sum(axis=1), 1.0)
    model = build_match_response(policy, factory, TINY, None, seed=1, progress=False,
                                 worlds=worlds)  # fmt: skip
    assert model.info["world_classes"] == worlds.describe()
    plain = build_match_response(policy, factory, TINY, None, seed=1, progress=False)
    assert not np.array_equal(model.returns, plain.returns)
    # A player of one world only is compared with that world's episodes alone.
    labels = np.arange(TINY.episodes) % len(worlds.classes)
    first = np.flatnonzero(labels == 0)
    only_first = world_mixture(model, worlds, np.eye(len(worlds.classes))[0])
    np.testing.assert_array_equal(only_first.returns,
                                  model.returns[:, first[np.arange(TINY.episodes) % len(first)]])
    config = MatchConfig(mean_field=TINY, rounds=2, amortised=AmortisedConfig(
        features="returns"))  # fmt: skip
    result = infer_matches(log, policy, factory, config, progress=False)
    assert list(result.posterior.players) == list(ids) and len(result.models) == 2
    assert "world classes" in result.posterior.notes[-1]


def test_logs_a_match_model_cannot_play_are_refused_by_name(game) -> None:
    policy, factory = game
    ids = np.arange(4)
    w = {int(u): np.array([0.5, 0.5]) for u in ids}
    log = play_matches(policy, factory, deal(ids, 2, "random", seed=1, bots=2), w, seed=1,
                       bot=HeuristicBot())  # fmt: skip
    other = log.lineup.copy()
    first_bot = np.argmax(other == "bot:heuristic", axis=1)
    other[np.arange(len(other)), first_bot] = "bot:random"
    two_kinds = replace(log, lineup=other, metadata={**log.metadata, "bots": {
        "heuristic": log.metadata["bots"]["heuristic"], "random": {}}})  # fmt: skip
    with pytest.raises(ValueError, match="one kind of bot"):
        check_match_log(two_kinds)
    bots_only = record_population(policy, factory, np.array([[0.5, 0.5]]), 2,
                                  bot=HeuristicBot()).trajectories  # fmt: skip
    with pytest.raises(ValueError, match="no other unit"):
        check_match_log(bots_only)
