"""Contextual PPO (Appendix B.1, Table 1), written to be read top to bottom like CleanRL's ppo.py.

Every episode of every env row gets fresh reward weights w from a :class:`ContextSampler`;
the policy sees ``concat(obs, w)`` and is trained with the reward ``w . phi`` computed by the
environment. The trainer speaks :class:`arena.protocol.BatchedEnv`, so the same code trains on
the navigation task and, with ``learner_rows`` and an ``opponent``, in arena self-play.

Differences from plain CleanRL, all needed by the protocol or the paper:
  * separate Adam optimisers for actor and critic with their own learning rates (Table 1);
  * rows with ``active == False`` (dead units) are dropped from the loss and cut GAE;
  * a rollout is ``episodes_per_update * episode_length`` steps per row ("N episodes");
  * truncation is treated as termination (the protocol returns the post-reset observation,
    so there is nothing to bootstrap from; with gamma = 0.91 this touches only the last steps);
  * the value loss is ``value_coef * MSE`` as in equation 9 (no extra 1/2).

Speed on a CPU, where a small MLP's learner is bound by per-op overhead and slow kernels, not
by its matrix products: the rollout draws every action component at once
(:meth:`ContextualActorCritic.get_action_and_value`) and the learner scores them in one
log-softmax (:meth:`~ContextualActorCritic.score_grid`), both with -inf masks (exp() of
-1e8 takes libm's slow underflow path); the masks are laid out once per update, each epoch
gathers its shuffled batch once with ``index_select`` (3-5x faster than advanced indexing)
and slices minibatches from it; Adam is fused; per-context normalisation is three passes,
not a loop.
``torch.compile`` was measured and rejected: 119 s to compile this loss on this CPU.

Reproducibility: all randomness goes through the trainer's ``torch.Generator`` (action
sampling, minibatch shuffling), the sampler's ``np.random.Generator`` and the env's seed, so the
same seed gives the same run on CPU for the same ``torch.get_num_threads()``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np
import torch
from torch import nn

from arena.protocol import BatchedEnv, Policy, action_box, action_width
from arena.rollout import Rollout
from selfplay.checkpoint import ActorCritic, to_numpy_tree, to_torch_tree
from selfplay.context import ContextSampler, EpisodeRecord
from selfplay.ppo_batch import Batch, RewardScale, RolloutBuffer, gae, normalise_per_context
from selfplay.ppo_config import PRESETS, PPOConfig

__all__ = ["PRESETS", "PPOConfig", "PPOTrainer"]


def fused_adam(params: Any, lr: float, eps: float) -> torch.optim.Adam:
    """Adam, fused into one kernel where this torch has the CPU kernel (2.4+): 3x faster
    per step than the per-parameter loop on our small networks."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except RuntimeError:
        return torch.optim.Adam(params, lr=lr, eps=eps)


_LOSS_FIGURES = ("policy_loss", "value_loss", "entropy", "old_approx_kl", "approx_kl",
                 "clipfrac")


