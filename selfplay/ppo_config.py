"""Hyperparameters of contextual PPO (Appendix B.1, Table 1) and the paper's two presets."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from arena.cli import positive_int, positive_number, unit_interval


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters; defaults are the 5-D navigation column of Table 1."""

    total_steps: int = 2_000_000
    """N_total, Table 1: learner transitions to train for."""
    num_arenas: int = 1
    """N_arenas, Table 1: parallel environments a script should build."""
    episodes_per_update: int = 3
    """N, Table 1: episodes collected per row before each update."""
    episode_length: int = 150
    """Steps per episode (Section 4.1.2); rollout = N * this per row."""
    num_epochs: int = 35
    """N_epoch, Table 1: passes over the rollout per update."""
    batch_size: int = 2048
    """N_batch, Table 1: minibatch size (capped at the rollout size)."""
    clip_coef: float = 0.125
    """epsilon, Table 1 ("KL clip fraction"): surrogate ratio clip."""
    value_coef: float = 0.5
    """c_1, Table 1 ("actor loss coefficient"): weight of value MSE."""
    entropy_coef: float = 0.031
    """c_2, Table 1: weight of the entropy bonus."""
    actor_lr: float = 0.005
    """alpha_actor, Table 1: Adam learning rate of the actor."""
    critic_lr: float = 0.021
    """alpha_critic, Table 1: Adam learning rate of the critic."""
    gamma: float = 0.91
    """gamma, Table 1: discount factor."""
    gae_lambda: float = 0.959
    """lambda, Table 1: GAE parameter."""
    max_grad_norm: float = 0.5
    """Not in Table 1 (CleanRL): global gradient-norm clip."""
    adam_eps: float = 1e-5
    """Not in Table 1 (CleanRL): Adam epsilon."""
    anneal_lr: bool = False
    """Not in Table 1: linearly anneal both learning rates to 0."""
    norm_adv: bool = True
    """Not in Table 1 (CleanRL): normalise advantages per minibatch."""
    norm_adv_per_context: bool = False
    """Ours: normalise within each context archetype (argmax of w), so a sub-reward with small
    returns is not drowned by one with large ones."""
    clip_value_loss: bool = False
    """Not in Table 1 (CleanRL option): clip value updates too."""
    norm_reward: bool = False
    """Not in Table 1 (CleanRL's continuous PPO, Gymnasium's ``NormalizeReward``): divide the
    learner's rewards by the running standard deviation of their discounted return, so the
    critic sees returns of order one whatever the env's scale (terminal rewards of +-100)."""
    norm_obs: bool = False
    """Not in Table 1 (CleanRL's continuous PPO, Gymnasium's ``NormalizeObservation``): the
    Gaussian network standardises observations by running statistics, updated after every
    update (``GaussianActorCritic(obs_norm=True)``); for unbounded observations (MuJoCo)."""
    std_from_w: bool = False
    """Ours: the Gaussian network's log standard deviation is affine in w
    (``GaussianActorCritic(std_from_w=True)``), so the exploration noise, and what a
    sub-reward on the action itself charges for it, can differ between contexts."""
    target_kl: float | None = None
    """Not in Table 1 (CleanRL option): stop epochs above this KL."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Sec. 3.2.3: two hidden layers (width ours), for scripts that build the
    ContextualActorCritic; the trainer itself takes a built policy."""
    preset: str = "nav5d"
    """Name of the preset these values started from (for metadata)."""

    def __post_init__(self) -> None:
        for name in ("total_steps", "num_arenas", "episodes_per_update", "episode_length",
                     "num_epochs", "batch_size"):  # fmt: skip
            positive_int("PPOConfig", name, getattr(self, name))
        for name in ("clip_coef", "actor_lr", "critic_lr", "max_grad_norm", "adam_eps"):
            positive_number("PPOConfig", name, getattr(self, name))
        for name in ("value_coef", "entropy_coef"):
            positive_number("PPOConfig", name, getattr(self, name), allow_zero=True)
        for name in ("gamma", "gae_lambda"):
            unit_interval("PPOConfig", name, getattr(self, name))
        if self.target_kl is not None and not self.target_kl > 0:
            raise ValueError(f"PPOConfig.target_kl must be > 0 or None, got {self.target_kl!r}")
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))

    @property
    def rollout_steps(self) -> int:
        """Time steps per row collected before each update."""
        return self.episodes_per_update * self.episode_length

    @classmethod
    def nav5d(cls, **overrides: Any) -> PPOConfig:
        """Table 1, 5-D navigation column."""
        return replace(cls(), **overrides)

    @classmethod
    def derk(cls, **overrides: Any) -> PPOConfig:
        """Table 1, Derk column."""
        base = cls(total_steps=500_000, num_arenas=32, episodes_per_update=4, num_epochs=20,
                   batch_size=4096, clip_coef=0.2, value_coef=0.5, entropy_coef=0.01,
                   actor_lr=0.003, critic_lr=0.005, gamma=0.99, gae_lambda=0.95,
                   preset="derk")  # fmt: skip
        return replace(base, **overrides)


    @classmethod
    def continuous(cls, **overrides: Any) -> PPOConfig:
        """Not the paper's: CleanRL's continuous-action PPO (``ppo_continuous_action.py``:
        learning rate 3e-4 annealed, 10 epochs, clip 0.2, no entropy bonus, gamma 0.99), for
        a Gaussian policy over 1000-step control episodes; one episode per row per update,
        minibatches of 512."""
        base = cls(total_steps=1_000_000, num_arenas=16, episodes_per_update=1,
                   episode_length=1000, num_epochs=10, batch_size=512, clip_coef=0.2,
                   value_coef=0.5, entropy_coef=0.0, actor_lr=3e-4, critic_lr=3e-4,
                   gamma=0.99, gae_lambda=0.95, anneal_lr=True, preset="continuous")  # fmt: skip
        return replace(base, **overrides)


PRESETS: dict[str, PPOConfig] = {"nav5d": PPOConfig.nav5d(), "derk": PPOConfig.derk(),
                                 "continuous": PPOConfig.continuous()}
