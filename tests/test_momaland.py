"""The arena as a MOMAland environment (arena.momaland_env), named by the view each test
covers: the parallel view (``parallel_env()``, a ``MOParallelEnv``: PettingZoo's parallel API
test, vector rewards that are the PettingZoo env's sub-rewards, LinearizeReward and
``linearize``) and the AEC view (``env()``, MOMAland's ``mo_parallel_to_aec`` of it: MOMAland's
``api_test``, which takes AEC envs only)."""

import copy
import pickle
import subprocess
import sys
import warnings

import numpy as np
import pytest

import arena

momaland = pytest.importorskip("momaland")
from arena.momaland_env import (  # noqa: E402
    LinearizedReward,
    MOArenaParallelEnv,
    env,
    linearize,
    parallel_env,
)


def _seed_spaces(e, seed: int) -> None:
    for i, a in enumerate(e.possible_agents):
        e.action_space(a).seed(seed + i)


def test_aec_view_env_passes_momalands_api_test():
    from momaland.test.api_test import api_test

    aec = env(max_cycles=30)
    _seed_spaces(aec, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its advice on MultiDiscrete spaces, foreign options
        api_test(aec, num_cycles=40)  # plays past the 30-step end of an episode


def test_parallel_view_passes_pettingzoos_parallel_api_test():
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


def test_parallel_view_vector_rewards_are_the_pettingzoo_envs_sub_rewards():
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


def test_parallel_view_under_linearize_reward_gives_w_dot_phi_per_agent():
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


def test_parallel_view_reward_space_under_linearize_reward_stays_the_vector_box():
    # MOMAland 0.2.0's LinearizeReward scalarises the rewards but not their space: the reason
    # for linearize below.
    from momaland.utils.parallel_wrappers import LinearizeReward

    lin = LinearizeReward(parallel_env(), {"home_0": np.array([0.9, 0.1])})
    assert lin.reward_space("home_0").shape == (2,)


def test_parallel_view_under_linearize_has_scalar_reward_spaces_holding_its_rewards():
    from momaland.utils.parallel_wrappers import LinearizeReward

    w = {"home_0": [0.9, 0.1], "away_2": [0.25, 0.75]}
    lin = linearize(parallel_env(max_cycles=30), w)
    ref = LinearizeReward(parallel_env(max_cycles=30), {a: np.array(v) for a, v in w.items()})
    assert isinstance(lin, LinearizeReward) and isinstance(lin, LinearizedReward)
    for a in w:
        space = lin.reward_space(a)
        assert space is lin.reward_spaces[a] and space.shape == () and space.dtype == np.float64
        assert (float(space.low), float(space.high)) == (0.0, 100.0)  # phi in [0, 100]^2
    vector = lin.reward_space("home_1")  # no weights: LinearizeReward leaves phi a vector
    assert vector.shape == (2,) and vector == parallel_env().reward_space("home_1")
    seen = 0
    for (_, r1, *_), (_, r2, *_) in zip(_episode(lin, 4, 30), _episode(ref, 4, 30), strict=True):
        assert set(r1) == set(r2)
        for a in r1:
            if a in w:
                assert np.ndim(r1[a]) == 0 and r1[a] == r2[a]
                assert lin.reward_space(a).contains(np.asarray(r1[a]))
                seen += 1
            else:
                np.testing.assert_array_equal(r1[a], r2[a])
                assert lin.reward_space(a).contains(r1[a])
    assert seen > 0


def test_parallel_view_under_linearize_takes_one_w_for_every_agent_and_checks_it():
    lin = linearize(parallel_env(), [1.0, -1.0])  # any w: the range is that of w . phi
    for a in lin.possible_agents:
        space = lin.reward_space(a)
        assert space.shape == () and (float(space.low), float(space.high)) == (-100.0, 100.0)
    with pytest.raises(ValueError, match="one weight per sub-reward"):
        linearize(parallel_env(), [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="unknown agent"):
        linearize(parallel_env(), {"nobody": [1.0, 0.0]})


def test_parallel_view_pickles_and_deep_copies_with_its_weights():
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


def test_no_view_is_loaded_by_the_arena_which_imports_neither_momaland_nor_supersuit():
    out = _python("import sys, arena, arena.supersuit_compat, arena.single_agent\n"
                  "print(sorted(m for m in ('momaland', 'supersuit') if m in sys.modules))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_either_view_without_momaland_names_the_install_command():
    out = _python("import sys\nsys.modules['momaland'] = None  # as if not installed\n"
                  "import arena.momaland_env")
    assert out.returncode != 0
    assert "ImportError: arena.momaland_env needs MOMAland: pip install 'crlirl[mo]'" in out.stderr
