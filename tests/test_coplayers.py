"""The world a model assumes is part of the model: demonstrations whose co-players (who
played the other units) differ from a response model's or a gradient-IRL run's are refused,
naming both sides, unless the user overrides the check, and the results then say so."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import irl
from arena import VectorArena
from irl.infer import main as infer_main
from irl.lineup import World, stored_world, world_of
from irl.population import record_population
from irl.response import load_response
from irl.shipped import DEFAULT_POLICY, response_files
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.training import load_arena_policy, policy_arena_config

TEAMS = ("home",) * 3 + ("away",) * 3


def _players(path: Path, bot: object) -> Path:
    policy = load_arena_policy(DEFAULT_POLICY)
    config = policy_arena_config(policy)
    pop = record_population(policy, lambda n: VectorArena(n, config), np.array([[0.8, 0.2],
                            [0.3, 0.7]]), 8, seed=5, bot=bot)  # fmt: skip
    return irl.save_demos(path, pop.trajectories)


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("coplayers")
    return {"heuristic": _players(root / "heuristic.npz", HeuristicBot()),
            "random": _players(root / "random.npz", RandomBot()),
            "far": _players(root / "far.npz", HeuristicBot(threshold=6.0))}


def test_the_shipped_models_assume_heuristic_bots_on_the_other_five_units() -> None:
    for path in response_files(DEFAULT_POLICY):
        model = load_response(path)
        assert stored_world(model.info, model.env_config) == world_of(TEAMS, 0, HeuristicBot())
    world = world_of(TEAMS, 0, HeuristicBot())
    assert world.summary() == "teammates 2 x bot:heuristic; opponents 3 x bot:heuristic"
    assert world_of(("agent",), 0, None) == World(())


def test_matching_co_players_pass_without_a_note(demos: dict[str, Path]) -> None:
    post = irl.infer_weights(demos["heuristic"], from_actions=False)  # no note of that either
    assert post.notes == () and len(post) == 2


@pytest.mark.parametrize(("kind", "said"), [
    ("random", "opponents 3 x bot:random"),
    ("far", "bot:heuristic with parameters {'threshold': 0.2}"),
])
def test_other_co_players_are_refused_naming_both_sides(demos: dict[str, Path], kind: str,
                                                        said: str) -> None:
    with pytest.raises(ValueError) as err:
        irl.infer_weights(demos[kind])
    text = str(err.value)
    assert said in text and "teammates 2 x bot:heuristic; opponents 3 x bot:heuristic" in text
    assert "--ignore-coplayers" in text
    post = irl.infer_weights(demos[kind], ignore_coplayers=True, from_actions=False)
    assert len(post.notes) == 1 and post.notes[0].startswith("overridden:")


def test_a_version_1_file_gets_a_note_naming_the_assumption(demos: dict[str, Path]) -> None:
    d = irl.load_demos(demos["heuristic"])
    v1 = replace(d, **dict.fromkeys(irl.Trajectories.LINEUP))
    post = irl.infer_weights(v1, coplayers="model",  # auto: the co-player library
                             from_actions=False)
    assert len(post.notes) == 1 and "schema version 1" in post.notes[0]
    assert "opponents 3 x bot:heuristic" in post.notes[0]


def test_the_command_line_refuses_and_overrides(demos: dict[str, Path], tmp_path: Path,
                                                capsys) -> None:
    args = ["--demos", str(demos["random"]), "--no-progress"]
    assert infer_main([*args, "--out", str(tmp_path / "a")]) == 2
    assert "co-players differ" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert infer_main([*args, "--out", str(tmp_path / "b"), "--ignore-coplayers"]) == 0
    assert "note: overridden:" in capsys.readouterr().err
    summary = json.loads((tmp_path / "b" / "recovered_weights.json").read_text())["summary"]
    assert summary["coplayers"]["notes"][0].startswith("overridden:")
    assert summary["coplayers"]["assumed"]["cells"][-1] == "opponent:bot:heuristic"
    # Gradient IRL simulates heuristic bots too: the same refusal.
    assert infer_main([*args, "--out", str(tmp_path / "c"), "--method", "gradient",
                       "--iterations", "1"]) == 2
    assert "gradient-IRL simulations" in capsys.readouterr().err


def test_a_model_simulated_against_random_bots_refuses_heuristic_demos(
        demos: dict[str, Path], tmp_path: Path) -> None:
    from irl.response.__main__ import main as response_main

    out = tmp_path / "random.response.npz"
    assert response_main(["--policy", str(DEFAULT_POLICY), "--out", str(out), "--bot",
                          "random", "--episodes", "2", "--grid", "4", "--no-progress"]) == 0
    model = load_response(out)
    assert model.info["world"]["cells"][-1] == "opponent:bot:random"
    with pytest.raises(ValueError, match="opponents 3 x bot:heuristic"):
        irl.infer_weights(demos["heuristic"], response=[out])
    with pytest.raises(ValueError, match="different worlds"):
        irl.infer_weights(demos["heuristic"], response=[out, response_files(DEFAULT_POLICY)[1]])
