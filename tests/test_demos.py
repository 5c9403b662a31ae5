"""The trajectory type (irl/trajectories.py) and the demonstrations format (irl/demos.py)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from arena.navigation import NavConfig, VectorNavigation
from irl.demos import OPTIONAL_MEMBERS, load_demos, members, save_demos, user_names
from irl.rollouts import simulate
from irl.trajectories import Trajectories
from selfplay.policy import ContextualActorCritic

CFG = NavConfig(dims=2, num_goals=2, max_steps=6)


@pytest.fixture(scope="module")
def traj() -> Trajectories:
    env = VectorNavigation(3, CFG)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    w = np.array([[0.2, 0.8], [0.5, 0.5], [0.9, 0.1]])
    return simulate(env, pol, w, episodes=2, seed=4, users=np.array([7, 3, 5]))


def test_trajectories_methods(traj: Trajectories) -> None:
    assert traj.obs.shape == (6, 6, 6) and traj.obs.dtype == np.float32
    assert traj.actions.dtype == np.int64 and traj.weights.dtype == np.float64
    np.testing.assert_array_equal(traj.users, [7, 7, 3, 3, 5, 5])
    np.testing.assert_array_equal(traj.lengths, 6)
    np.testing.assert_allclose(traj.returns(), traj.subrewards.sum(1), rtol=1e-6)
    assert np.all(traj.returns() < 0)  # negative squared distances
    assert traj.for_user(3).num_episodes == 2 and traj.for_user(99).num_episodes == 0
    np.testing.assert_array_equal(traj.user_ids(), [3, 5, 7])
    # Shorter episodes only count their valid steps; concat pads to the longest horizon.
    short = Trajectories(
        obs=np.ones((1, 3, 6)), actions=np.zeros((1, 3, 3)),
        subrewards=np.array([[[1.0, 2.0], [3.0, 4.0], [100.0, 100.0]]]), lengths=[2],
        weights=np.full((1, 2), np.nan), users=[1], subreward_names=traj.subreward_names,
        observation_names=traj.observation_names,
    )  # fmt: skip
    np.testing.assert_allclose(short.returns(), [[4.0, 6.0]])
    both = Trajectories.concat([traj, short])
    assert both.obs.shape == (7, 6, 6) and both.num_episodes == 7
    np.testing.assert_allclose(both.returns()[-1], [4.0, 6.0])
    with pytest.raises(ValueError, match="lengths"):
        Trajectories(**{**_fields(short), "lengths": np.array([4])})


def _fields(t: Trajectories) -> dict:
    return {name: getattr(t, name) for name in ("obs", "actions", "subrewards", "lengths",
            "weights", "users", "subreward_names", "observation_names", "metadata")}  # fmt: skip


def test_simulate_is_seeded(traj: Trajectories) -> None:
    env = VectorNavigation(3, CFG)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    w = np.array([[0.2, 0.8], [0.5, 0.5], [0.9, 0.1]])
    again = simulate(env, pol, w, episodes=2, seed=4, users=np.array([7, 3, 5]))
    np.testing.assert_array_equal(again.actions, traj.actions)
    np.testing.assert_array_equal(again.obs, traj.obs)
    other = simulate(env, pol, w, episodes=2, seed=5)
    assert not np.array_equal(other.actions, traj.actions)


def test_round_trip(tmp_path: Path, traj: Trajectories) -> None:
    path = save_demos(tmp_path / "d.npz", traj, user_names={7: "alice", 3: "bob", 5: "carol"})
    back = load_demos(path, expect={"subreward_names": traj.subreward_names,
                                    "env_config": traj.metadata["env_config"]})  # fmt: skip
    for name in ("obs", "actions", "subrewards", "lengths", "weights", "users"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name), err_msg=name)
    assert back.subreward_names == traj.subreward_names
    assert back.observation_names == traj.observation_names
    assert user_names(back) == {3: "bob", 5: "carol", 7: "alice"}
    assert back.metadata["extra"]["seed"] == 4
    np.testing.assert_allclose(back.returns(), traj.returns())
    # Unknown weights (real players) survive as NaN rows; a re-save keeps the metadata.
    real = Trajectories(**{**_fields(back), "weights": np.full_like(back.weights, np.nan)})
    again = load_demos(save_demos(tmp_path / "real.npz", real))
    assert np.isnan(again.weights).all() and user_names(again)[7] == "alice"
    assert again.metadata["extra"]["seed"] == 4
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write(path: Path, arrays: dict) -> Path:
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def _meta_with(arrays: dict, **changes: object) -> dict:
    meta = json.loads(str(arrays["metadata_json"]))
    meta.update(changes)
    return {**arrays, "metadata_json": np.array(json.dumps(meta))}


def _bad_files(good: dict) -> dict[str, tuple[dict | bytes, str]]:
    obs_nan = good["obs"].copy()
    obs_nan[1, 2, 0] = np.nan
    long = good["lengths"].copy()
    long[0] = good["obs"].shape[1] + 1
    acts = good["actions"].copy()
    acts[0, 0, 0] = 99
    return {
        "random bytes": (b"not a zip file at all", "not a readable demos archive"),
        "missing key": ({k: v for k, v in good.items() if k != "lengths"}, "missing member"),
        "unknown key": ({**good, "extra_thing": np.zeros(2)}, "unknown member"),
        "pickled object": ({**good, "users": np.array([object()] * len(good["users"]))},
                           "not a readable demos archive"),
        "wrong dtype": ({**good, "actions": good["actions"].astype(np.float32)},
                        "actions has dtype float32"),
        "inconsistent shapes": ({**good, "subrewards": good["subrewards"][:, :, :1]},
                                "subrewards has shape"),
        "fewer users": ({**good, "users": good["users"][:-1]}, "users has shape"),
        "nan": ({**good, "obs": obs_nan}, r"obs has a non-finite value at index \[1, 2, 0\]"),
        "length past T": ({**good, "lengths": long}, "lengths must lie in"),
        "action out of range": ({**good, "actions": acts}, "actions outside"),
        "bad json": ({**good, "metadata_json": np.array("{not json")}, "not valid JSON"),
        "json not an object": ({**good, "metadata_json": np.array("[1, 2]")}, "JSON object"),
        "wrong schema version": (_meta_with(good, schema_version=99), "schema_version 99"),
        "wrong schema": (_meta_with(good, schema="other"), "schema is 'other'"),
        "missing metadata key": (_meta_with(good, user_ids=None), "user_ids must be a list"),
        "unknown user": (_meta_with(good, user_ids=[3, 5], user_names=["b", "c"]),
                         r"users \[7\] are not in user_ids"),
        "names vs K": (_meta_with(good, subreward_names=["a"]), "subrewards has shape"),
        "weights off simplex": ({**good, "weights": good["weights"] * 2}, "simplex"),
    }


def test_each_kind_of_bad_file_is_rejected(tmp_path: Path, traj: Trajectories) -> None:
    good = _arrays(save_demos(tmp_path / "good.npz", traj))
    for kind, (content, message) in _bad_files(good).items():
        path = tmp_path / (re.sub(r"\W", "_", kind) + ".npz")
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            _write(path, content)
        with pytest.raises(ValueError) as info:
            load_demos(path)
        text = str(info.value)
        assert str(path) in text, (kind, text)
        assert re.search(message, text), (kind, text)


def test_truncated_file_is_rejected(tmp_path: Path, traj: Trajectories) -> None:
    path = save_demos(tmp_path / "t.npz", traj)
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 30, 100):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=re.escape(str(bad))):
            load_demos(bad)
    # Flip bytes in the middle of a member: the zip CRC catches it.
    flipped = bytearray(data)
    flipped[len(data) // 3: len(data) // 3 + 8] = b"\xff" * 8
    bad = tmp_path / "flipped.npz"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=re.escape(str(bad))):
        load_demos(bad)


def test_expect_mismatch_names_the_difference(tmp_path: Path, traj: Trajectories) -> None:
    path = save_demos(tmp_path / "d.npz", traj)
    with pytest.raises(ValueError, match=r"d\.npz: demos do not match: subreward_names"):
        load_demos(path, expect={"subreward_names": ["dmg", "heal"]})
    with pytest.raises(ValueError, match=r"observation_names"):
        load_demos(path, expect={"observation_names": list(traj.observation_names)[::-1]})
    cfg = {**traj.metadata["env_config"], "max_steps": 150}
    with pytest.raises(ValueError, match=r"env_config differs in \['max_steps'\]"):
        load_demos(path, expect={"env_config": cfg})
    with pytest.raises(FileNotFoundError):
        load_demos(tmp_path / "missing.npz")


def test_failed_save_leaves_old_file_and_no_temp(tmp_path: Path, traj: Trajectories) -> None:
    path = save_demos(tmp_path / "d.npz", traj)
    before = path.read_bytes()
    broken = Trajectories(**{**_fields(traj), "metadata": {"no": "env config"}})
    with pytest.raises(ValueError, match="env_config"):
        save_demos(path, broken)
    unjsonable = Trajectories(**{**_fields(traj), "metadata": {**traj.metadata, "x": object()}})
    with pytest.raises(ValueError, match="JSON"):
        save_demos(path, unjsonable)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["d.npz"]
    assert set(_arrays(path)) == {*members(2), *OPTIONAL_MEMBERS}  # simulate keeps final_obs


def test_final_obs_round_trips_and_old_files_without_it_still_load(traj: Trajectories,
                                                                   tmp_path: Path) -> None:
    assert traj.final_obs is not None
    back = load_demos(save_demos(tmp_path / "with.npz", traj))
    np.testing.assert_array_equal(back.final_obs, traj.final_obs)
    old = Trajectories(**{**_fields(traj), "final_obs": None})
    assert load_demos(save_demos(tmp_path / "without.npz", old)).final_obs is None
    bad = dict(_arrays(tmp_path / "with.npz"))
    bad["final_obs"] = bad["final_obs"][:, :1]
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(ValueError, match="final_obs has shape"):
        load_demos(tmp_path / "bad.npz")
