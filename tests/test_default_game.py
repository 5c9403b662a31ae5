"""One default game: the env, the presets, the shipped policy and the CLIs all play the
sub-rewards the default policy learned; the paper's pair is reached only by naming it."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import arena
from arena import DEFAULT, PAPER, PRESETS, ArenaConfig, VectorArena
from arena.cli import from_namespace
from irl.shipped import (
    PAPER_PAIR_POLICY,
    SHIPPED_CARD,
    SHIPPED_CARD_V2,
    SHIPPED_POLICY,
    SHIPPED_POLICY_V2,
)
from selfplay.checkpoint import ContextualPolicy, save_policy
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PRESETS as PPO_PRESETS
from selfplay.train_config import ppo_from_cli
from selfplay.training import (
    PAPER_RECIPE,
    RECOMMENDED,
    TrainConfig,
    load_arena_policy,
    policy_arena_config,
    to_args,
)

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def v2() -> ContextualPolicy:
    return load_arena_policy(SHIPPED_POLICY_V2)


@pytest.fixture(scope="module")
def paper_pair() -> ContextualPolicy:
    return load_arena_policy(PAPER_PAIR_POLICY)


# ---- the default game is the shipped policy's -----------------------------------------------
def test_every_default_arena_computes_the_shipped_policys_subrewards(v2) -> None:
    card = json.loads(SHIPPED_CARD.read_text())
    assert SHIPPED_POLICY == SHIPPED_POLICY_V2 and SHIPPED_CARD == SHIPPED_CARD_V2
    names = tuple(card["subrewards"])
    assert names == tuple(v2.subreward_names) == ("damage_to_units", "hp_healed")
    assert ArenaConfig().subrewards == DEFAULT.subrewards == names
    assert arena.parallel_env().config.subrewards == names
    assert arena.SingleAgentArena().config.subrewards == names
    assert VectorArena(1).subreward_names == names
    assert PRESETS["default"] == PRESETS["derk_events"] == DEFAULT == policy_arena_config(v2)


def test_the_paper_preset_is_the_default_game_with_the_papers_literal_pair(paper_pair) -> None:
    assert PAPER.subrewards == ("dmg", "heal") and PRESETS["paper"] is PAPER
    assert DEFAULT.replace(subrewards=("dmg", "heal")) == PAPER  # every other field equal
    assert policy_arena_config(paper_pair) == PAPER
    assert PAPER_PAIR_POLICY != SHIPPED_POLICY


def test_a_checkpoint_that_stores_no_arena_is_read_as_the_papers(tmp_path) -> None:
    net = ContextualActorCritic(64, 2, arena.ACTION_NVEC, (8,), seed=0)
    neither = ContextualPolicy.load(save_policy(tmp_path / "old.pt", net, {}))
    assert policy_arena_config(neither) == PAPER
    names_only = ContextualPolicy.load(save_policy(
        tmp_path / "names.pt", net, {"subreward_names": ["damage_to_units", "hp_healed"]}))
    assert policy_arena_config(names_only) == DEFAULT
    assert arena.parallel_env(policy=neither).config == PAPER


# ---- an env built from a policy -------------------------------------------------------------
def test_parallel_env_of_a_policy_plays_its_arena(v2, paper_pair) -> None:
    env = arena.parallel_env(policy=v2, weights={"home_0": [0.9, 0.1]})
    assert env.config == DEFAULT
    obs, infos = env.reset(seed=0)
    steps = 0
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(env.act(v2, obs, infos))
        steps += 1
    assert steps == 150
    assert arena.parallel_env(policy=paper_pair).config == PAPER
    assert arena.parallel_env(policy=paper_pair, max_cycles=20).config == PAPER.replace(
        max_steps=20)
    aec = arena.env(policy=paper_pair)
    aec.reset(seed=0)
    assert aec.unwrapped.config == PAPER
    assert arena.SingleAgentArena(policy=paper_pair, others=paper_pair).config == PAPER


def test_a_config_and_a_policy_that_disagree_are_refused(paper_pair) -> None:
    with pytest.raises(ValueError, match=r"config and policy disagree \(subrewards"):
        arena.parallel_env(config=DEFAULT, policy=paper_pair)
    assert arena.parallel_env(config=PAPER, policy=paper_pair).config == PAPER
    with pytest.raises(ValueError, match=r"trained on sub-rewards \['dmg', 'heal'\]"):
        arena.parallel_env(policy=paper_pair, subrewards=("damage_to_units", "hp_healed"))
    with pytest.raises(ValueError, match="metadata names its arena"):
        arena.parallel_env(policy=lambda obs, w, mask: np.zeros((len(obs), 5), np.int64))


def test_act_refuses_a_policy_trained_on_other_subrewards_naming_both(paper_pair) -> None:
    env = arena.parallel_env()
    obs, infos = env.reset(seed=0)
    for policy in (paper_pair, paper_pair.act):  # the policy or its bound act method
        with pytest.raises(ValueError) as err:
            env.act(policy, obs, infos)
        assert "['dmg', 'heal']" in str(err.value)
        assert "['damage_to_units', 'hp_healed']" in str(err.value)
    with pytest.raises(ValueError, match=r"\['dmg', 'heal'\]"):
        arena.SingleAgentArena(others=paper_pair)

    def plain(obs: np.ndarray, w: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return np.tile([2, 2, 0, 0, 0], (len(obs), 1))

    actions = env.act(plain, obs, infos)  # says nothing about its game: not checked
    assert set(actions) == set(env.agents)


def test_the_recorder_plays_the_arena_of_the_policies_it_is_given(paper_pair) -> None:
    from replays import play_episode
    from selfplay.bots import HeuristicBot

    assert play_episode({0: paper_pair.act}, others=HeuristicBot(), seed=0).config == PAPER
    assert play_episode(HeuristicBot(), seed=0).config == DEFAULT
    with pytest.raises(ValueError, match=r"\['dmg', 'heal'\]"):
        play_episode({0: paper_pair}, DEFAULT, others=HeuristicBot())


# ---- the replay command line ----------------------------------------------------------------
def test_the_replay_cli_records_the_shipped_policy_without_a_preset(tmp_path, capsys) -> None:
    from replays.__main__ import main

    args = ["record", "--policy", str(SHIPPED_POLICY), "--episodes", "1", "--weights",
            "0.8,0.2", "--out"]
    assert main([*args, str(tmp_path / "a")]) == 0
    assert (tmp_path / "a" / "episode_0000_seed0.rrd").stat().st_size > 0
    capsys.readouterr()
    with pytest.raises(SystemExit) as err:  # an explicit preset is checked against the policy
        main([*args, str(tmp_path / "b"), "--preset", "paper"])
    assert "['dmg', 'heal']" in str(err.value) and "damage_to_units" in str(err.value)
    assert not (tmp_path / "b").exists()


# ---- crlirl-train trains the recommended recipe ---------------------------------------------
def _cli_config(*argv: str) -> TrainConfig:
    from selfplay.train import parser

    args = parser().parse_args(["--out", "x", *argv])
    return from_namespace(TrainConfig, args, ppo=ppo_from_cli(args.ppo))


def test_train_defaults_are_the_recommended_recipe() -> None:
    default = TrainConfig(out="x")
    assert _cli_config() == default == TrainConfig(out="x", **RECOMMENDED)
    assert to_args(default) == ["--out", "x"]
    assert default.arena_config() == DEFAULT and default.mode == "shared"
    ppo = default.ppo_config()
    assert ppo == dataclasses.replace(PPO_PRESETS["derk"], total_steps=2_000_000,
                                      episodes_per_update=1, norm_adv_per_context=True)


def test_the_papers_run_is_reached_with_explicit_flags() -> None:
    paper = _cli_config("--arena", "paper", "--mode", "frozen", "--total-steps", "none",
                        "--ppo")
    assert paper == TrainConfig(out="x", **PAPER_RECIPE)
    assert paper.arena_config() == PAPER and paper.mode == "frozen"
    assert paper.ppo_config() == PPO_PRESETS["derk"]  # Table 1's derk column, as it is
    first = _cli_config("--arena", "paper", "--total-steps", "10000000")  # derk_policy.pt's
    assert first.arena_config() == PAPER and first.mode == "shared"
    assert first.ppo_config().norm_adv_per_context and first.ppo_config().total_steps == 10**7
    tweaked = _cli_config("--ppo", "num_epochs=10")  # adds to the recipe, keeps it
    assert tweaked.ppo_config() == dataclasses.replace(TrainConfig(out="x").ppo_config(),
                                                       num_epochs=10)
    for config in (paper, tweaked, TrainConfig(out="x", ppo=("gamma=0.9",))):
        assert _cli_config(*to_args(config)[2:]).ppo_config() == config.ppo_config()


# ---- every --help is true, under the name it was run by -------------------------------------
@pytest.mark.parametrize(("script", "module", "needles"), [
    ("crlirl-train", "selfplay.train", ["episodes_per_update (int = 1)",
                                        "num_epochs (int = 20)", "(default: shared)"]),
    ("crlirl-arena", "arena", ["the default) or random"]),
    ("crlirl-replay", "replays", ["record", "--policy", "--preset", "--weights"]),
])
def test_each_cli_help_names_its_prog_and_tells_the_defaults(script, module, needles) -> None:
    exe = BIN / script
    assert exe.exists(), f"{exe}: install the package (pip install -e .)"
    for cmd, prog in (([str(exe)], script), ([sys.executable, "-m", module],
                                             f"python -m {module}")):
        res = subprocess.run([*cmd, "--help"], cwd=ROOT, capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 0, res.stderr
        assert res.stdout.startswith(f"usage: {prog} "), res.stdout[:200]
        text = " ".join(res.stdout.split())
        for needle in needles:
            assert needle in text, needle
