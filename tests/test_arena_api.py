"""The arena against PettingZoo's and Gymnasium's own checkers, and adapter consistency."""

import warnings

import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, render_test, seed_test
from pettingzoo.utils.conversions import aec_to_parallel, parallel_to_aec

import arena
import arena.pettingzoo_env as pz_module
from arena import OBSERVATION_NAMES, VectorArena

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def test_observation_names_are_derks_64_plus_weights():
    assert len(OBSERVATION_NAMES) == 64
    assert OBSERVATION_NAMES[:4] == ("Hitpoints", "Ability0Ready", "FriendStatueDistance",
                                     "FriendStatueAngle")
    assert OBSERVATION_NAMES[32] == "HasTalons" and OBSERVATION_NAMES[47] == "FocusHasTalons"
    env = arena.parallel_env()
    assert env.observation_space("home_0").shape == (66,)
    assert env.observation_names[-2:] == ("w_damage_to_units", "w_hp_healed")
    assert arena.parallel_env(config=arena.PAPER).observation_names[-2:] == ("w_dmg", "w_heal")
    assert arena.parallel_env(include_weights=False).observation_space("home_0").shape == (64,)


@pytest.mark.parametrize("mode", ["discrete", "hybrid"])
def test_parallel_api(mode):
    parallel_api_test(arena.parallel_env(action_mode=mode), num_cycles=200)


def test_aec_api_and_seed():
    api_test(arena.env(), num_cycles=200)
    seed_test(arena.env, num_cycles=100)
    seed_test(lambda: parallel_to_aec(arena.parallel_env()), num_cycles=100)


def test_render():
    def make(render_mode=None):
        # render_test builds a "human" env only to read its metadata; we are headless.
        return arena.env(render_mode=None if render_mode == "human" else render_mode)

    render_test(make)
    env = arena.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0


def test_max_cycles():
    max_cycles_test(pz_module)


def test_registered_and_conversions_both_ways():
    env = pettingzoo.make("parallel", "DerkArena-v0")
    assert env.config.max_steps == 150
    par = aec_to_parallel(parallel_to_aec(arena.parallel_env()))
    obs, _ = par.reset(seed=3)
    assert set(obs) == set(arena.AGENT_NAMES)
    par.step({a: par.action_space(a).sample() for a in par.agents})


def test_single_agent_view_passes_check_env():
    check_env(arena.SingleAgentArena(), skip_render_check=True)
    env = arena.SingleAgentArena(render_mode="rgb_array", weights=[0.3, 0.7])
    obs, info = env.reset(seed=1)
    assert obs.shape == (66,) and np.allclose(obs[-2:], [0.3, 0.7])
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert info["subrewards"].shape == (2,)
    assert r == pytest.approx(float(np.dot([0.3, 0.7], info["subrewards"])), abs=1e-5)


def test_single_agent_others_policy_drives_five_units():
    seen = []

    def others(obs, w, mask):
        seen.append((obs.shape, w.shape, mask.shape))
        return np.tile([2, 2, 0, 0, 0], (len(obs), 1))

    env = arena.SingleAgentArena(others=others)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert seen == [((5, 64), (5, 2), (5, 27))]
    with pytest.raises(ValueError, match="others: expected a policy"):
        arena.SingleAgentArena(others=[others] * 5)


