"""Bad input gets a ValueError naming what was wrong; the env's state is unchanged."""

import numpy as np
import pytest

import arena
from arena import ArenaConfig, VectorArena


def snapshot(core):
    return {k: v.copy() for k, v in core.state.__dict__.items()}


def assert_unchanged(core, before):
    for k, v in before.items():
        assert np.array_equal(getattr(core.state, k), v), k


@pytest.fixture
def par():
    env = arena.parallel_env()
    env.reset(seed=0)
    return env


def good(env):
    return {a: env.action_space(a).sample() for a in env.agents}


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda acts: acts.update(home_0=np.array([1, 2, 3])), "home_0"),
        (lambda acts: acts.update(home_0=np.array([0.5, 0, 0, 0, 0])), "home_0"),
        (lambda acts: acts.update(home_0=np.array([0, 0, 0, 9, 0])), "cast"),
        (lambda acts: acts.update(home_0=np.array([0, 0, -1, 0, 0])), "chase_focus"),
        (lambda acts: acts.update(villain=np.zeros(5, int)), "villain"),
        (lambda acts: acts.pop("away_2"), "away_2"),
    ],
    ids=["shape", "dtype", "range", "negative", "unknown_agent", "missing_agent"],
)
def test_bad_actions_are_rejected_without_side_effects(par, mutate, message):
    acts = good(par)
    mutate(acts)
    before = snapshot(par.core)
    with pytest.raises(ValueError, match=message):
        par.step(acts)
    assert_unchanged(par.core, before)
    par.step(good(par))  # still usable


def test_action_for_dead_agent_rejected(par):
    par.core.state.hp[0, 3] = 0.0
    par.core.state.alive[0, 3] = False
    par.agents.remove("away_0")
    acts = good(par)
    acts["away_0"] = np.zeros(5, int)
    with pytest.raises(ValueError, match="away_0.*not alive"):
        par.step(acts)


def test_hybrid_nan_and_range_rejected():
    env = arena.parallel_env(action_mode="hybrid")
    env.reset(seed=0)
    acts = good(env)
    acts["home_1"] = (np.array([np.nan, 0, 0]), 0, 0)
    with pytest.raises(ValueError, match="home_1.*non-finite"):
        env.step(acts)
    acts["home_1"] = (np.array([0, 0, 1.5]), 0, 0)
    with pytest.raises(ValueError, match="home_1.*chase_focus"):
        env.step(acts)


@pytest.mark.parametrize(
    "weights, message",
    [([1.0], "expected 2 values"), ([-0.5, 1.5], "non-negative"), ([0.4, 0.4], "summing to 1"),
     ([np.inf, 0.0], "finite")],
)
def test_bad_weights_rejected(par, weights, message):
    before = par.core.weights.copy()
    with pytest.raises(ValueError, match=message):
        par.reset(options={"weights": {"home_0": weights}})
    with pytest.raises(ValueError, match=message):
        arena.parallel_env(weights=weights)
    assert np.array_equal(par.core.weights, before)


def test_unknown_config_key_and_bad_values():
    with pytest.raises(ValueError, match="colour"):
        arena.parallel_env(colour="red")
    with pytest.raises(ValueError, match="colour"):
        ArenaConfig.from_dict({"colour": "red"})
    with pytest.raises(ValueError, match="loadout"):
        ArenaConfig(loadout=("HealingGland", None, None))
    with pytest.raises(ValueError, match="subrewards"):
        ArenaConfig(subrewards=("dmg", "fame"))


def test_core_rejects_bad_arrays():
    core = VectorArena(2, seed=0)
    core.reset()
    before = snapshot(core)
    with pytest.raises(ValueError, match="shape"):
        core.step(np.zeros((11, 5), int))
    with pytest.raises(ValueError, match="row 3 component focus"):
        acts = np.zeros((12, 5), int)
        acts[3, 4] = 8
        core.step(acts)
    with pytest.raises(ValueError, match="rows"):
        core.set_weights([0.5, 0.5], rows=np.array([12]))
    assert_unchanged(core, before)
