"""Issue 24, checkpoints that prove they are intact: a policy or trainer checkpoint whose
tensors changed on disk is refused as corrupt, naming the file, by every loader (the API,
gradient IRL, the demo, the replays); empty and cut-off files say so; the shipped files,
written before the digest, still load, and the digest is the response models' key."""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from arena import OBSERVATION_NAMES
from irl.response import policy_sha256
from irl.shipped import DEFAULT_POLICY
from selfplay.checkpoint import (
    ContextualPolicy,
    load_policy,
    load_trainer_state,
    save_policy,
    save_trainer_state,
    state_sha256,
)
from selfplay.policy import ContextualActorCritic

SHIPPED = sorted(Path(DEFAULT_POLICY).parent.glob("*.pt"))


def flip_tensor_bytes(path: Path, count: int = 40) -> None:
    """Flip ``count`` bytes inside the largest tensor record of a torch zip, leaving the
    archive itself readable (torch does not check the records' CRC)."""
    with zipfile.ZipFile(path) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename),
                   key=lambda i: i.file_size)
    raw = bytearray(path.read_bytes())
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26:
                                                   info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    for j in range(count):
        raw[start + 7 * j] ^= 0xFF
    path.write_bytes(bytes(raw))


@pytest.fixture
def arena_policy(tmp_path: Path) -> Path:
    """A checkpoint of the default game (home_0's observation, the default sub-rewards)."""
    shipped = ContextualPolicy.load(DEFAULT_POLICY)
    pol = ContextualActorCritic(64, 2, np.array([5, 5, 5, 4, 8]), seed=0)
    meta = {k: v for k, v in shipped.metadata.items() if k != "architecture"}
    return save_policy(tmp_path / "policy.pt", pol, meta)


def test_a_saved_policy_records_the_digest_its_response_models_are_keyed_on(arena_policy):
    payload = torch.load(arena_policy, weights_only=True)
    policy = ContextualPolicy.load(arena_policy)
    assert payload["tensors_sha256"] == policy_sha256(policy)
    assert payload["tensors_sha256"] == state_sha256(policy.module.state_dict())


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_checkpoints_load_and_a_digest_matches_where_there_is_one(path: Path):
    payload = torch.load(path, weights_only=True)
    policy = ContextualPolicy.load(path)
    if path.name in ("derk_policy.pt", "derk_policy_v2.pt"):  # written before digests
        assert "tensors_sha256" not in payload
    else:
        assert payload["tensors_sha256"] == policy_sha256(policy)
    load_policy(path)


def test_flipped_bytes_are_refused_as_corrupt_by_every_loader(arena_policy, tmp_path, capsys):
    from irl.demo import main as demo_main
    from replays.__main__ import main as replay_main

    flip_tensor_bytes(arena_policy)
    with pytest.raises(ValueError, match=f"{arena_policy}: corrupt policy checkpoint"):
        load_policy(arena_policy)
    with pytest.raises(SystemExit) as err:
        replay_main(["record", "--policy", str(arena_policy), "--out", str(tmp_path / "r")])
    assert err.value.code == 2 and "corrupt" in str(err.value)
    assert demo_main(["--policy", str(arena_policy), "--out", str(tmp_path / "demo"),
                      "--no-progress"]) == 2
    assert "corrupt policy checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()


def test_gradient_irl_refuses_a_corrupt_policy(tmp_path, capsys):
    from arena.navigation import NavConfig, VectorNavigation
    from irl.demos import save_demos
    from irl.infer import main as infer_main
    from irl.population import record_population
    from irl.trajectories import env_config_dict

    def factory(n: int) -> VectorNavigation:
        return VectorNavigation(n, NavConfig(dims=2, num_goals=2, max_steps=20))

    env = factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=2)
    meta = {"observation_names": list(env.observation_names),
            "subreward_names": list(env.subreward_names), "env_config": env_config_dict(env)}
    ckpt = save_policy(tmp_path / "pol.pt", pol, meta)
    pop = record_population(pol, factory, np.array([[0.2, 0.8]]), episodes=3, seed=0)
    demos = save_demos(tmp_path / "demos.npz", pop.trajectories)
    flip_tensor_bytes(ckpt)
    assert infer_main(["--policy", str(ckpt), "--demos", str(demos), "--out",
                       str(tmp_path / "out"), "--method", "gradient", "--iterations", "2",
                       "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{ckpt}: corrupt policy checkpoint" in err and len(err.strip().splitlines()) == 1


def test_empty_and_truncated_checkpoints_say_so(arena_policy, tmp_path):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    unreadable = "not a readable policy checkpoint"
    with pytest.raises(ValueError, match=f"empty.pt: {unreadable}: file is empty"):
        load_policy(empty)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(arena_policy.read_bytes()[:5000])
    with pytest.raises(ValueError, match=f"cut.pt: {unreadable}: truncated at byte 5000"):
        load_policy(cut)
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_policy(tmp_path / "missing.pt")


def test_a_trainer_checkpoint_proves_it_is_intact(tmp_path):
    state = {"weights": torch.arange(4096, dtype=torch.float32), "update": 3,
             "rng": torch.zeros(8, dtype=torch.uint8), "nested": {"a": [torch.ones(2), 1.5]}}
    path = save_trainer_state(tmp_path / "checkpoint.pt", state)
    assert load_trainer_state(path)["update"] == 3
    flip_tensor_bytes(path)
    with pytest.raises(ValueError, match="checkpoint.pt: corrupt trainer checkpoint"):
        load_trainer_state(path)


def test_observation_names_are_kept(arena_policy):
    assert ContextualPolicy.load(arena_policy).observation_names == list(OBSERVATION_NAMES)
