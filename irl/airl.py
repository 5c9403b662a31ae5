"""The AIRL baseline (Fu et al., 2018) of Section 4.1.2 / Appendix B.2 and Table 3.

One AIRL run recovers one user's reward weights from that user's expert episodes:

* the discriminator's logit is ``f(s, a, s') - log pi(a | s)`` (equation 4 in its numerically
  stable form: D = exp(f) / (exp(f) + pi) = sigmoid(f - log pi)), with
  ``f = g(s') + gamma h(s') - h(s)``;
* ``g = beta * softmax(psi) . phi`` is the linear combination of the task's sub-rewards phi
  (the sub-reward vector of the transition, a function of the next state) with softmax
  weights, so AIRL yields a w to compare with cRL+IRL (Section 4.1.2). ``beta = exp(log_beta)``
  is a learned positive scale (our addition, ``learn_scale``): without it the logit could not
  grow beyond the fixed size of phi and the discriminator would stay weak; it does not change
  the recovered w. A learned constant ``b`` (also ours) is added to g: the logit f - log pi
  starts near log(number of actions) for a near-uniform policy, and h cannot supply a constant
  (gamma h(s') - h(s) cancels it), so without b every transition looks like an expert's. It is
  initialised to -log(prod action_nvec) so the logit starts at about 0; a constant reward per
  step changes neither w nor the optimal policy of fixed-length episodes;
* ``h`` is a small tanh MLP on the observation (Fu et al. D.1: the shaping term);
* the generator is our contextual PPO (:class:`selfplay.ppo.PPOTrainer`, unchanged) with a
  constant one-dimensional context (w = [1]), trained on R = log D - log(1 - D) =
  f - log pi, which :class:`AIRLRewardEnv` computes inside a BatchedEnv wrapper around
  :class:`arena.navigation.VectorNavigation`;
* the discriminator is trained with binary cross-entropy (expert transitions labelled 1, the
  last N_w simulated episodes labelled 0, each class weighted 1/2) and AdamW(betas 0.5, 0.999);
  Table 3's regulariser c_3 is AdamW's (decoupled) weight decay on every discriminator
  parameter.

One iteration (``N_AIRL`` of them): the PPO trainer simulates N_sim episodes with the current
reward and policy and updates the policy on them (``train_update``), then the discriminator
takes ``disc_updates`` steps on those episodes' ring buffer and an expert batch. (Appendix B.2
updates the discriminator between simulation and policy update; doing it after lets PPOTrainer
run unchanged and only shifts the reward by one iteration.) "Interactions" are env steps: one
agent step in one navigation task.
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from arena.cli import positive_int, positive_number
from arena.navigation import NavConfig, VectorNavigation
from arena.protocol import BatchedEnv, action_box, check_simplex
from irl.airl_reward import (
    CHECKPOINT_FORMAT,
    AIRLDiscriminator,
    AIRLRewardEnv,
    Transitions,
    expert_transitions,
    load_checkpoint,
    policy_log_prob,
    save_checkpoint,
)
from irl.seeds import SeedTag
from irl.trajectories import Trajectories
from selfplay.context import ContextSampler
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig, PPOTrainer

# The reward side lives in irl.airl_reward; its names stay importable from here.
__all__ = ["AIRL", "CHECKPOINT_FORMAT", "AIRLConfig", "AIRLDiscriminator", "AIRLResult",
           "AIRLRewardEnv", "Transitions", "expert_transitions", "load_checkpoint",
           "policy_log_prob", "save_checkpoint"]


@dataclass(frozen=True)
class AIRLConfig:
    """AIRL hyperparameters; defaults are Table 3 (5-D navigation)."""

    iterations: int = 10_000
    """N_AIRL, Table 3: discriminator + policy iterations."""
    episodes_per_update: int = 8
    """N, Table 3: PPO episodes per update (= N_sim here)."""
    num_epochs: int = 3
    """N_epoch, Table 3: PPO passes over each rollout."""
    batch_size: int = 150
    """N_batch, Table 3: PPO minibatch size."""
    clip_coef: float = 0.2
    """epsilon, Table 3: PPO ratio clip."""
    value_coef: float = 0.5
    """c_1, Table 3: weight of the value loss."""
    entropy_coef: float = 0.01
    """c_2, Table 3: weight of the entropy bonus."""
    actor_lr: float = 3e-4
    """alpha_actor, Table 3."""
    critic_lr: float = 1e-3
    """alpha_critic, Table 3."""
    disc_lr: float = 1e-3
    """alpha_D, Table 3: AdamW learning rate of the discriminator."""
    gamma: float = 0.99
    """gamma, Table 3: discount of PPO and of the shaping gamma h(s')."""
    gae_lambda: float = 0.95
    """lambda, Table 3."""
    n_sim: int = 8
    """N_sim, Table 3: episodes simulated per iteration (parallel env rows)."""
    n_w: int = 40
    """N_w, Table 3: the last N_w simulated episodes are the negatives."""
    n_expert: int = 32
    """N_expert, Table 3: expert episodes sampled per discriminator step."""
    disc_reg: float = 0.01
    """c_3, Table 3: used as AdamW weight decay (see module docstring)."""
    disc_betas: tuple[float, float] = (0.5, 0.999)
    """B.2: AdamW smoothing parameters."""
    disc_updates: int = 1
    """Ours: discriminator steps per iteration (B.2: one update)."""
    h_hidden: tuple[int, ...] = (32, 32)
    """Ours: widths of the shaping network h."""
    policy_hidden: tuple[int, ...] = (64, 64)
    """Ours: same widths as the contextual policy."""
    learn_scale: bool = True
    """Ours: learn beta in g = beta * w . phi (module docstring)."""
    init: str = "random"
    """random: psi ~ N(0, init_scale^2) seeded like cRL+IRL's nu."""
    init_scale: float = 1.0
    """Our choice, as IRLConfig.init_scale."""
    warmstart_iteration: int = 2000
    """Sec. 4.1.2: AIRL warmstart starts from this iteration."""
    preset: str = "nav5d"
    """Name of the preset these values started from (for results)."""

    def __post_init__(self) -> None:
        for name in ("iterations", "episodes_per_update", "num_epochs", "batch_size", "n_sim",
                     "n_w", "n_expert", "disc_updates", "warmstart_iteration"):  # fmt: skip
            positive_int("AIRLConfig", name, getattr(self, name))
        for name in ("clip_coef", "actor_lr", "critic_lr", "disc_lr", "init_scale"):
            positive_number("AIRLConfig", name, getattr(self, name))
        if self.episodes_per_update % self.n_sim:
            raise ValueError(f"AIRLConfig: episodes_per_update ({self.episodes_per_update}) "
                             f"must be a multiple of n_sim ({self.n_sim}), the env rows")
        if self.init not in ("random", "uniform"):
            raise ValueError(f"AIRLConfig.init must be 'random' or 'uniform', got {self.init!r}")
        if not 0 <= self.gamma <= 1 or self.disc_reg < 0:
            raise ValueError("AIRLConfig: gamma must lie in [0, 1] and disc_reg be >= 0")

    @classmethod
    def nav5d(cls, **overrides: Any) -> AIRLConfig:
        """Table 3, 5-D navigation."""
        return replace(cls(), **overrides)

    def ppo_config(self, episode_length: int) -> PPOConfig:
        """Table 3's PPO values as a :class:`PPOConfig` for an env of ``n_sim`` rows."""
        return PPOConfig(total_steps=10**12, num_arenas=self.n_sim,
                         episodes_per_update=self.episodes_per_update // self.n_sim,
                         episode_length=episode_length, num_epochs=self.num_epochs,
                         batch_size=self.batch_size, clip_coef=self.clip_coef,
                         value_coef=self.value_coef, entropy_coef=self.entropy_coef,
                         actor_lr=self.actor_lr, critic_lr=self.critic_lr, gamma=self.gamma,
                         gae_lambda=self.gae_lambda, hidden_sizes=self.policy_hidden,
                         preset="airl-" + self.preset)  # fmt: skip


@dataclass
class AIRLResult:
    """Record of one AIRL run: w and cumulative env steps before and after each iteration."""

    w_history: np.ndarray  # (I + 1, K)
    env_steps: np.ndarray  # (I + 1,) int64, generator env steps so far
    disc_accuracy: np.ndarray  # (I,) balanced accuracy of the discriminator step's batch
    disc_loss: np.ndarray  # (I,)
    episode_return: np.ndarray  # (I,) mean learned-reward return of the simulated episodes
    seconds: float
    config: dict[str, Any] = field(default_factory=dict)


class AIRL:
    """One user's AIRL run (see the module docstring), on any batched env with fixed-length
    episodes (the paper's: the navigation task).

    Args:
        expert: the user's expert episodes (Trajectories from ``simulate``/``record_population``,
            which keep each episode's final observation).
        env: the task they were recorded on: a :class:`NavConfig`, or ``n -> BatchedEnv``
            building ``n`` parallel copies of it.
        config: :class:`AIRLConfig`.
        seed: seeds the policy, h, the env and the expert batches.
        init_w: initial softmax weights (e.g. cRL+IRL's random start for the same user);
            default from ``config.init``.
        warmstart: path of a checkpoint (:meth:`save`) to initialise policy and
            discriminator from (AIRL warmstart); ``init_w`` is then ignored.
    """

    def __init__(self, expert: Trajectories, env: NavConfig | Callable[[int], BatchedEnv],
                 config: AIRLConfig, seed: int = 0, init_w: np.ndarray | None = None,
                 warmstart: str | os.PathLike | None = None) -> None:
        self.config = config
        if isinstance(env, NavConfig):
            nav = env
            env = lambda n: VectorNavigation(n, nav)  # noqa: E731
        env = env(config.n_sim)
        if action_box(env) is not None:
            raise ValueError(f"the AIRL baseline takes discrete actions (its policy is "
                             f"categorical, its reward prior -log prod(action_nvec)); this env's "
                             f"actions are continuous ({action_box(env)}): use amortised or "
                             "gradient IRL")
        self.env_config = env.config_dict()
        self.episode_length = int(self.env_config["max_steps"])
        k = len(env.subreward_names)
        if len(expert.subreward_names) != k:
            raise ValueError(f"expert has {len(expert.subreward_names)} sub-rewards, task {k}")
        if expert.observation_names and tuple(expert.observation_names) != tuple(
                env.observation_names):  # fmt: skip
            raise ValueError("expert episodes were recorded on another task: observation "
                             "names differ")
        self.expert = expert_transitions(expert)
        self.policy = ContextualActorCritic(env.observation_size, 1, env.action_nvec,
                                            config.policy_hidden, seed=seed)  # fmt: skip
        self.disc = AIRLDiscriminator(env.observation_size, k, config.gamma, config.h_hidden,
                                      config.learn_scale, -float(np.log(env.action_nvec).sum()),
                                      seed=seed + 1)  # fmt: skip
        if warmstart is not None:
            load_checkpoint(warmstart, self.policy, self.disc)
        else:
            if init_w is None and config.init == "random":
                nu = np.random.default_rng(seed).normal(0.0, config.init_scale, k)
            else:
                w = np.full(k, 1.0 / k) if init_w is None else check_simplex(init_w, k)
                nu = np.log(np.maximum(w, 1e-12))
            with torch.no_grad():
                self.disc.psi.copy_(torch.as_tensor(nu - nu.mean(), dtype=torch.float32))
        self.env = AIRLRewardEnv(env, self.disc, self.policy)
        self.ppo = PPOTrainer(self.env, self.policy, config.ppo_config(self.episode_length),
                              ContextSampler(1, seed=seed), seed=seed)  # fmt: skip
        self.disc_opt = torch.optim.AdamW(self.disc.parameters(), lr=config.disc_lr,
                                          betas=config.disc_betas, weight_decay=config.disc_reg)
        self.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SeedTag.AIRL,)))
        self.sim: deque[Transitions] = deque(maxlen=config.n_w)
        self.iteration, self.env_steps = 0, 0

    def weights(self) -> np.ndarray:
        with torch.no_grad():
            return self.disc.weights().double().numpy().copy()

    def _batch(self, eps: list[Transitions]) -> tuple[torch.Tensor, ...]:
        return tuple(torch.as_tensor(np.concatenate([getattr(e, n) for e in eps]))
                     for n in ("obs", "actions", "next_obs", "phi"))  # fmt: skip

    def discriminator_step(self) -> tuple[float, float]:
        """One BCE step (expert = 1, simulated = 0, classes weighted equally); returns
        (loss, balanced accuracy) on the batch."""
        c = self.config
        pick = self.rng.choice(len(self.expert), c.n_expert, replace=len(self.expert) < c.n_expert)
        parts = [self._batch([self.expert[i] for i in pick]), self._batch(list(self.sim))]
        logits = []
        for obs, act, nxt, phi in parts:
            with torch.no_grad():
                log_pi = policy_log_prob(self.policy, obs, act)
            logits.append(self.disc.logits(obs, nxt, phi, log_pi))
        bce = nn.functional.binary_cross_entropy_with_logits
        loss = 0.5 * (bce(logits[0], torch.ones_like(logits[0]))
                      + bce(logits[1], torch.zeros_like(logits[1])))  # fmt: skip
        self.disc_opt.zero_grad()
        loss.backward()
        self.disc_opt.step()
        acc = 0.5 * (float((logits[0] > 0).float().mean()) + float((logits[1] < 0).float().mean()))
        return loss.item(), acc

    def iterate(self) -> dict[str, float]:
        """One AIRL iteration: simulate + PPO update, then the discriminator step(s)."""
        stats = self.ppo.train_update()
        self.env_steps += self.ppo.steps_per_update
        self.sim.extend(self.env.drain().episodes(self.episode_length))
        loss, acc = zip(*[self.discriminator_step() for _ in range(self.config.disc_updates)],
                        strict=True)  # fmt: skip
        self.iteration += 1
        return {"disc_loss": loss[-1], "disc_accuracy": acc[-1],
                "episode_return": float(stats["episode_return_mean"])}

    def train(self, iterations: int | None = None, progress: bool = False,
              checkpoint: tuple[int, str | os.PathLike] | None = None,
              callback: Callable[[int, np.ndarray], None] | None = None) -> AIRLResult:
        """Run ``iterations`` (default ``config.iterations``); ``checkpoint=(i, path)`` saves
        the warmstart checkpoint after iteration i."""
        start = time.perf_counter()
        n = self.config.iterations if iterations is None else int(iterations)
        w_hist, steps, logs = [self.weights()], [self.env_steps], []
        for _ in tqdm(range(n), desc="AIRL", disable=not progress, leave=False):
            logs.append(self.iterate())
            w_hist.append(self.weights())
            steps.append(self.env_steps)
            if checkpoint is not None and self.iteration == checkpoint[0]:
                self.save(checkpoint[1])
            if callback is not None:
                callback(self.iteration, w_hist[-1])
        col = {k: np.array([x[k] for x in logs]) for k in
               ("disc_accuracy", "disc_loss", "episode_return")}  # fmt: skip
        return AIRLResult(np.stack(w_hist), np.asarray(steps, np.int64), seconds=
                          time.perf_counter() - start, config=asdict(self.config), **col)

    def save(self, path: str | os.PathLike) -> Path:
        """Atomically write policy and discriminator (weights_only-loadable) for warmstart."""
        meta = {"iteration": self.iteration, "env_steps": self.env_steps,
                "config": asdict(self.config), "env_config": self.env_config,
                "policy_architecture": self.policy.architecture(),
                "weights": self.weights().tolist()}  # fmt: skip
        return save_checkpoint(path, self.policy, self.disc, meta)
