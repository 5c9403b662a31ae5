"""The AIRL baseline (irl/airl.py): discriminator, reward wrapper, warmstart checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from arena.navigation import NavConfig, VectorNavigation
from arena.protocol import BatchedEnv
from irl.airl import (
    AIRL,
    AIRLConfig,
    AIRLDiscriminator,
    AIRLRewardEnv,
    expert_transitions,
    load_checkpoint,
)
from irl.rollouts import simulate
from irl.trajectories import Trajectories
from selfplay.policy import ContextualActorCritic

NAV = NavConfig(dims=2, num_goals=2, max_steps=20)
SMALL = AIRLConfig.nav5d(n_sim=4, episodes_per_update=4, n_w=8, n_expert=8, disc_lr=0.05,
                         disc_updates=10, init="uniform")  # fmt: skip



def go_to_goal_0(obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Scripted expert: step along the axis farthest from goal 0 with the largest stride
    that does not overshoot (a user who only cares about goal 0)."""
    m = NAV.dims
    diff = obs[:, m:2 * m] - obs[:, :m]
    axis = np.abs(diff).argmax(1)
    d = diff[np.arange(len(obs)), axis]
    strides = np.asarray(NAV.strides)
    fits = strides[None, :] <= np.abs(d)[:, None] + 1e-9
    stride = np.where(fits.any(1), np.where(fits, np.arange(len(strides)), 0).max(1), 0)
    return np.stack([axis * 2 + (d < 0), stride, np.zeros_like(axis)], 1).astype(np.int64)


@pytest.fixture(scope="module")
def expert() -> Trajectories:
    return simulate(VectorNavigation(16, NAV), go_to_goal_0, np.array([1.0, 0.0]), seed=3)


def test_discriminator_separates_and_weights_move_towards_expert(expert: Trajectories) -> None:
    assert expert.returns()[:, 0].mean() > expert.returns()[:, 1].mean() + 5  # near goal 0
    airl = AIRL(expert, NAV, SMALL, seed=0)
    np.testing.assert_allclose(airl.weights(), [0.5, 0.5], atol=1e-6)
    res = airl.train(6)
    print("accuracy", res.disc_accuracy, "w", res.w_history[-1])
    # Real run: accuracy 0.51 -> 0.94 within 6 iterations, w_0 0.5 -> 0.985.
    assert res.disc_accuracy[-1] > 0.8
    assert res.w_history[-1, 0] > 0.7 and np.all(np.diff(res.w_history[:, 0]) > -1e-3)
    assert res.w_history.shape == (7, 2) and res.env_steps.tolist() == [80 * i for i in range(7)]
    assert res.disc_loss[-1] < res.disc_loss[0]


def test_reward_wrapper_speaks_the_protocol() -> None:
    base = VectorNavigation(3, NAV, seed=0)
    pol = ContextualActorCritic(base.observation_size, 1, base.action_nvec, seed=0)
    disc = AIRLDiscriminator(base.observation_size, 2, seed=0)
    env = AIRLRewardEnv(base, disc, pol)
    assert isinstance(env, BatchedEnv)
    obs = env.reset(seed=1)
    assert obs.shape == (3, env.observation_size) and env.weights.shape == (3, 1)
    env.set_weights(np.ones((3, 1)))
    with pytest.raises(ValueError):
        env.set_weights(np.array([[0.5, 0.5]] * 3))
    rng = np.random.default_rng(0)
    for t in range(NAV.max_steps):
        a = rng.integers(0, env.action_nvec, size=(3, 3))
        b = env.step(a)
        assert b.rewards.shape == (3,) and b.subrewards.shape == (3, 1)
        np.testing.assert_allclose(b.subrewards[:, 0], b.rewards)
        assert b.truncated.all() == (t == NAV.max_steps - 1)
    tr = env.drain()
    assert tr.obs.shape == (NAV.max_steps, 3, env.observation_size)
    # s' of every step is the next step's observation, the final one included.
    np.testing.assert_array_equal(tr.next_obs[:-1], tr.obs[1:])
    assert not np.array_equal(tr.next_obs[-1], env.reset(seed=1))
    with torch.no_grad():
        st = torch.as_tensor(tr.obs[0])
        w = torch.ones(3, 1)
        _, logp, _, _ = pol.get_action_and_value(st, w, torch.as_tensor(tr.actions[0]))
        f = disc.f(st, torch.as_tensor(tr.next_obs[0]), torch.as_tensor(tr.phi[0]))
    assert len(tr.episodes(NAV.max_steps)) == 3
    env2 = AIRLRewardEnv(VectorNavigation(3, NAV, seed=0), disc, pol)
    env2.reset(seed=1)
    np.testing.assert_allclose(env2.step(tr.actions[0]).rewards, (f - logp).numpy(), atol=1e-5)