def test_dead_agents_leave_and_episode_truncates_at_150():
    env = arena.parallel_env()
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        acts = {a: rng.integers(0, env.action_space(a).nvec) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        assert set(obs) == set(acts) == set(rew) == set(info)
        for a in acts:
            assert np.allclose(rew[a], np.dot(info[a]["weights"], info[a]["subrewards"]),
                               atol=1e-5)
        steps += 1
    assert steps == 150 and all(trunc.values())


def test_batched_core_and_pettingzoo_give_identical_trajectories():
    seed, steps = 11, 150
    rng = np.random.default_rng(1)
    actions = rng.integers(0, 8, size=(steps, 18, 5)) % arena.ACTION_NVEC
    core = VectorArena(3, seed=seed, autoreset=False)
    core_obs = [core.reset()[:6]]
    core_sub = []
    for t in range(steps):
        acts = actions[t].copy()
        acts[:6][~core.alive[:6]] = 0
        b = core.step(acts)
        core_obs.append(b.obs[:6])
        core_sub.append(b.subrewards[:6])
    pz = arena.parallel_env(include_weights=False)
    obs, _ = pz.reset(seed=seed)
    assert np.array_equal(np.stack([obs[a] for a in arena.AGENT_NAMES]), core_obs[0])
    for t in range(steps):
        live = list(pz.agents)
        acts = {a: actions[t, arena.AGENT_NAMES.index(a)] for a in live}
        obs, _, _, _, info = pz.step(acts)
        for a in live:
            i = arena.AGENT_NAMES.index(a)
            assert np.array_equal(obs[a], core_obs[t + 1][i]), (t, a)
            assert np.array_equal(info[a]["subrewards"], core_sub[t][i]), (t, a)


def test_arena_in_a_batch_plays_as_if_alone():
    rng = np.random.default_rng(2)
    alone, batch = VectorArena(1, seed=4), VectorArena(5, seed=4)
    a_obs, b_obs = alone.reset(), batch.reset()
    assert np.array_equal(a_obs, b_obs[:6])
    for _ in range(160):  # across an automatic reset
        acts = rng.integers(0, arena.ACTION_NVEC, size=(30, 5))
        ra, rb = alone.step(acts[:6]), batch.step(acts)
        assert np.array_equal(ra.obs, rb.obs[:6]) and np.array_equal(ra.rewards, rb.rewards[:6])


def test_weights_for_some_agents_only():
    env = arena.parallel_env(weights={"home_0": [0.9, 0.1]})
    obs, _ = env.reset(seed=0)
    assert np.allclose(obs["home_0"][-2:], [0.9, 0.1]) and np.allclose(obs["away_2"][-2:], 0.5)


def test_reward_space_and_weights_per_episode():
    env = arena.parallel_env(loadout=("Pistol", None, "HealingGland"))
    assert env.reward_space("home_0").shape == (2,)
    obs, info = env.reset(seed=0, options={"weights": {"home_1": [1.0, 0.0]}})
    assert np.allclose(obs["home_1"][-2:], [1.0, 0.0]) and np.allclose(obs["home_0"][-2:], 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UserWarning, match="unknown key"):
            env.reset(options={"color": 1})


def test_action_mask_marks_cooldown_and_focus():
    core = VectorArena(1, seed=0)
    core.reset()
    mask = core.action_mask()
    assert mask.shape == (6, 27)
    assert mask[0, 15] and mask[0, 16] and not mask[0, 17] and mask[0, 18]  # misc slot empty
    core.state.cooldown_left[0, 0, 2] = 100
    assert not core.action_mask()[0, 18]


def test_parallel_env_act_plays_the_shipped_policy_without_glue():
    from irl.shipped import SHIPPED_POLICY
    from selfplay.training import load_arena_policy

    policy = load_arena_policy(SHIPPED_POLICY)
    env = arena.parallel_env(weights={"home_0": [0.9, 0.1]})
    obs, infos = env.reset(seed=0)
    steps = 0
    while env.agents:
        actions = env.act(policy, obs, infos)
        assert set(actions) == set(env.agents)
        for a, act in actions.items():  # the policy never picks a choice the mask forbids
            offsets = np.concatenate([[0], np.cumsum(env.action_space(a).nvec)[:-1]])
            mask = np.concatenate(infos[a]["action_mask"])
            assert mask[offsets + act].all()
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
    assert steps == 150


def test_pettingzoo_view_of_a_scripted_melee_matches_the_rules_by_hand():
    """home_0 1.5 units in front of away_0 focuses it and orders one Talons strike. By the
    rules: r_dmg = 0.1 - min d = 0.1 - 1.5/30 on the order (equation 10), -min d afterwards;
    the strike lands 20 game steps later, in the third env step of 8 game steps, for 30 HP."""
    env = arena.parallel_env(config=arena.PAPER, weights={"home_0": [1.0, 0.0]})
    env.reset(seed=0)
    pos = np.array([[0, 0], [-15, 5], [-15, 8], [1.5, 0], [15, -5], [15, -8]], float)
    env.core.place(0, positions=pos, headings=np.array([0, 0, 0, np.pi, np.pi, np.pi]))
    names = arena.OBSERVATION_NAMES
    idle = np.array([2, 2, 0, 0, 0])  # no move, no turn, least chase, no cast, keep focus
    expected_reward = [0.1 - 0.05, -0.05, -0.05, -0.05]
    expected_hp = [1.0, 1.0, 0.7, 0.7]
    for t in range(4):
        actions = {a: idle.copy() for a in env.agents}
        if t == 0:
            actions["home_0"] = np.array([2, 2, 0, 1, 5])  # melee, focus enemy 1 (away_0)
        obs, rewards, terms, truncs, infos = env.step(actions)
        me = obs["home_0"]
        assert rewards["home_0"] == pytest.approx(expected_reward[t], abs=1e-6)
        np.testing.assert_allclose(infos["home_0"]["subrewards"], [expected_reward[t], 0.0],
                                   atol=1e-6)
        assert me[names.index("HasFocus")] == 1.0
        assert me[names.index("Enemy1Distance")] == pytest.approx(1.5 / 30)
        assert me[names.index("FocusHitpoints")] == pytest.approx(expected_hp[t])
        assert obs["away_0"][names.index("Hitpoints")] == pytest.approx(expected_hp[t])
        assert not any(terms.values()) and not any(truncs.values())
