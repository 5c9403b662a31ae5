"""The arena as a MOMAland environment (arena.momaland_env): MOMAland's and PettingZoo's
API tests, vector rewards that are the PettingZoo env's sub-rewards, LinearizeReward."""

import copy
import pickle
import subprocess
import sys
import warnings

import numpy as np
import pytest

import arena

momaland = pytest.importorskip("momaland")
from arena.momaland_env import MOArenaParallelEnv, env, parallel_env  # noqa: E402


def _seed_spaces(e, seed: int) -> None:
    for i, a in enumerate(e.possible_agents):
        e.action_space(a).seed(seed + i)


def test_momaland_api_test_passes_on_the_aec_view():
    from momaland.test.api_test import api_test

    aec = env(max_cycles=30)
    _seed_spaces(aec, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its advice on MultiDiscrete spaces, foreign options
        api_test(aec, num_cycles=40)  # plays past the 30-step end of an episode


def test_pettingzoo_parallel_api_test_passes_on_the_mo_env():
    from pettingzoo.test import parallel_api_test

    par = parallel_env()
    _seed_spaces(par, 10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(par, num_cycles=40)


def _episode(e, seed: int, steps: int):
    rng = np.random.default_rng(seed)
    obs, infos = e.reset(seed=seed)
    for _ in range(steps):
        if not e.agents:
            return
        actions = {a: np.array([rng.choice(np.flatnonzero(m)) for m in infos[a]["action_mask"]])
                   for a in e.agents}
        obs, rewards, terms, truncs, infos = e.step(actions)
        yield obs, rewards, terms, truncs, infos


def test_vector_rewards_are_the_sub_rewards_of_the_pettingzoo_env():
    w = {"home_0": [0.9, 0.1], "away_1": [0.0, 1.0]}
    mo = parallel_env(weights=w, max_cycles=40)
    pz = arena.parallel_env(weights=w, include_weights=False, max_cycles=40)
    assert mo.reward_space("home_0") is mo.reward_space("home_0")
    assert mo.reward_spaces["away_2"] is mo.reward_space("away_2")
    assert mo.reward_space("home_0") == pz.reward_space("home_0")
    assert mo.observation_space("home_0") == pz.observation_space("home_0")  # 64 features
    steps = 0
    for (o1, r1, t1, u1, i1), (o2, r2, t2, u2, i2) in zip(
            _episode(mo, 3, 40), _episode(pz, 3, 40), strict=True):
        steps += 1
        assert t1 == t2 and u1 == u2 and set(r1) == set(r2)
        for a in r1:
            np.testing.assert_array_equal(o1[a], o2[a])
            assert r1[a].dtype == np.float32 and r1[a].shape == (2,)
            assert mo.reward_space(a).contains(r1[a])
            np.testing.assert_array_equal(r1[a], i2[a]["subrewards"])
            assert i1[a]["scalar_reward"] == r2[a]
    assert steps == 40 and not mo.agents


def test_linearize_reward_gives_w_dot_phi_per_agent():
    from momaland.utils.parallel_wrappers import LinearizeReward

    w = {a: np.array([0.1 + 0.15 * i, 0.9 - 0.15 * i]) for i, a in enumerate(arena.AGENT_NAMES)}
    lin = LinearizeReward(parallel_env(max_cycles=25), w)
    pz = arena.parallel_env(weights=w, include_weights=False, max_cycles=25)
    nonzero = 0
    for (_, r1, *_), (_, r2, *_) in zip(_episode(lin, 8, 25), _episode(pz, 8, 25), strict=True):
        for a in r2:
            assert np.ndim(r1[a]) == 0
            np.testing.assert_allclose(r1[a], r2[a], rtol=1e-6, atol=1e-6)
            nonzero += r2[a] != 0
    assert nonzero > 0


def test_the_mo_env_pickles_and_deep_copies_with_its_weights():
    e = parallel_env(weights={"home_1": [0.25, 0.75]}, max_cycles=20)
    e.reset(seed=0, options={"weights": {"away_0": [1.0, 0.0]}})
    reference = [r for _, r, *_ in _episode(e, 2, 20)]
    for c in (pickle.loads(pickle.dumps(e)), copy.deepcopy(e)):
        assert isinstance(c, MOArenaParallelEnv) and c.env is not e.env
        got = [r for _, r, *_ in _episode(c, 2, 20)]
        assert len(got) == len(reference) == 20
        for x, y in zip(got, reference, strict=True):
            assert set(x) == set(y)
            for a in x:
                np.testing.assert_array_equal(x[a], y[a])
        infos = c.reset(seed=0)[1]
        np.testing.assert_array_equal(infos["away_0"]["weights"], [1.0, 0.0])
        np.testing.assert_array_equal(infos["home_1"]["weights"], [0.25, 0.75])


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)


def test_the_arena_imports_neither_momaland_nor_supersuit():
    out = _python("import sys, arena, arena.supersuit_compat, arena.single_agent\n"
                  "print(sorted(m for m in ('momaland', 'supersuit') if m in sys.modules))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_without_momaland_the_adapter_names_the_install_command():
    out = _python("import sys\nsys.modules['momaland'] = None  # as if not installed\n"
                  "import arena.momaland_env")
    assert out.returncode != 0
    assert "ImportError: arena.momaland_env needs MOMAland: pip install 'crlirl[mo]'" in out.stderr
