"""Demonstrations schema version 2: who played every unit of every match (irl/lineup.py), the
padding rule, and version 1 files still loading."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from arena import VectorArena
from arena.navigation import NavConfig, VectorNavigation
from irl.demos import load_demos, save_demos
from irl.lineup import world
from irl.population import record_population
from irl.trajectories import Trajectories
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.policy import ContextualActorCritic

NAV = NavConfig(dims=2, num_goals=2, max_steps=6)


@pytest.fixture(scope="module")
def arena_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three players on home_0 against heuristic bots, 2 episodes each, over two rollouts."""
    env = VectorArena(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    w = np.array([[0.2, 0.8], [0.5, 0.5], [0.9, 0.1]])
    pop = record_population(pol, lambda n: VectorArena(n), w, 2, seed=3, user_ids=[4, 8, 9],
                            bot=HeuristicBot(), max_slots=4)  # fmt: skip
    return save_demos(tmp_path_factory.mktemp("v2") / "arena.npz", pop.trajectories)


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _rewrite(path: Path, out: Path, **changes: object) -> Path:
    arrays = {**_arrays(path), **changes}
    np.savez(out, **arrays)
    return out


def test_a_simulated_population_says_who_played_every_unit(arena_demos: Path) -> None:
    d = load_demos(arena_demos)
    assert d.metadata["schema_version"] == 2 and d.has_lineup
    assert d.metadata["unit_names"][0] == "home_0" and d.metadata["unit_teams"][3] == "away"
    assert d.metadata["bots"] == {"heuristic": {"threshold": 2.0 / 30.0}}
    assert len(set(d.matches.tolist())) == d.num_episodes  # one recorded unit per match
    np.testing.assert_array_equal(d.units, 0)
    for e in range(d.num_episodes):
        assert d.lineup[e, 0] == f"player:{d.users[e]}"
        assert list(d.lineup[e, 1:]) == ["bot:heuristic"] * 5
    assert np.all(np.isnan(d.lineup_weights))
    seen = world(d.lineup, d.units, d.metadata["unit_teams"])
    assert set(seen) == {("team:bot:heuristic",) * 2 + ("opponent:bot:heuristic",) * 3}
    # A round trip keeps every field, and select/concat carry the lineup.
    again = load_demos(save_demos(arena_demos.with_name("again.npz"), d))
    for name in Trajectories.LINEUP:
        np.testing.assert_array_equal(getattr(again, name), getattr(d, name))
    both = Trajectories.concat([d.select(d.users == 4), d.select(d.users == 9)])
    assert both.has_lineup and both.lineup.shape == (4, 6)


def test_a_random_bot_and_the_nav_task_are_described(tmp_path: Path) -> None:
    env = VectorNavigation(2, NAV)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    pop = record_population(pol, lambda n: VectorNavigation(n, NAV), np.eye(2), 1, seed=0)
    d = load_demos(save_demos(tmp_path / "nav.npz", pop.trajectories))
    assert d.metadata["unit_names"] == ["agent"] and d.lineup.shape == (2, 1)
    assert d.metadata["bots"] == {} and list(d.lineup[:, 0]) == ["player:0", "player:1"]
    arena_pol = ContextualActorCritic(64, 2, np.array([5, 5, 5, 4, 8]), seed=0)
    arena = record_population(arena_pol, lambda n: VectorArena(n), np.eye(2)[:1], 1, seed=0,
                              bot=RandomBot())  # fmt: skip
    assert set(arena.trajectories.lineup[0, 1:]) == {"bot:random"}


@pytest.mark.parametrize(("change", "match"), [
    ({"lineup": "bad"}, "none of player"),
    ({"lineup": "bot:pistolero"}, "bots has no 'pistolero'"),
    ({"lineup": "player:999"}, r"expected 'player:"),
    ({"units": 7}, r"units must lie in \[0, 6\)"),
    ({"lineup_weights": 0.5}, "must be NaN"),
    ({"matches": 0}, "records the same unit twice"),
])
def test_a_bad_lineup_is_refused_naming_it(arena_demos: Path, tmp_path: Path,
                                           change: dict, match: str) -> None:
    arrays = _arrays(arena_demos)
    (name, value), = change.items()
    a = arrays[name].copy()
    if name == "lineup":
        a = a.astype("<U80")
        a[0, 0 if value == "player:999" else 1] = value
    elif name == "lineup_weights":
        a[0, 1] = value
    elif name == "matches":
        a[:] = value  # every episode in one match, all on home_0
    else:
        a[0] = value
    with pytest.raises(ValueError, match=match):
        load_demos(_rewrite(arena_demos, tmp_path / "bad.npz", **{name: a}))


def test_episodes_of_one_match_must_agree(arena_demos: Path, tmp_path: Path) -> None:
    arrays = _arrays(arena_demos)
    matches, units, lineup = arrays["matches"].copy(), arrays["units"].copy(), arrays[
        "lineup"].astype("<U80")  # fmt: skip
    # Episode 1 claims to be home_1 of episode 0's match, but that match's lineup has a bot.
    matches[1], units[1] = matches[0], 1
    lineup[1, 1], lineup[1, 0] = f"player:{arrays['users'][1]}", lineup[0, 0]
    with pytest.raises(ValueError, match="disagree on the lineup"):
        load_demos(_rewrite(arena_demos, tmp_path / "m.npz", matches=matches, units=units,
                            lineup=lineup))  # fmt: skip


def test_data_past_an_episodes_end_is_refused(arena_demos: Path, tmp_path: Path) -> None:
    arrays = _arrays(arena_demos)
    lengths = arrays["lengths"].copy()
    lengths[2] -= 1  # the last real step now lies in the padding
    with pytest.raises(ValueError, match=r"obs holds data past the end of episode 2"):
        load_demos(_rewrite(arena_demos, tmp_path / "p.npz", lengths=lengths))


def test_a_version_1_file_still_loads(arena_demos: Path, tmp_path: Path) -> None:
    arrays = _arrays(arena_demos)
    meta = json.loads(str(arrays.pop("metadata_json")))
    for key in ("unit_names", "unit_teams", "bots", "policies"):
        meta.pop(key)
    meta["schema_version"] = 1
    v1 = {k: v for k, v in arrays.items() if k not in Trajectories.LINEUP}
    np.savez(tmp_path / "v1.npz", metadata_json=np.array(json.dumps(meta)), **v1)
    d = load_demos(tmp_path / "v1.npz")
    assert not d.has_lineup and d.num_episodes == len(arrays["lengths"])
    # Written back without a lineup it stays version 1: it cannot say who played.
    back = save_demos(tmp_path / "back.npz", d)
    assert json.loads(str(_arrays(back)["metadata_json"]))["schema_version"] == 1
    # A version-2 header without the lineup members is refused.
    meta["schema_version"] = 2
    np.savez(tmp_path / "half.npz", metadata_json=np.array(json.dumps(meta)), **v1)
    with pytest.raises(ValueError, match="lacks the key"):
        load_demos(tmp_path / "half.npz")
