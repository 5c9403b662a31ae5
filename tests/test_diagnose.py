"""The identifiability diagnostic: Fisher information and standard-error floors checked on
returns whose response and noise are known, and the command line on the shipped policy."""

import json

import numpy as np
import pytest

from irl.diagnose import diagnose_returns, main, tangent_basis
from irl.response import DesignConfig
from irl.shipped import SHIPPED_POLICY
from selfplay.context import simplex_grid


def synthetic(design, slope, cov, episodes, seed):
    """Gaussian returns with mean slope @ w and covariance ``cov`` at every design point."""
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(cov)
    noise = rng.standard_normal((len(design), episodes, cov.shape[0])) @ chol.T
    return (design @ slope.T)[:, None, :] + 10.0 + noise


def test_k2_fisher_and_floor_match_the_closed_form():
    design = np.column_stack([np.linspace(0, 1, 11), 1 - np.linspace(0, 1, 11)])
    slope = np.array([[40.0, -20.0], [-30.0, 90.0]])  # m(w) = slope @ w + 10
    cov = np.array([[100.0, 30.0], [30.0, 400.0]])
    d = diagnose_returns(design, synthetic(design, slope, cov, 4000, seed=0), ("a", "b"),
                         experts=128, degree=1)
    dm = slope @ np.array([1.0, -1.0])  # d m / d w_0 along w = (w_0, 1 - w_0)
    fisher = dm @ np.linalg.solve(cov, dm)
    assert d.min_eig == pytest.approx(np.full(11, fisher), rel=0.08)
    assert d.floor == pytest.approx(1 / np.sqrt(128 * fisher), rel=0.05)
    assert d.mean_se[:, 1] == pytest.approx(np.sqrt(400 / 4000), rel=0.1)


def test_k3_uses_the_tangent_space_and_its_weakest_direction():
    q = tangent_basis(3)
    assert np.allclose(q.sum(axis=0), 0) and np.allclose(q.T @ q, np.eye(2))
    design = simplex_grid(3, 6)
    slope = np.array([[50.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 0.0]])
    cov = np.diag([25.0, 25.0, 25.0])
    d = diagnose_returns(design, synthetic(design, slope, cov, 3000, seed=1),
                         ("a", "b", "c"), experts=64, degree=1)
    fisher = q.T @ slope.T @ np.linalg.inv(cov) @ slope @ q
    assert d.fisher[5] == pytest.approx(fisher, rel=0.1, abs=0.05)
    weakest = np.linalg.eigvalsh(fisher)[0]
    assert d.min_eig == pytest.approx(np.full(len(design), weakest), rel=0.1)


def test_a_policy_that_ignores_w_has_no_floor_worth_the_name():
    design = np.column_stack([np.linspace(0, 1, 6), 1 - np.linspace(0, 1, 6)])
    flat = synthetic(design, np.zeros((2, 2)), np.eye(2), 500, seed=2)
    d = diagnose_returns(design, flat, ("a", "b"), experts=128, degree=1)
    assert np.all(d.floor > 0.5)  # returns that do not move with w cannot place it


def test_the_command_line_writes_its_figures(tmp_path, capsys):
    assert main(["--policy", str(SHIPPED_POLICY), "--episodes", "3", "--grid", "3",
                 "--degree", "1", "--out", str(tmp_path), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "standard-error floor for 128 episodes" in printed
    data = json.loads((tmp_path / "diagnose.json").read_text())
    assert data["summary"]["design_points"] == 3 and data["summary"]["subrewards"] == [
        "damage_to_units", "hp_healed"]  # the shipped policy plays the default game
    assert len(data["floor"]) == 3 and (tmp_path / "diagnose.png").stat().st_size > 1000
    assert (tmp_path / "diagnose.csv").read_text().count("\n") == 4


def test_a_return_that_never_varies_is_flagged_degenerate() -> None:
    """Where S(w) is singular the Gaussian floor is meaningless (a staircase m(w)): flagged."""
    design = np.column_stack([np.linspace(0, 1, 6), 1 - np.linspace(0, 1, 6)])
    rng = np.random.default_rng(0)
    returns = rng.normal(size=(6, 32, 2)) + design[:, None, :] * 5
    returns[:3, :, 1] = 7.0  # the second return is constant at the first three points
    d = diagnose_returns(design, returns, ("a", "b"), experts=16, degree=2)
    np.testing.assert_array_equal(d.degenerate, [True, True, True, False, False, False])
    assert d.summary()["degenerate_points"] == 3


def test_diagnose_policy_runs_on_an_mo_gymnasium_env() -> None:
    pytest.importorskip("mo_gymnasium")
    from arena.mo_gymnasium_env import MOGymnasiumBatch
    from irl.diagnose import diagnose_policy
    from selfplay.checkpoint import ContextualPolicy
    from selfplay.policy import ContextualActorCritic

    env = MOGymnasiumBatch("deep-sea-treasure-v0", 1, max_episode_steps=20)
    net = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    pol = ContextualPolicy(net, {"env_config": env.config_dict(),
                                 "subreward_names": list(env.subreward_names)})
    d = diagnose_policy(pol, DesignConfig(episodes=4, grid=4), experts=8, progress=False)
    assert d.design.shape == (4, 2) and np.all(np.isfinite(d.floor))
