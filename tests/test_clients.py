"""Real clients: Stable-Baselines3 on the single-agent view, PettingZoo's conversions."""

import numpy as np
import pytest

import arena

sb3 = pytest.importorskip("stable_baselines3")


@pytest.fixture(autouse=True)
def _sb3_logs_in_tmp_path(tmp_path, monkeypatch):
    """SB3's learn() makes a log folder in the system's temporary directory unless told
    where (``SB3_LOGDIR``): keep it in the test's own."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))


def test_sb3_ppo_runs_on_the_single_agent_view():
    """SB3's PPO learns from and acts in the view (an integration check, not a learning
    one: 2,048 steps are far too few to improve on the arena's returns)."""
    env = arena.SingleAgentArena(weights=[1.0, 0.0])
    model = sb3.PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=2, seed=0,
                    device="cpu", verbose=0)
    model.learn(total_timesteps=2048)
    obs, _ = env.reset(seed=3)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.isfinite(reward) and env.observation_space.contains(obs)


def test_sb3_env_checker_accepts_the_single_agent_view():
    from stable_baselines3.common.env_checker import check_env

    check_env(arena.SingleAgentArena(), warn=True)


# ---------------------------------------------------------------- copies and vector clients
def _play_parallel(env, seed: int, steps: int) -> list:
    """A seeded episode of random legal actions: every output of every step, as arrays."""
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    out = [np.stack([obs[a] for a in env.agents])]
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: np.array([rng.choice(np.flatnonzero(m)) for m in infos[a]["action_mask"]])
                   for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        flags = [np.array([rewards[a], terms[a], truncs[a]]) for a in sorted(rewards)]
        out.append(np.concatenate([np.ravel(obs[a]) for a in sorted(obs)] + flags
                                  + [infos[a]["subrewards"] for a in sorted(infos)]))
    return out


def _same(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_the_parallel_env_pickles_and_deep_copies_into_an_env_playing_the_same_episode():
    import copy
    import pickle

    env = arena.parallel_env(weights={"home_0": [0.9, 0.1]}, max_cycles=60)
    env.reset(seed=1, options={"weights": {"away_2": [0.2, 0.8]}})
    env.step({a: np.zeros(5, np.int64) for a in env.agents})  # mid-episode: pymunk state live
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    reference = _play_parallel(env, seed=5, steps=60)
    assert len(reference) == 61  # the whole episode, to its truncation
    for c in copies:
        assert c is not env and c.core is not env.core
        np.testing.assert_array_equal(c._weights["away_2"], [0.2, 0.8])  # weights now in force
        np.testing.assert_array_equal(c._weights["home_0"], [0.9, 0.1])
        _same(_play_parallel(c, seed=5, steps=60), reference)


def _play_single(env, seed: int, steps: int) -> list:
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        action = np.array([rng.choice(np.flatnonzero(m)) for m in info["action_mask"]])
        obs, reward, terminated, truncated, info = env.step(action)
        out.append(np.concatenate([obs, [reward, terminated, truncated], info["subrewards"]]))
        if terminated or truncated:
            break
    return out


def test_the_single_agent_view_pickles_and_deep_copies_with_its_scripted_others():
    import copy
    import pickle

    from selfplay import HeuristicBot

    env = arena.SingleAgentArena(agent="away_1", others=HeuristicBot(), weights=[1.0, 0.0],
                                 max_steps=50)
    env.reset(seed=0, options={"weights": [0.3, 0.7]})
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    reference = _play_single(env, seed=9, steps=50)
    assert len(reference) > 10
    for c in copies:
        assert isinstance(c.others, HeuristicBot) and c.agent == "away_1"
        np.testing.assert_array_equal(c.core.weights[c.index], [0.3, 0.7])
        _same(_play_single(c, seed=9, steps=50), reference)


def test_the_navigation_env_pickles_and_deep_copies_mid_episode():
    import copy
    import pickle

    from arena.navigation import NavigationEnv

    env = NavigationEnv(weights=np.array([0.5, 0.3, 0.2]))
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, env.action_space.nvec, size=(200, 3))
    for a in actions[:20]:
        env.step(a)
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    reference = [np.concatenate([o, [r, t]]) for o, r, _, t, _ in map(env.step, actions[20:])]
    assert sum(t for *_, t in (r[-2:] for r in reference)) >= 1  # crosses an episode end
    for c in copies:  # the NavigationEnv's state is plain numpy: the episode carries over too
        np.testing.assert_array_equal(c.weights, [0.5, 0.3, 0.2])
        got = [np.concatenate([o, [r, t]]) for o, r, _, t, _ in map(c.step, actions[20:])]
        _same(got, reference)


def _supersuit_tutorial_venv(ss):
    from arena.supersuit_compat import black_death

    env = black_death(arena.parallel_env(weights=[1.0, 0.0], max_cycles=40))
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")


