"""irl.record: every env view recorded into a demonstrations file that loads as it is, with
who played every unit; the CLI; bad input refused before anything is played; the worked
examples of the package docstring, run exactly as written."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

import arena
import irl.record
from arena import OBSERVATION_NAMES, ArenaConfig, VectorArena
from arena.rollout import Rollout
from irl.demos import load_demos, parts_folder
from irl.lineup import world
from irl.record import (
    BatchRecorder,
    RecordDemos,
    RecordDemosParallel,
    record_aec,
    record_policy,
)
from irl.record.__main__ import main as record_main
from irl.trajectories import env_config_dict
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.policy import ContextualActorCritic

BOT = HeuristicBot()
STEPS = 30  # short matches: every test here plays a few


def _play_parallel(env, matches: int, weights: dict | None = None) -> list[dict]:
    """HeuristicBot on every unit; returns per match what the env showed each unit."""
    seen = []
    for m in range(matches):
        obs, infos = env.reset(seed=m, options={"weights": weights} if weights else None)
        per = {a: {"obs": [], "phi": []} for a in env.possible_agents}
        while env.agents:
            acts = env.act(BOT, obs, infos)
            for a in acts:
                per[a]["obs"].append(np.asarray(obs[a])[:64])
            obs, _, _, _, infos = env.step(acts)
            for a in acts:
                per[a]["phi"].append(infos[a]["subrewards"])
        seen.append(per)
    return seen


def _no_leftovers(path: Path) -> None:
    assert not parts_folder(path).exists()
    assert sorted(p.name for p in path.parent.iterdir() if p.name.startswith(".")) == []


def test_parallel_env_round_trip_with_a_player_mapping(tmp_path: Path) -> None:
    out = tmp_path / "par.npz"
    env = RecordDemosParallel(arena.parallel_env(max_cycles=STEPS), out,
                              units=["home_0", "away_1"], players={"home_0": 3, "away_1": 5},
                              user_names={3: "alice", 5: "bob"}, true_weights="env",
                              others={"home_1": BOT, "away_2": "player:9"})  # fmt: skip
    seen = _play_parallel(env, 3, weights={"home_0": [0.7, 0.3]})
    env.close()
    assert env.path == out
    _no_leftovers(out)
    d = load_demos(out, expect={"observation_names": list(OBSERVATION_NAMES)})
    cfg = ArenaConfig(max_steps=STEPS)
    assert d.metadata["env_config"] == env_config_dict(VectorArena(1, cfg))
    assert d.metadata["env_config"]["env"] == "VectorArena"
    assert d.metadata["action_nvec"] == [5, 5, 5, 4, 8]
    assert d.metadata["user_names"] == ["alice", "bob"] and d.metadata["user_ids"] == [3, 5]
    assert d.metadata["unit_teams"] == ["home"] * 3 + ["away"] * 3
    assert d.num_episodes == 6 and d.matches.tolist() == [0, 0, 1, 1, 2, 2]
    assert d.units.tolist() == [0, 4] * 3 and d.users.tolist() == [3, 5] * 3
    assert list(d.lineup[0]) == ["player:3", "bot:heuristic", "unknown", "unknown",
                                 "player:5", "player:9"]  # fmt: skip
    assert d.metadata["bots"] == {"heuristic": {"threshold": 2.0 / 30.0}}
    np.testing.assert_allclose(d.weights[d.units == 0], [[0.7, 0.3]] * 3)
    np.testing.assert_allclose(d.weights[d.units == 4], [[0.5, 0.5]] * 3)
    for e in range(d.num_episodes):  # exactly what the env showed, the unit's steps only
        unit = arena.AGENT_NAMES[d.units[e]]
        got = seen[d.matches[e]][unit]
        n = d.lengths[e]
        assert n == len(got["obs"]) <= STEPS
        np.testing.assert_array_equal(d.obs[e, :n], np.stack(got["obs"]))
        np.testing.assert_array_equal(d.subrewards[e, :n], np.stack(got["phi"]))
        assert not d.obs[e, n:].any()
    # The teams a model of the world sees from each recorded unit.
    seen_from = [sorted(w) for w in world(d.lineup, d.units, d.metadata["unit_teams"])]
    assert seen_from[0] == ["opponent:player", "opponent:player", "opponent:unknown",
                            "team:bot:heuristic", "team:unknown"]  # fmt: skip
    assert seen_from[1] == ["opponent:bot:heuristic", "opponent:player", "opponent:unknown",
                            "team:player", "team:unknown"]  # fmt: skip


def test_aec_env_records_what_the_parallel_env_records(tmp_path: Path) -> None:
    kwargs = {"units": ["home_2", "away_0"], "players": lambda match, unit: 10 * match +
              (unit == "away_0"), "others": BOT}  # fmt: skip
    par = RecordDemosParallel(arena.parallel_env(max_cycles=STEPS), tmp_path / "p.npz", **kwargs)
    _play_parallel(par, 2)
    par.close()
    aec = record_aec(arena.env(max_cycles=STEPS), tmp_path / "a.npz", **kwargs)
    for m in range(2):
        aec.reset(seed=m)
        for _ in aec.agent_iter():
            obs, _, term, trunc, info = aec.last()
            mask = None if term or trunc else np.concatenate(info["action_mask"])[None] > 0
            aec.step(None if term or trunc else BOT(obs[None, :64], None, mask)[0])
    aec.close()
    p, a = load_demos(tmp_path / "p.npz"), load_demos(tmp_path / "a.npz")
    assert p.users.tolist() == [0, 1, 10, 11]
    for name in ("obs", "actions", "subrewards", "lengths", "final_obs", "users", "matches",
                 "units", "lineup"):
        np.testing.assert_array_equal(getattr(a, name), getattr(p, name), err_msg=name)


def test_the_one_unit_view_describes_its_own_other_units(tmp_path: Path) -> None:
    env = RecordDemos(arena.SingleAgentArena(agent="away_1", others=BOT, weights=[0.9, 0.1],
                                             max_steps=STEPS),
                      tmp_path / "one.npz", players=4, true_weights="env")  # fmt: skip
    lengths = []
    for m in range(2):
        obs, info = env.reset(seed=m)
        done, n = False, 0
        while not done:
            obs, _, term, trunc, info = env.step(BOT(obs[None, :64], None, None)[0])
            done, n = term or trunc, n + 1
        lengths.append(n)
    env.close()
    d = load_demos(tmp_path / "one.npz")
    assert d.lengths.tolist() == lengths and d.users.tolist() == [4, 4]
    assert d.units.tolist() == [4, 4] and d.lineup[0, 4] == "player:4"
    assert set(np.delete(d.lineup[0], 4)) == {"bot:heuristic"}
    np.testing.assert_allclose(d.weights, [[0.9, 0.1]] * 2)
    np.testing.assert_array_equal(d.obs[0, :d.lengths[0]].shape, (lengths[0], 64))
    # Its default others act uniformly at random, unmasked: not selfplay's RandomBot.
    rnd = RecordDemos(arena.SingleAgentArena(max_steps=5), tmp_path / "rnd.npz")
    rnd.reset(seed=0)
    for _ in range(5):
        rnd.step(rnd.action_space.sample())
    rnd.close()
    r = load_demos(tmp_path / "rnd.npz")
    assert set(r.lineup[0, 1:]) == {"bot:unmasked_random"} and np.isnan(r.weights).all()


def test_a_batched_env_through_the_rollout_hook(tmp_path: Path) -> None:
    env = VectorArena(2, ArenaConfig(max_steps=STEPS))
    rollout = Rollout(env, [(np.arange(env.num_agents), BOT)])
    with BatchRecorder(env, tmp_path / "b.npz", units=["home_0", "away_2"], others=BOT,
                       players=lambda match, unit: 2 * match + (unit == "away_2"),
                       user_names={0: "zero"}) as rec:  # fmt: skip
        rollout.reset(seed=0)
        finished = []
        for step in rollout.play():
            finished += rec.after_step(step)
            if len(finished) >= 3:
                break
    d = load_demos(tmp_path / "b.npz")
    # Matches are numbered as they start, slots in order; both slots' time limits end
    # together, so the step that finished the third match finished the fourth too.
    assert finished == [0, 1, 2, 3] and d.matches.tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert d.users.tolist() == list(range(8)) and d.metadata["user_names"][0] == "zero"
    assert np.isnan(d.weights).all()  # real players unless the caller says
    assert all(list(d.lineup[e, [1, 2, 3, 4]]) == ["bot:heuristic"] * 4
               for e in range(d.num_episodes))  # fmt: skip
    assert d.lengths.max() <= STEPS and d.metadata["env_config"]["max_steps"] == STEPS


def test_record_policy_is_the_same_file_whatever_the_batching(tmp_path: Path) -> None:
    env = VectorArena(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    factory = lambda n: VectorArena(n, ArenaConfig(max_steps=STEPS))  # noqa: E731
    w = [[0.8, 0.2], [0.4, 0.6], [0.1, 0.9]]
    files = [record_policy(factory, tmp_path / f"{s}.npz", pol, w, 2, units=["home_0", "home_1"],
                           others=RandomBot(), user_ids=[7, 8, 9], seed=3, max_slots=s)
             for s in (1, 2)]  # fmt: skip
    a, b = (load_demos(f) for f in files)
    for name in ("obs", "actions", "subrewards", "lengths", "users", "matches", "lineup"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert np.bincount(a.users)[7:].tolist() == [2, 2, 2]  # every player 2 episodes
    np.testing.assert_allclose(a.weights, np.array(w)[a.users - 7])


def test_mo_gymnasium_envs_both_ways(tmp_path: Path) -> None:
    mo_gym = pytest.importorskip("mo_gymnasium")
    from arena.mo_gymnasium_env import MOGymnasiumBatch

    factory = lambda n: MOGymnasiumBatch("deep-sea-treasure-v0", n, max_episode_steps=12)  # noqa: E731
    pol = ContextualActorCritic(2, 2, np.array([4]), seed=0)
    path = record_policy(factory, tmp_path / "batched.npz", pol, [[1.0, 0.0], [0.3, 0.7]], 3)
    d = load_demos(path)
    assert d.metadata["env_config"] == factory(1).config_dict()
    assert d.metadata["unit_names"] == ["agent"] and d.lineup.shape == (6, 1)
    np.testing.assert_allclose(d.subrewards[..., 1].sum(1), -d.lengths)  # -1 per step
    # The Gymnasium wrapper of the raw env: the adapter's features and config.
    env = RecordDemos(mo_gym.make("deep-sea-treasure-v0", max_episode_steps=12),
                      tmp_path / "gym.npz", true_weights=[0.5, 0.5], players=2)
    obs, _ = env.reset(seed=0)
    raw = [obs]
    for a in (3, 3, 1, 1, 1):  # right, right, down to the treasure of column 2
        obs, r, term, trunc, _ = env.step(a)
        raw.append(obs)
    assert term
    env.close()
    g = load_demos(tmp_path / "gym.npz")
    assert g.metadata["env_config"] == d.metadata["env_config"] and g.lengths.tolist() == [5]
    np.testing.assert_allclose(g.obs[0, :5], (np.array(raw[:5]) - 5.5) / 5.5, rtol=1e-6)
    np.testing.assert_array_equal(g.actions[0, :5, 0], [3, 3, 1, 1, 1])
    assert g.subrewards[0, 4, 0] == pytest.approx(11.5)
    with pytest.raises(ValueError, match="has no weights"):
        RecordDemos(mo_gym.make("deep-sea-treasure-v0"), tmp_path / "x.npz", true_weights="env")


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"units": ["home_9"]}, "distinct unit names"),
    ({"players": {"home_0": 1}}, r"no id for the recorded unit\(s\) \['home_1'"),
    ({"players": {"home_0": 1, "home_1": 2, "centre": 3}}, r"unknown unit\(s\) \['centre'\]"),
    ({"units": ["home_0", "home_1"], "players": {"home_0": -1, "home_1": 2}}, "an integer >= 0"),
    ({"players": 4}, "one id for 6 recorded units"),
    ({"units": ["home_0"], "others": "bot:heuristic!"}, "none of player:<id>"),
    ({"units": ["home_0"], "others": {"home_0": BOT}}, "are recorded units"),
    ({"true_weights": [0.5, 0.6]}, "summing to 1"),
    ({"true_weights": "truth"}, "expected None, 'env'"),
])
def test_bad_recorder_arguments_are_refused_before_any_play(tmp_path: Path, kwargs: dict,
                                                           match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RecordDemosParallel(arena.parallel_env(), tmp_path / "bad.npz", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_one_player_on_two_units_of_a_match_is_refused(tmp_path: Path) -> None:
    env = RecordDemosParallel(arena.parallel_env(max_cycles=3), tmp_path / "d.npz",
                              units=["home_0", "home_1"], players=lambda match, unit: 1,
                              others=BOT)  # fmt: skip
    with pytest.raises(ValueError, match="one player on two units"):
        _play_parallel(env, 1)


def test_cli_records_simulated_players(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cli.npz"
    assert record_main(["--weights", "0.8,0.2", "0.2,0.8", "--episodes", "1", "--units",
                        "home_0", "away_0", "--user-ids", "5", "6", "--user-names", "alice",
                        "bob", "--seed", "1", "--out", str(out), "--no-progress"]) == 0
    assert "wrote 2 episodes of 2 players (1 matches)" in capsys.readouterr().out
    d = load_demos(out)
    assert list(d.lineup[0]) == ["player:5", "bot:heuristic", "bot:heuristic", "player:6",
                                 "bot:heuristic", "bot:heuristic"]  # fmt: skip
    assert d.metadata["user_names"] == ["alice", "bob"]
    np.testing.assert_allclose(d.weights, [[0.8, 0.2], [0.2, 0.8]])
    _no_leftovers(out)


@pytest.mark.parametrize(("args", "match"), [
    (["--weights", "0.8,x"], "comma-separated numbers"),
    (["--weights", "0.5,0.6"], "summing to 1"),
    (["--weights", "0.8,0.2", "--user-ids", "1", "2"], "2 given for 1 players"),
    (["--weights", "0.5,0.3,0.2"], "the policy's game has 2 sub-rewards"),
    (["--weights", "0.8,0.2", "--units", "goalie"], "distinct unit names"),
    (["--weights", "0.8,0.2", "--units", "home_0", "home_1"], "at least 2 players"),
    (["--weights", "0.8,0.2", "--co-policy", str(irl.shipped.PAPER_PAIR_POLICY)],
     "plays another game"),
    (["--weights", "0.8,0.2", "--policy", "no_such_policy.pt"], "no_such_policy.pt"),
])
def test_cli_refuses_bad_input_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture,
                                               args: list[str], match: str) -> None:
    out = tmp_path / "x.npz"
    try:
        code = record_main([*args, "--out", str(out), "--no-progress"])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    assert re.search(match, capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def _doc_block(i: int) -> str:
    return textwrap.dedent(re.findall(r"::\n\n((?:    .*\n|\n)+)", irl.record.__doc__)[i])


def test_worked_example_pettingzoo_to_intervals(tmp_path: Path, monkeypatch, capsys) -> None:
    """The package docstring's first example, exactly: two players of the shipped policy
    against heuristic bots, inferred with the shipped response models."""
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(_doc_block(0), "irl.record example 1", "exec"), scope)
    post = scope["posterior"]
    assert post.players.tolist() == [0, 1]
    assert post.lower[0, 0] <= 0.8 <= post.upper[0, 0]  # alice
    assert post.lower[1, 0] <= 0.2 <= post.upper[1, 0]  # bob
    assert post.mean[0, 0] > post.mean[1, 0] + 0.3
    assert "w_hat_damage_to_units" in capsys.readouterr().out


def test_worked_example_mo_gymnasium_to_intervals(tmp_path: Path, monkeypatch) -> None:
    pytest.importorskip("mo_gymnasium")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(_doc_block(1), "irl.record example 2", "exec"), scope)
    post = scope["posterior"]
    assert post.lower[0, 0] <= 0.9 <= post.upper[0, 0]
    assert post.lower[1, 0] <= 0.2 <= post.upper[1, 0]
    assert load_demos("dst.npz").metadata["user_names"] == ["alice", "bob"]


def test_cli_co_policy_is_named_by_its_hash_and_weights(tmp_path: Path) -> None:
    from irl.response.model import policy_sha256
    from selfplay.checkpoint import ContextualPolicy

    out = tmp_path / "co.npz"
    assert record_main(["--weights", "0.6,0.4", "--episodes", "1", "--co-policy",
                        str(irl.DEFAULT_POLICY), "--co-weights", "0.9,0.1", "--out", str(out),
                        "--no-progress"]) == 0  # fmt: skip
    d = load_demos(out)
    sha = policy_sha256(ContextualPolicy.load(irl.DEFAULT_POLICY))
    assert set(d.lineup[0, 1:]) == {f"policy:{sha}"} and sha in d.metadata["policies"]
    np.testing.assert_allclose(d.lineup_weights[0, 1:], [[0.9, 0.1]] * 5)
    assert np.isnan(d.lineup_weights[0, 0]).all()
