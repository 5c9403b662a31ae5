"""Unknown co-players (irl/coplayers.py): who played the other units becomes a nuisance level
inferred per player over a library of worlds, with its probability and a flag for players
no world fits."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import irl
from arena import VectorArena
from irl.coplayers import (
    KINDS,
    coplayer_probability,
    infer_unknown_coplayers,
    library_files,
    simulate_library,
    unknown_coplayers,
    use_library,
)
from irl.coplayers import main as library_main
from irl.infer import main as infer_main
from irl.population import record_population
from irl.response import DesignConfig
from irl.shipped import DEFAULT_POLICY, response_files
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.training import load_arena_policy, policy_arena_config

W = np.array([[0.9, 0.1], [0.5, 0.5], [0.1, 0.9]])


def _v1(traj: irl.Trajectories) -> irl.Trajectories:
    return replace(traj, **dict.fromkeys(irl.Trajectories.LINEUP))


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the default policy with the shipped heuristic-bot models and a small
    library of its own beside it."""
    root = tmp_path_factory.mktemp("library")
    policy = root / "p.pt"
    shutil.copy(DEFAULT_POLICY, policy)
    for src, name in zip(response_files(DEFAULT_POLICY), ("p.response.npz",
                                                          "p.greedy.response.npz"), strict=True):
        shutil.copy(src, root / name)
    simulate_library(policy, DesignConfig(episodes=64, grid=5), progress=False)
    return policy


@pytest.fixture(scope="module")
def players() -> dict[str, irl.Trajectories]:
    policy = load_arena_policy(DEFAULT_POLICY)
    config = policy_arena_config(policy)
    factory = lambda n: VectorArena(n, config)  # noqa: E731
    return {name: record_population(policy, factory, W, 48, seed=7, bot=bot).trajectories
            for name, bot in (("heuristic", HeuristicBot()), ("random", RandomBot()))}


def test_the_library_lies_beside_the_policy_and_names_its_worlds(library: Path) -> None:
    files = library_files(library)
    assert set(files) == set(KINDS)
    assert files["bot:random"][0].name == "p.vs-random.response.npz"
    pop = irl.load_response(files["population"][0])
    assert pop.info["world"]["cells"][0] == "team:player"


def test_the_kind_of_co_player_is_inferred_per_player(library: Path, players) -> None:
    for kind, traj in players.items():
        post = infer_unknown_coplayers(_v1(traj), load_arena_policy(library), library)
        prob = coplayer_probability(post)
        assert set(prob) == set(KINDS)
        np.testing.assert_allclose(sum(prob.values()), 1.0)
        assert np.all(prob[f"bot:{kind}"] > 0.5), (kind, prob)
        assert "co-players unknown" in post.notes[-1]
        assert post.fit_p is not None and post.misfit.shape == (len(W),)
        cols = post.columns()
        assert "p_sampled@bot:random" in cols and "fit_p" in cols


def test_auto_uses_the_library_only_where_the_log_does_not_say(library: Path,
                                                               players) -> None:
    traj = players["heuristic"]
    assert unknown_coplayers(_v1(traj)) and not unknown_coplayers(traj)
    unknown = replace(traj, lineup=np.where(traj.lineup == "bot:heuristic", "unknown",
                                            traj.lineup))  # fmt: skip
    assert unknown_coplayers(unknown)
    assert use_library("auto", _v1(traj), library, response_given=False)
    assert not use_library("auto", traj, library, response_given=False)
    assert not use_library("auto", _v1(traj), library, response_given=True)
    assert not use_library("model", _v1(traj), library, response_given=False)
    with pytest.raises(ValueError, match="no response models"):
        use_library("library", traj, library, response_given=True)
    with pytest.raises(ValueError, match="one of"):
        use_library("bots", traj, library, response_given=False)
    post = irl.infer_weights(_v1(traj), policy=library)
    assert any("co-players unknown" in n for n in post.notes)
    assert post.from_actions is not None  # the players are tested and read as elsewhere
    notes = irl.infer_weights(traj, policy=library).notes
    assert [n for n in notes if "read from their actions" not in n] == []
    # Asked to assume the models' world, a version-1 file gets the old note instead.
    model = irl.infer_weights(_v1(traj), policy=library, coplayers="model")
    assert "schema version 1" in model.notes[0]


def test_the_command_line_writes_the_kinds_and_refuses_a_missing_library(
        library: Path, players, tmp_path: Path, capsys) -> None:
    demos = irl.save_demos(tmp_path / "v1.npz", _v1(players["random"]))
    args = ["--demos", str(demos), "--policy", str(library), "--no-progress"]
    assert infer_main([*args, "--out", str(tmp_path / "a")]) == 0
    assert "co-players unknown" in capsys.readouterr().err
    payload = json.loads((tmp_path / "a" / "recovered_weights.json").read_text())
    assert payload["summary"]["coplayers"]["assumed"] == "library"
    assert all(r["p_sampled@bot:random"] > 0.5 for r in payload["users"])
    assert not any(r["misfit"] for r in payload["users"])
    # Assuming heuristic bots instead, the table flags the players no w reproduces.
    assert infer_main([*args, "--coplayers", "model", "--out", str(tmp_path / "m")]) == 0
    assumed = json.loads((tmp_path / "m" / "recovered_weights.json").read_text())
    assert any(r["misfit"] for r in assumed["users"])
    assert "misfit" in capsys.readouterr().out
    bare = tmp_path / "bare.pt"
    shutil.copy(DEFAULT_POLICY, bare)
    assert infer_main(["--demos", str(demos), "--policy", str(bare), "--coplayers", "library",
                       "--out", str(tmp_path / "b")]) == 2
    assert "python -m irl.coplayers" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_the_library_command_refuses_a_place_it_cannot_write_before_simulating(tmp_path: Path
                                                                                ) -> None:
    policy = tmp_path / "p.pt"
    shutil.copy(DEFAULT_POLICY, policy)
    (tmp_path / "p.vs-random.response.npz").mkdir()  # a folder where a file must go
    with pytest.raises(SystemExit) as err:
        library_main(["--policy", str(policy), "--episodes", "2", "--grid", "2",
                      "--no-progress"])
    assert err.value.code == 2
    assert not (tmp_path / "p.vs-population.response.npz").exists()