def test_warmstart_round_trip_and_corrupt_checkpoint(expert: Trajectories, tmp_path: Path
                                                     ) -> None:
    cfg = AIRLConfig.nav5d(n_sim=2, episodes_per_update=2, n_w=4, n_expert=4, disc_lr=0.05)
    airl = AIRL(expert, NAV, cfg, seed=1)
    airl.train(2, checkpoint=(2, tmp_path / "warm.pt"))
    warm = AIRL(expert, NAV, cfg, seed=5, warmstart=tmp_path / "warm.pt")
    np.testing.assert_allclose(warm.weights(), airl.weights(), atol=1e-7)
    for a, b in zip(warm.policy.state_dict().values(), airl.policy.state_dict().values(),
                    strict=True):  # fmt: skip
        assert torch.equal(a, b)
    fresh = AIRL(expert, NAV, cfg, seed=5)
    assert not np.allclose(fresh.weights(), airl.weights())
    meta = load_checkpoint(tmp_path / "warm.pt", fresh.policy, fresh.disc)
    assert meta["iteration"] == 2 and meta["env_steps"] == 2 * 2 * 20
    data = (tmp_path / "warm.pt").read_bytes()
    (tmp_path / "bad.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable AIRL checkpoint"):
        AIRL(expert, NAV, cfg, warmstart=tmp_path / "bad.pt")
    other = NavConfig(dims=3, num_goals=2, max_steps=20)
    with pytest.raises(ValueError, match="does not fit"):
        AIRL(simulate(VectorNavigation(2, other), lambda o, w, m: np.zeros((len(o), 3), int),
                      np.array([1.0, 0.0])), other, cfg, warmstart=tmp_path / "warm.pt")
    with pytest.raises(ValueError, match="multiple of n_sim"):
        AIRLConfig.nav5d(n_sim=3)


def test_nav5d_preset_is_table_3() -> None:
    c = AIRLConfig.nav5d()
    assert (c.iterations, c.episodes_per_update, c.num_epochs, c.batch_size, c.clip_coef,
            c.value_coef, c.entropy_coef, c.actor_lr, c.critic_lr, c.disc_lr, c.gamma,
            c.gae_lambda, c.n_sim, c.n_w, c.n_expert, c.disc_reg) == (
        10000, 8, 3, 150, 0.2, 0.5, 0.01, 3e-4, 1e-3, 1e-3, 0.99, 0.95, 8, 40, 32, 0.01)
    p = c.ppo_config(150)
    assert p.rollout_steps == 150 and p.episodes_per_update == 1 and p.num_epochs == 3


def test_expert_transitions_take_s_prime_from_the_recorded_final_observation() -> None:
    env = VectorNavigation(4, NAV, seed=0)
    traj = simulate(env, go_to_goal_0, np.array([1.0, 0.0]), seed=3)
    assert traj.final_obs is not None and traj.final_obs.shape == (4, env.observation_size)
    # Replaying the same seed by hand: the last step's s' is what the env returned as final_obs.
    replay = VectorNavigation(4, NAV)
    obs = replay.reset(seed=[s for s in np.random.SeedSequence(3).spawn(4)])
    for _ in range(NAV.max_steps):
        b = replay.step(go_to_goal_0(obs, None, None))
        obs = b.obs
    np.testing.assert_array_equal(traj.final_obs, b.final_obs)
    tr = expert_transitions(traj)
    np.testing.assert_array_equal(tr[0].next_obs[:-1], traj.obs[0, 1:NAV.max_steps])
    np.testing.assert_array_equal(tr[0].next_obs[-1], traj.final_obs[0])
    no_final = Trajectories(obs=traj.obs, actions=traj.actions, subrewards=traj.subrewards,
                            lengths=traj.lengths, weights=traj.weights, users=traj.users,
                            subreward_names=traj.subreward_names,
                            observation_names=traj.observation_names)
    with pytest.raises(ValueError, match="no final_obs"):
        expert_transitions(no_final)