def test_supersuit_tutorial_path_steps_the_arena_through_episode_ends():
    """PettingZoo's SB3 tutorial path: black death, the Markov vector env, two concatenated
    copies (each a cloudpickled copy of the env). SuperSuit 3.11.0's own ``black_death_v3``
    never ends a truncated episode (``terms & truncs``), so the path uses
    ``arena.supersuit_compat.black_death``."""
    ss = pytest.importorskip("supersuit")
    runs = []
    for _ in range(2):
        venv = _supersuit_tutorial_venv(ss)
        assert venv.num_envs == 12
        venv.venv.reset(seed=0)  # the SB3 wrapper's reset(seed=) needs a seed() SuperSuit lacks
        rng = np.random.default_rng(0)
        dones_at, out = [], []
        for t in range(81):
            actions = rng.integers(0, arena.ACTION_NVEC, size=(12, 5))
            obs, rewards, dones, infos = venv.step(actions)
            assert len(infos) == 12 and rewards.shape == (12,) and obs.shape == (12, 66)
            if dones.any():
                assert dones.all() and "terminal_observation" in infos[0]
                dones_at.append(t)
            out.append(np.concatenate([obs.ravel(), rewards]))
        assert dones_at == [39, 79]  # both copies end every episode at max_cycles and go on
        runs.append(out)
    _same(*runs)  # seeded through the vector env: the same episodes again
    assert not np.array_equal(runs[0][0][:66 * 6], runs[0][0][66 * 6:66 * 12])  # copy 1 != 0
    # SB3's PPO learns on the literal path too. PPO(seed=s) would call the missing seed(),
    # so seed SB3's generators by hand; the arenas keep the generators seeded above.
    from stable_baselines3.common.utils import set_random_seed

    set_random_seed(0)
    model = sb3.PPO("MlpPolicy", venv, n_steps=128, batch_size=256, n_epochs=1,
                    device="cpu", verbose=0)
    model.action_space.seed(0)
    model.learn(total_timesteps=3000)
    assert model.num_timesteps >= 3000


def test_sb3_ppo_trains_on_the_supersuit_vector_env_of_the_arena():
    pytest.importorskip("supersuit")
    from arena.supersuit_compat import sb3_vec_env

    venv = sb3_vec_env(2, num_cpus=1, weights=[1.0, 0.0], max_cycles=40)
    model = sb3.PPO("MlpPolicy", venv, n_steps=128, batch_size=256, n_epochs=1, seed=0,
                    device="cpu", verbose=0)
    model.learn(total_timesteps=3000)
    assert model.num_timesteps >= 3000
    venv.seed(7)
    first = venv.reset()
    venv.seed(7)  # seed() applies to the next reset, as in SB3's own VecEnvs
    np.testing.assert_array_equal(venv.reset(), first)
    assert not np.array_equal(venv.reset(), first)  # unseeded resets go on from the seed
    actions, _ = model.predict(first, deterministic=True)
    assert actions.shape == (12, 5) and all(venv.action_space.contains(a) for a in actions)


def test_async_vector_env_runs_pickled_copies_of_the_single_agent_view():
    """Gymnasium's AsyncVectorEnv runs two copies (made by pickling one env) in worker
    processes and plays exactly what the same copies play in-process (SyncVectorEnv)."""
    import functools
    import pickle

    import gymnasium

    from selfplay import HeuristicBot

    blob = pickle.dumps(arena.SingleAgentArena(others=HeuristicBot(), weights=[0.0, 1.0],
                                               max_steps=30))
    fns = [functools.partial(pickle.loads, blob)] * 2
    rng = np.random.default_rng(3)
    actions = rng.integers(0, arena.ACTION_NVEC, size=(70, 2, 5))
    runs = []
    for cls in (gymnasium.vector.AsyncVectorEnv, gymnasium.vector.SyncVectorEnv):
        venv = cls(fns)
        try:
            obs, _ = venv.reset(seed=[11, 12])
            out = [obs]
            ends = 0
            for a in actions:
                obs, rewards, terms, truncs, infos = venv.step(a)
                out.append(np.concatenate([obs.ravel(), rewards, terms, truncs]))
                ends += int(np.sum(terms | truncs))
        finally:
            venv.close()
        runs.append(out)
        assert ends >= 4  # every copy finished at least two episodes and was reset
    _same(*runs)
    assert not np.array_equal(runs[0][0][0], runs[0][0][1])  # the two seeds differ


def test_sb3_ppo_trains_on_subprocess_copies_of_the_single_agent_view():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = arena.SingleAgentArena(weights=[1.0, 0.0], max_steps=50)
    venv = SubprocVecEnv([lambda: env] * 2)  # each worker gets a pickled copy
    try:
        model = sb3.PPO("MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=1, seed=0,
                        device="cpu", verbose=0)
        model.learn(total_timesteps=2048)
        assert model.num_timesteps >= 2048
    finally:
        venv.close()
