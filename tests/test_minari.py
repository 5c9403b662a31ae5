"""Demonstrations as Minari datasets (irl/minari_io.py): export and import keep every array bit
for bit, the player and the lineup ride in the episode metadata, phi in the infos, and a
dataset without phi or without a player id is refused naming what is missing."""

from __future__ import annotations

import dataclasses
import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from arena import VectorArena
from arena.navigation import NavConfig, VectorNavigation
from irl.demos import load_demos, save_demos
from irl.minari_io import export_minari, load_minari
from irl.population import record_population
from irl.trajectories import Trajectories
from selfplay.bots import HeuristicBot
from selfplay.policy import ContextualActorCritic

NAV = NavConfig(dims=2, num_goals=2, max_steps=6)
ARRAYS = ("obs", "actions", "subrewards", "lengths", "users", "weights", "final_obs",
          *Trajectories.LINEUP)  # fmt: skip
# A foreign dataset has no Gymnasium env spec, as ours have none (env_config says the env).
pytestmark = pytest.mark.filterwarnings(r"ignore:(`eval_env` is set to|env_spec is) None")
WHO = {"author": "crlirl tests", "author_email": "tests@example.invalid",
       "code_permalink": "tests/test_minari.py"}  # fmt: skip


@pytest.fixture(scope="module")
def arena_pop() -> Trajectories:
    """Two players (ids 4 and 9) on home_0 against heuristic bots, 2 episodes each."""
    env = VectorArena(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    w = np.array([[0.2, 0.8], [0.9, 0.1]])
    pop = record_population(pol, lambda n: VectorArena(n), w, 2, seed=3, user_ids=[4, 9],
                            bot=HeuristicBot())  # fmt: skip
    return pop.trajectories


@pytest.fixture(scope="module")
def nav_pop() -> Trajectories:
    env = VectorNavigation(1, NAV)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    w = np.array([[1.0, 0.0], [0.3, 0.7], [0.5, 0.5]])
    return record_population(pol, lambda n: VectorNavigation(n, NAV), w, 2, seed=1,
                             user_ids=[0, 5, 2]).trajectories  # fmt: skip


def assert_same(a: Trajectories, b: Trajectories) -> None:
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype.kind == y.dtype.kind and x.shape == y.shape, name
            if x.dtype.kind == "f":  # bit for bit, NaN rows included
                assert x.tobytes() == y.tobytes(), name
            else:
                np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.subreward_names == b.subreward_names
    assert a.observation_names == b.observation_names


def test_an_arena_population_round_trips_bit_for_bit(arena_pop: Trajectories, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    out = export_minari(arena_pop, "crlirl/arena-v0", root=tmp_path, **WHO)
    assert out == tmp_path / "crlirl" / "arena-v0"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # temp dir removed
    back = load_minari("crlirl/arena-v0", root=tmp_path)
    assert_same(arena_pop, back)
    assert back.metadata["user_names"] == ["user_4", "user_9"]
    assert back.metadata["bots"] == arena_pop.metadata["bots"]
    assert back.metadata["unit_names"][0] == "home_0"
    # ... and on to a demonstrations file that loads with the same arrays.
    assert_same(arena_pop, load_demos(save_demos(tmp_path / "players.npz", back)))
    # Minari's own API finds it under MINARI_DATASETS_PATH and sees the documented fields.
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert "crlirl/arena-v0" in minari.list_local_datasets()
    ds = minari.load_dataset("crlirl/arena-v0")
    assert ds.total_episodes == arena_pop.num_episodes
    assert ds.total_steps == int(arena_pop.lengths.sum())
    metas = list(ds.storage.get_episode_metadata(range(ds.total_episodes)))
    for e, (ep, meta) in enumerate(zip(ds.iterate_episodes(), metas, strict=True)):
        n = int(arena_pop.lengths[e])
        assert meta["user"] == arena_pop.users[e] and meta["unit_name"] == "home_0"
        assert meta["lineup"] == [f"player:{meta['user']}"] + ["bot:heuristic"] * 5
        assert meta["match"] == arena_pop.matches[e] and meta["weights"] == list(
            arena_pop.weights[e])  # fmt: skip
        assert ep.observations.shape == (n + 1, 64) and ep.infos["phi"].shape == (n + 1, 2)
        phi = arena_pop.subrewards[e, :n].astype(np.float64)
        np.testing.assert_array_equal(ep.rewards, phi @ arena_pop.weights[e])
        cut = n == 150  # the arena's max_steps: a time limit, not an ending
        assert ep.truncations[-1] == cut and ep.terminations[-1] == (not cut)
        assert not (ep.terminations[:-1].any() or ep.truncations[:-1].any())


def test_the_navigation_task_and_a_demos_file_round_trip(nav_pop: Trajectories,
                                                        tmp_path: Path) -> None:
    path = save_demos(tmp_path / "nav.npz", nav_pop, user_names={0: "ada", 5: "bo", 2: "cy"})
    export_minari(path, "nav-v1", root=tmp_path / "datasets", **WHO)
    back = load_minari(tmp_path / "datasets" / "nav-v1", env=VectorNavigation(3, NAV))
    assert_same(nav_pop, back)
    assert dict(zip(back.metadata["user_ids"], back.metadata["user_names"],
                    strict=True)) == {0: "ada", 2: "cy", 5: "bo"}  # fmt: skip
    assert back.metadata["unit_names"] == ["agent"]
    # Another world is refused: the env must agree with the dataset's header.
    with pytest.raises(ValueError, match=r"differs from env's in \['env_config'"):
        load_minari(tmp_path / "datasets" / "nav-v1",
                    env=VectorNavigation(1, NavConfig(dims=2, num_goals=2, max_steps=7)))
    with pytest.raises(ValueError, match="already there"):
        export_minari(path, "nav-v1", root=tmp_path / "datasets", **WHO)


def test_real_players_and_chosen_reward_weights(nav_pop: Trajectories, tmp_path: Path) -> None:
    """Unknown w (real players) stays NaN; without reward_weights their rewards are 0."""
    real = dataclasses.replace(nav_pop, weights=np.full_like(nav_pop.weights, np.nan),
                               final_obs=None)  # fmt: skip
    import minari

    export_minari(real, "real-v0", root=tmp_path, **WHO)
    export_minari(real, "real-v1", root=tmp_path, reward_weights=np.array([0.25, 0.75]), **WHO)
    assert_same(real, load_minari("real-v0", root=tmp_path))
    zero, weighted = (minari.MinariDataset(tmp_path / i / "data") for i in ("real-v0", "real-v1"))
    meta = next(iter(zero.storage.get_episode_metadata([0])))
    assert meta["weights"] is None and meta["reward_weights"] is None and not meta["final_obs"]
    assert not any(ep.rewards.any() for ep in zero.iterate_episodes())
    ep = weighted[1]
    np.testing.assert_array_equal(ep.rewards, ep.infos["phi"][1:].astype(np.float64)
                                  @ np.array([0.25, 0.75]))  # fmt: skip


def _foreign(root: Path, monkeypatch: pytest.MonkeyPatch, infos: bool,
             users: list[str] | None) -> Path:
    """A Minari dataset recorded elsewhere in the nav task: no crlirl header, phi (if any)
    as MO-Gymnasium's LinearReward wrapper names it, players as string handles."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    env = VectorNavigation(1, NAV)
    rng = np.random.default_rng(0)
    buffers = []
    for e, n in enumerate((3, 6)):
        phi = rng.random((n + 1, 2)).astype(np.float32)
        buffers.append(EpisodeBuffer(
            id=e, observations=rng.random((n + 1, env.observation_size)).astype(np.float32),
            actions=rng.integers(0, env.action_nvec, (n, len(env.action_nvec))),
            rewards=phi[1:].sum(1), terminations=np.arange(n) == n - 1,
            truncations=np.zeros(n, bool), infos={"vector_reward": phi} if infos else None))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    ds = minari.create_dataset_from_buffers(
        "elsewhere/nav-v0", buffers, data_format="arrow", algorithm_name="another tool",
        description="episodes recorded elsewhere",
        observation_space=gym.spaces.Box(-1, 1, (env.observation_size,), np.float32),
        action_space=gym.spaces.MultiDiscrete(env.action_nvec, dtype=np.int64), **WHO)
    if users is not None:
        ds.storage.update_episode_metadata([{"user": u} for u in users], [0, 1])
    return root / "elsewhere" / "nav-v0"


def test_a_foreign_dataset_loads_with_the_env_and_its_keys(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:  # fmt: skip
    path = _foreign(tmp_path, monkeypatch, infos=True, users=["alice", "bob"])
    with pytest.raises(ValueError, match="no 'crlirl' metadata .* pass env="):
        load_minari(path)
    env = VectorNavigation(1, NAV)
    with pytest.raises(ValueError, match=r"infos have no 'phi'.*\['vector_reward'\]"):
        load_minari(path, env=env)
    tr = load_minari(path, env=env, phi_key="vector_reward")
    assert list(tr.lengths) == [3, 6] and list(tr.users) == [0, 1]
    assert tr.metadata["user_names"] == ["alice", "bob"] and not tr.has_lineup
    assert np.isnan(tr.weights).all() and tr.final_obs is not None
    assert load_demos(save_demos(tmp_path / "f.npz", tr)).num_episodes == 2


def test_a_dataset_without_phi_or_a_player_is_refused(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    env = VectorNavigation(1, NAV)
    no_phi = _foreign(tmp_path / "a", monkeypatch, infos=False, users=["alice", "bob"])
    with pytest.raises(ValueError, match=r"episode 0's infos have no 'phi', the sub-reward"):
        load_minari(no_phi, env=env)
    no_user = _foreign(tmp_path / "b", monkeypatch, infos=True, users=None)
    with pytest.raises(ValueError, match=r"episode 0's metadata has no 'user' \(the player"):
        load_minari(no_user, env=env, phi_key="vector_reward")
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        load_minari("absent-v0", root=tmp_path)


def test_the_module_imports_without_minari(monkeypatch: pytest.MonkeyPatch,
                                           nav_pop: Trajectories, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "minari", None)  # what an absent package looks like
    monkeypatch.delitem(sys.modules, "irl.minari_io")
    module = importlib.import_module("irl.minari_io")
    with pytest.raises(ImportError, match=r"pip install 'crlirl\[minari\]'"):
        module.export_minari(nav_pop, "nav-v0", root=tmp_path)
    with pytest.raises(ImportError, match="optional minari extra"):
        module.load_minari("nav-v0", root=tmp_path)