class PPOTrainer:
    """Contextual PPO on a batched env. See the module docstring.

    Args:
        env: any :class:`BatchedEnv`.
        policy: a :class:`ContextualActorCritic`, or a :class:`GaussianActorCritic` for an env
            with an action box (``actor`` and ``critic`` modules).
        config: hyperparameters.
        context_sampler: draws w at every episode start, for learner and opponent rows.
        seed: seeds env reset, action sampling and minibatch order.
        learner_rows: env rows the learner controls (default: all).
        opponent: ``(obs, w, mask) -> actions`` for the other rows (required if any).
    """

    def __init__(
        self,
        env: BatchedEnv,
        policy: ActorCritic,
        config: PPOConfig,
        context_sampler: ContextSampler,
        seed: int = 0,
        learner_rows: np.ndarray | None = None,
        opponent: Policy | None = None,
    ) -> None:
        self.env, self.policy, self.config, self.sampler = env, policy, config, context_sampler
        env_box, policy_box = action_box(env), action_box(policy)
        if (env_box is None) != (policy_box is None) or env_box != policy_box:
            raise ValueError(f"the policy's actions ({policy_box or 'categorical'}) are not the "
                             f"env's ({env_box or 'categorical'}): a Gaussian policy over the "
                             "env's ActionBox trains continuous actions")
        n = env.num_agents
        rows = np.arange(n) if learner_rows is None else np.asarray(learner_rows)
        rows = (
            np.flatnonzero(rows) if rows.dtype == np.bool_ and rows.size == n else np.unique(rows)
        )
        if (
            rows.size == 0
            or rows.min() < 0
            or rows.max() >= n
            or not np.issubdtype(rows.dtype, np.integer)
        ):
            raise ValueError(f"learner_rows must be row indices in [0, {n}), got {learner_rows!r}")
        self.learner_rows = rows.astype(np.int64)
        self.opponent_rows = np.setdiff1d(np.arange(n), self.learner_rows)
        if self.opponent_rows.size and opponent is None:
            raise ValueError(f"{self.opponent_rows.size} rows are not learner rows: give opponent")
        if context_sampler.num_subrewards != len(env.subreward_names):
            raise ValueError(
                f"sampler draws {context_sampler.num_subrewards} weights, env has "
                f"{len(env.subreward_names)} sub-rewards"
            )
        self.opponent = opponent
        self.rollout = Rollout(env, [(self.opponent_rows, opponent)], caller_rows=self.learner_rows)
        self.generator = torch.Generator().manual_seed(int(seed))
        c = config
        self.actor_opt = fused_adam(policy.actor_parameters(), c.actor_lr, c.adam_eps)
        self.critic_opt = fused_adam(policy.critic.parameters(), c.critic_lr, c.adam_eps)
        self.steps_per_update = c.rollout_steps * self.learner_rows.size
        self.reward_scale = RewardScale(rows.size, c.gamma) if c.norm_reward else None
        self.num_updates = max(1, math.ceil(c.total_steps / self.steps_per_update))
        # global_step counts learner rows x steps, the budget of total_steps (dead units'
        # rows included); active_steps counts the transitions where a learner acted.
        self.update, self.global_step, self.active_steps = 0, 0, 0
        k = len(env.subreward_names)
        self.rollout.reset(int(seed))
        self._weights = np.zeros((n, k))
        self._ep_return, self._ep_sub = np.zeros(n), np.zeros((n, k))
        self._ep_len = np.zeros(n, dtype=np.int64)
        self._new_contexts(np.arange(n))

    # ---- rollout -------------------------------------------------------------------------
    def _new_contexts(self, rows: np.ndarray) -> None:
        """Sample w for rows starting an episode and tell the env (Alg. 2, line 3)."""
        if rows.size:
            self._weights[rows] = self.sampler.sample(rows.size)
            self.env.set_weights(self._weights[rows], rows)

    def _learner_actions(self) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
        """pi's sampled actions of the learner rows, with their log-probabilities and values."""
        rows, ro = self.learner_rows, self.rollout
        obs = torch.as_tensor(ro.obs[rows])
        w = torch.as_tensor(self._weights[rows], dtype=torch.float32)
        m = ro.masked(rows)
        mask = None if m is None else torch.as_tensor(m)
        with torch.no_grad():
            act, logp, _, value = self.policy.get_action_and_value(
                obs, w, mask=mask, generator=self.generator)
        return act.numpy(), logp, value

    def collect_rollout(self) -> RolloutBuffer:
        """Run ``rollout_steps`` steps, recording learner transitions and finished episodes."""
        t_len, rows, ro = self.config.rollout_steps, self.learner_rows, self.rollout
        n_l, d = rows.size, self.env.observation_size
        k, m = self._weights.shape[1], ro.mask.shape[1]
        buf = RolloutBuffer(
            obs=torch.zeros(t_len, n_l, d), w=torch.zeros(t_len, n_l, k),
            mask=torch.ones(t_len, n_l, m, dtype=torch.bool),
            actions=torch.zeros(t_len, n_l, action_width(self.env), dtype=torch.long
                                if action_box(self.env) is None else torch.float32),
            logprobs=torch.zeros(t_len, n_l), values=torch.zeros(t_len, n_l),
            rewards=torch.zeros(t_len, n_l), dones=torch.zeros(t_len, n_l, dtype=torch.bool),
            active=torch.zeros(t_len, n_l, dtype=torch.bool),
        )  # fmt: skip
        any_masked = False
        learner = np.zeros(self.env.num_agents, dtype=bool)
        learner[rows] = True
        for t in range(t_len):
            buf.obs[t] = torch.as_tensor(ro.obs[rows])
            buf.w[t] = torch.as_tensor(self._weights[rows], dtype=torch.float32)
            buf.mask[t] = torch.as_tensor(ro.mask[rows])
            any_masked |= not ro.mask[rows].all()
            act, logp, value = self._learner_actions()
            buf.actions[t] = torch.as_tensor(act)
            buf.logprobs[t], buf.values[t] = logp, value
            step = ro.step(act).batch
            active = np.asarray(step.active, dtype=bool)
            ended = np.asarray(step.episode_start, dtype=bool)
            reward = np.asarray(step.rewards, np.float32)[rows]
            done = np.asarray(step.terminated) | np.asarray(step.truncated) | ended
            if self.reward_scale is not None:
                reward = self.reward_scale(reward, done[rows], active[rows])
            buf.rewards[t] = torch.as_tensor(reward)
            buf.active[t] = torch.as_tensor(active[rows])
            buf.dones[t] = torch.as_tensor(done[rows])
            # Episode bookkeeping (inactive rows have zero sub-rewards and add no length).
            self._ep_sub += step.subrewards
            self._ep_return += step.rewards
            self._ep_len += active
            for r in np.flatnonzero(ended & learner):
                buf.episodes.append(EpisodeRecord(
                    float(self._ep_return[r]), self._ep_sub[r].copy(), int(self._ep_len[r]),
                    self._weights[r].copy(), int(r)))  # fmt: skip
            self._ep_return[ended], self._ep_sub[ended], self._ep_len[ended] = 0.0, 0.0, 0
            self._new_contexts(np.flatnonzero(ended))
        if not any_masked:
            buf.mask = None
        return buf

    # ---- advantages ----------------------------------------------------------------------
    def compute_gae(self, buf: RolloutBuffer) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE(lambda) advantages and returns; inactive steps and episode ends cut the trace."""
        c, rows = self.config, self.learner_rows
        with torch.no_grad():
            next_value = self.policy.get_value(
                torch.as_tensor(self.rollout.obs[rows]),
                torch.as_tensor(self._weights[rows], dtype=torch.float32),
            )
        return gae(buf, next_value, c.gamma, c.gae_lambda)

    # ---- update --------------------------------------------------------------------------
    def _set_learning_rates(self) -> tuple[float, float]:
        c = self.config
        frac = 1.0 - self.update / self.num_updates if c.anneal_lr else 1.0
        for opt, lr in ((self.actor_opt, c.actor_lr), (self.critic_opt, c.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = frac * lr
        return frac * c.actor_lr, frac * c.critic_lr

    def optimise(self, buf: RolloutBuffer, advantages: torch.Tensor, returns: torch.Tensor) -> dict:
        """N_epoch epochs of clipped-surrogate updates over shuffled minibatches."""
        c = self.config
        batch = Batch.of_active(buf, advantages, returns, self.policy)
        n = batch.obs.shape[0]
        if n == 0:  # every learner row was inactive for the whole rollout
            return {"num_samples": 0, "epochs": 0, "explained_variance": float("nan")}
        num_mb = max(1, n // min(c.batch_size, n))
        logs: dict[str, list[float]] = {k: [] for k in _LOSS_FIGURES}
        epochs_run = 0
        for _ in range(c.num_epochs):
            epochs_run += 1
            perm = torch.randperm(n, generator=self.generator)
            for mb in batch.minibatches(perm, num_mb):
                loss = self._minibatch_loss(mb, logs)
                self._gradient_step(loss)
            if c.target_kl is not None and logs["approx_kl"][-1] > c.target_kl:
                break
        var_y = float(batch.returns.var()) if n > 1 else 0.0
        explained = (float("nan") if var_y == 0
                     else 1.0 - float((batch.returns - batch.values).var()) / var_y)
        out = {k: float(np.mean(v)) for k, v in logs.items()}
        out.update(explained_variance=explained, epochs=epochs_run, num_samples=n,
                   num_minibatches=num_mb)  # fmt: skip
        return out

    def _minibatch_loss(self, b: Batch, logs: dict[str, list[float]]) -> torch.Tensor:
        """Equation 9 on one minibatch: clipped surrogate, value MSE, entropy bonus."""
        c = self.config
        logp, entropy, value = self.policy.score_grid(b.obs, b.w, b.actions, b.choices)
        logratio = logp - b.logprobs
        ratio = logratio.exp()
        adv = b.advantages
        if c.norm_adv and c.norm_adv_per_context:
            adv = normalise_per_context(adv, b.w)
        elif c.norm_adv and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg_loss = torch.max(
            -adv * ratio, -adv * ratio.clamp(1 - c.clip_coef, 1 + c.clip_coef)
        ).mean()
        v_err = (value - b.returns) ** 2
        if c.clip_value_loss:
            v_clip = b.values + (value - b.values).clamp(-c.clip_coef, c.clip_coef)
            v_err = torch.max(v_err, (v_clip - b.returns) ** 2)
        v_loss = v_err.mean()
        ent = entropy.mean()
        with torch.no_grad():  # one conversion to floats per minibatch, not six
            figures = torch.stack([
                pg_loss, v_loss, ent, (-logratio).mean(), ((ratio - 1) - logratio).mean(),
                ((ratio - 1).abs() > c.clip_coef).float().mean()]).tolist()  # fmt: skip
        for name, value_ in zip(_LOSS_FIGURES, figures, strict=True):
            logs[name].append(value_)
        return pg_loss - c.entropy_coef * ent + c.value_coef * v_loss

    def _gradient_step(self, loss: torch.Tensor) -> None:
        """One Adam step of each optimiser. Actor and critic are clipped apart: they have
        their own optimisers and learning rates (Table 1), and one global norm would let the
        critic's large value-loss gradients (returns of -40 in the arena) shrink the actor's
        step to nothing."""
        self.actor_opt.zero_grad()
        self.critic_opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.actor_opt.param_groups[0]["params"],
                                 self.config.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic_opt.param_groups[0]["params"],
                                 self.config.max_grad_norm)
        self.actor_opt.step()
        self.critic_opt.step()

    # ---- public loop ---------------------------------------------------------------------
    def train_update(self) -> dict[str, Any]:
        """One rollout and one PPO update; returns the logged statistics."""
        start = time.perf_counter()
        lr_actor, lr_critic = self._set_learning_rates()
        buf = self.collect_rollout()
        rollout_time = time.perf_counter() - start
        advantages, returns = self.compute_gae(buf)
        stats = self.optimise(buf, advantages, returns)
        if getattr(self.policy, "obs_norm", False):  # after: one rollout, one set of stats
            self.policy.update_observation_stats(buf.obs[buf.active])
        self.update += 1
        self.global_step += self.steps_per_update
        self.active_steps += int(stats["num_samples"])
        elapsed = time.perf_counter() - start
        eps = buf.episodes
        k = self._weights.shape[1]
        stats.update(
            update=self.update, global_step=self.global_step, active_steps=self.active_steps,
            lr_actor=lr_actor,
            lr_critic=lr_critic, episodes=eps, num_episodes=len(eps),
            episode_return_mean=float(np.mean([e.episode_return for e in eps])) if eps else
            float("nan"),
            episode_length_mean=float(np.mean([e.length for e in eps])) if eps else float("nan"),
            subreward_returns_mean=(np.mean([e.subreward_returns for e in eps], axis=0) if eps
                                    else np.full(k, np.nan)).tolist(),
            active_fraction=float(buf.active.float().mean()),
            sps=self.steps_per_update / elapsed,
            rollout_sps=self.steps_per_update / rollout_time,
            time=elapsed,
        )  # fmt: skip
        return stats

    def train(
        self,
        total_steps: int | None = None,
        callback: Callable[[dict[str, Any]], bool | None] | None = None,
    ) -> list[dict[str, Any]]:
        """Update until ``total_steps`` learner transitions (default ``config.total_steps``);
        ``callback(stats)`` after each update may return False to stop early."""
        target = self.config.total_steps if total_steps is None else int(total_steps)
        history = []
        while self.global_step < target:
            stats = self.train_update()
            history.append(stats)
            if callback is not None and callback(stats) is False:
                break
        return history

    # ---- checkpointing -------------------------------------------------------------------
    def _carry(self) -> dict[str, np.ndarray]:
        return {
            "obs": self.rollout.obs, "mask": self.rollout.mask, "weights": self._weights,
            "ep_return": self._ep_return, "ep_sub": self._ep_sub, "ep_len": self._ep_len,
        }  # fmt: skip

    def state_dict(self) -> dict[str, Any]:
        """Policy, both optimisers, counters, RNG states, the rollout carry-over and the env's
        own state (if it has ``state_dict``). Loadable with ``torch.load(weights_only=True)``."""
        env_state = self.env.state_dict() if hasattr(self.env, "state_dict") else None
        return {
            "policy": self.policy.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "update": self.update,
            "global_step": self.global_step,
            "active_steps": self.active_steps,
            "torch_rng": self.generator.get_state(),
            "sampler": self.sampler.state_dict(),
            "carry": to_torch_tree(self._carry()),
            "env": to_torch_tree(env_state),
            "config": asdict(self.config),
            **({} if self.reward_scale is None else {
                "reward_scale": to_torch_tree(self.reward_scale.state_dict())}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; the env is restored too when it supports it, otherwise
        the run continues from the env's current state (not bit-identical)."""
        self.policy.load_state_dict(state["policy"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.update, self.global_step = int(state["update"]), int(state["global_step"])
        self.active_steps = int(state.get("active_steps", 0))  # absent in older checkpoints
        self.generator.set_state(state["torch_rng"])
        self.sampler.load_state_dict(state["sampler"])
        if self.reward_scale is not None and "reward_scale" in state:
            self.reward_scale.load_state_dict(to_numpy_tree(state["reward_scale"],
                                                            self.reward_scale.state_dict()))
        if state.get("env") is not None and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(to_numpy_tree(state["env"], self.env.state_dict()))
            carry = to_numpy_tree(state["carry"], self._carry())
            self.rollout.attach(carry["obs"], carry["mask"])
            self._weights = carry["weights"]
            self._ep_return, self._ep_sub = carry["ep_return"], carry["ep_sub"]
            self._ep_len = carry["ep_len"]
