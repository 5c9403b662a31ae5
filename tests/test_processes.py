"""Calls made by helper processes (irl.processes), response models among them: the same
numbers as one process, and a helper that fails hands its work back instead of losing it."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from arena.navigation import NavConfig, VectorNavigation
from irl.compat import env_factory_from_config
from irl.processes import HelperPool, map_in_processes
from irl.response import DesignConfig, build_response
from irl.trajectories import env_config_dict
from selfplay.policy import ContextualActorCritic

NAV = NavConfig(dims=2, num_goals=2, max_steps=20)


def test_workers_give_the_numbers_of_one_process() -> None:
    factory = env_factory_from_config(env_config_dict(VectorNavigation(1, NAV)))
    env = factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=4)
    cfg = DesignConfig(episodes=10, grid=5, degree=1, max_slots=8, epsilon=0.2)  # 7 batches
    one = build_response(pol, factory, replace(cfg, workers=1), progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a helper that failed would only warn
        two = build_response(pol, factory, replace(cfg, workers=3), progress=False)
    np.testing.assert_array_equal(one.returns, two.returns)
    assert one.info["env_steps"] == two.info["env_steps"]


def test_what_a_helper_prints_does_not_break_its_results() -> None:
    """Output on a helper's stdout, even from a child process it starts, goes elsewhere: the
    calls take a while, so the helper makes some of them."""
    got: dict[int, object] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a broken stream would only warn
        map_in_processes(os.system, (), [("echo printed; sleep 0.3",)] * 6, 2,
                         lambda i, r: got.__setitem__(i, r))  # fmt: skip
    assert got == {i: 0 for i in range(6)}


def test_a_function_of_a_main_module_reaches_the_helpers() -> None:
    """``python -m NAME``: what NAME defines pickles as ``__main__.X``; helpers find it."""
    here = Path(__file__).parent
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(here), str(here.parent)])}
    run = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", "processes_main"],
                         cwd=here, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == str([i * i for i in range(8)])
    assert "helper process failed" not in run.stderr


def test_a_pool_keeps_its_helpers_from_one_map_to_the_next(tmp_path: Path) -> None:
    """Each call waits (up to 60 s) until both processes have taken one, so each map's two
    calls are made by this process and the helper: the same helper in both maps."""
    pids = []
    with HelperPool(2) as pool:
        for m in range(2):
            room = tmp_path / str(m)
            room.mkdir()
            wait = (f"touch {room}/$PPID; i=0; while [ $(ls {room} | wc -l) -lt 2 ] "
                    f"&& [ $i -lt 600 ]; do sleep 0.1; i=$((i+1)); done; echo $PPID")
            got: dict[int, str] = {}
            pool.map(subprocess.getoutput, (), [(wait,)] * 2, got.__setitem__)
            pids.append(set(got.values()))
    assert len(pids[0]) == 2 and str(os.getpid()) in pids[0]
    assert pids[0] == pids[1]


def scaled(factor: float, x: float) -> float:
    """A function this test module holds: helpers cannot import it, so each one fails. It
    takes a while, so the helper's thread has taken a call before the helper fails."""
    time.sleep(0.05)
    return factor * x


def test_a_failing_helper_hands_its_calls_back() -> None:
    got: dict[int, float] = {}
    with pytest.warns(RuntimeWarning, match="helper process failed"):
        map_in_processes(scaled, (2.0,), [(float(i),) for i in range(12)], 2,
                         lambda i, r: got.__setitem__(i, r))  # fmt: skip
    assert got == {i: 2.0 * i for i in range(12)}


def test_gradient_irl_in_processes_gives_every_user_the_same_result() -> None:
    from irl.gradient import IRLConfig, solve_population

    factory = env_factory_from_config(env_config_dict(VectorNavigation(1, NAV)))
    env = factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    rng = np.random.default_rng(0)
    expert = {u: rng.normal(size=(8, 2)) for u in (5, 1, 9, 3, 7)}
    cfg = IRLConfig.nav5d(iterations=20)
    one = solve_population(expert, pol, factory, cfg, seed=2, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        two = solve_population(expert, pol, factory, cfg, seed=2, progress=False, workers=2)
    assert two.user_ids.tolist() == [5, 1, 9, 3, 7]
    for name in ("weights", "nu", "w_history", "loss_history", "env_steps", "learner_steps"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name))
