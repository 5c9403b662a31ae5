"""Real clients: Stable-Baselines3 on the single-agent view, PettingZoo's conversions."""

import numpy as np
import pytest

import arena

sb3 = pytest.importorskip("stable_baselines3")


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
