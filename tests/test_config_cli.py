"""Configuration dataclasses document their fields, and the command lines are built from them."""

import dataclasses

import pytest

from arena.cli import field_docs, parse_overrides
from arena.config import ArenaConfig
from arena.navigation import NavConfig
from irl.airl import AIRLConfig
from irl.gradient import IRLConfig
from selfplay.ppo import PPOConfig
from selfplay.schedule import SelfPlayConfig
from selfplay.train import parser
from selfplay.training import TrainConfig


@pytest.mark.parametrize("cls", [ArenaConfig, NavConfig, PPOConfig, IRLConfig, AIRLConfig,
                                 SelfPlayConfig, TrainConfig])
def test_every_config_field_has_a_docstring(cls) -> None:
    docs = field_docs(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
    assert not missing, f"{cls.__name__} fields without a docstring: {missing}"


def test_ppo_overrides_are_typed_from_the_annotations() -> None:
    got = parse_overrides(PPOConfig, ["num_epochs=10", "norm_adv=false", "target_kl=none",
                                      "actor_lr=1e-3", "hidden_sizes=128,32"])
    assert got == {"num_epochs": 10, "norm_adv": False, "target_kl": None, "actor_lr": 1e-3,
                   "hidden_sizes": (128, 32)}
    assert type(got["num_epochs"]) is int
    with pytest.raises(ValueError, match="expected KEY=VALUE with KEY one of"):
        parse_overrides(PPOConfig, ["epochs=3"])
    with pytest.raises(ValueError, match="num_epochs: expected int, got 'ten'"):
        parse_overrides(PPOConfig, ["num_epochs=ten"])
    with pytest.raises(ValueError, match="norm_adv: expected bool"):
        parse_overrides(PPOConfig, ["norm_adv=maybe"])


def test_train_help_shows_the_field_docstrings(capsys) -> None:
    with pytest.raises(SystemExit):
        parser().parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "Updates between atomic checkpoints." in text  # TrainConfig.checkpoint_every
    assert "N_epoch, Table 1: passes over the rollout per update." in text  # PPOConfig


def test_bad_train_options_fail_before_any_work(capsys, tmp_path) -> None:
    from selfplay.train import main

    for argv, needle in ((["--mode", "solo"], "TrainConfig.mode"),
                         (["--ppo", "num_epochs=0"], "PPOConfig.num_epochs must be a positive"),
                         (["--checkpoint-every", "0"], "TrainConfig.checkpoint_every")):
        with pytest.raises(SystemExit):
            main(["--out", str(tmp_path / "run"), *argv])
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
