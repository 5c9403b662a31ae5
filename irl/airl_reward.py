"""AIRL's reward side: the discriminator f(s, a, s') - log pi, the env wrapper that pays the
generator that reward and keeps every transition for the discriminator, and the checkpoint of
both (:mod:`irl.airl` has the method and its training loop)."""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from arena.atomic import atomic_write_bytes
from arena.protocol import BatchedEnv, StepBatch, check_simplex
from irl.trajectories import Trajectories
from selfplay.policy import ContextualActorCritic, tanh_mlp

__all__ = ["CHECKPOINT_FORMAT", "AIRLDiscriminator", "AIRLRewardEnv", "Transitions",
           "expert_transitions", "load_checkpoint", "policy_log_prob", "save_checkpoint"]

CHECKPOINT_FORMAT = "crlirl.airl.v1"


class AIRLDiscriminator(nn.Module):
    """f(s, a, s') = beta softmax(psi) . phi + b + gamma h(s') - h(s); logit = f - log pi."""

    def __init__(self, obs_size: int, num_subrewards: int, gamma: float = 0.99,
                 hidden_sizes: tuple[int, ...] = (32, 32), learn_scale: bool = True,
                 bias_init: float = 0.0, seed: int | None = None) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        self.obs_size, self.num_subrewards, self.gamma = obs_size, num_subrewards, float(gamma)
        self.psi = nn.Parameter(torch.zeros(num_subrewards))
        self.log_scale = nn.Parameter(torch.zeros(()), requires_grad=learn_scale)
        self.bias = nn.Parameter(torch.tensor(float(bias_init)))
        self.h = tanh_mlp([obs_size, *hidden_sizes, 1], 1.0, gen)

    def weights(self) -> torch.Tensor:
        """The recovered reward weights softmax(psi), (K,)."""
        return torch.softmax(self.psi, -1)

    def f(self, obs: torch.Tensor, next_obs: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        g = self.log_scale.exp() * (phi @ self.weights()) + self.bias
        h = self.h(torch.cat([obs, next_obs])).squeeze(-1)  # one forward for s and s'
        return g + self.gamma * h[obs.shape[0]:] - h[: obs.shape[0]]

    def logits(self, obs: torch.Tensor, next_obs: torch.Tensor, phi: torch.Tensor,
               log_pi: torch.Tensor) -> torch.Tensor:
        """log D - log(1 - D): the classifier logit and the generator's reward."""
        return self.f(obs, next_obs, phi) - log_pi


def policy_log_prob(policy: ContextualActorCritic, obs: torch.Tensor,
                    actions: torch.Tensor) -> torch.Tensor:
    """log pi(a | s) of the non-contextual AIRL policy (its context is the constant [1])."""
    w = torch.ones(obs.shape[0], policy.num_subrewards)
    logps = policy.log_probs(obs, w)  # the actor only: no critic forward on the hot path
    a = actions.long()
    return sum(lp.gather(-1, a[:, i : i + 1]).squeeze(-1) for i, lp in enumerate(logps))


@dataclass
class Transitions:
    """Transitions stacked (T, N, ...) in step order, as one rollout of the wrapper saw them."""

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    phi: np.ndarray

    def episodes(self, length: int) -> list[Transitions]:
        """Split a rollout whose T is a multiple of the episode length into (length, ...)
        episodes, row by row (episodes are aligned: the env auto-resets every ``length``)."""
        t, n = self.obs.shape[:2]
        if t % length:
            raise ValueError(f"rollout of {t} steps is not a multiple of episodes of {length}")
        out = []
        for r in range(n):
            for e in range(t // length):
                s = slice(e * length, (e + 1) * length)
                out.append(Transitions(self.obs[s, r], self.actions[s, r],
                                       self.next_obs[s, r], self.phi[s, r]))  # fmt: skip
        return out


class AIRLRewardEnv:
    """A :class:`BatchedEnv` over another whose reward is AIRL's f - log pi.

    It exposes one sub-reward (the learned reward) and constant weights [1], so the
    non-contextual AIRL policy is a ContextualActorCritic with K = 1 and PPOTrainer runs
    unchanged. Every transition (s, a, s', phi) is kept until :meth:`drain`, for the
    discriminator; s' is the observation before any auto-reset (``final_obs``).
    """

    subreward_names = ("airl_reward",)

    def __init__(self, env: BatchedEnv, discriminator: AIRLDiscriminator,
                 policy: ContextualActorCritic) -> None:
        self.env, self.discriminator, self.policy = env, discriminator, policy
        self.metadata = env.metadata
        self.num_agents, self.num_slots = env.num_agents, env.num_slots
        self.agents_per_slot = env.agents_per_slot
        self.observation_size = env.observation_size
        self.observation_names = env.observation_names
        self.action_nvec = env.action_nvec
        self.weights = np.ones((env.num_agents, 1))
        self._obs: np.ndarray | None = None
        self._log: list[tuple[np.ndarray, ...]] = []

    def reset(self, seed: Any = None) -> np.ndarray:
        self._obs = np.asarray(self.env.reset(seed), np.float32)
        return self._obs.copy()

    def step(self, actions: np.ndarray) -> StepBatch:
        if self._obs is None:
            raise RuntimeError("AIRLRewardEnv.step called before reset")
        b = self.env.step(actions)
        s, s_next = self._obs, np.asarray(b.obs if b.final_obs is None else b.final_obs,
                                          np.float32)
        a = np.asarray(actions, np.int64)
        phi = np.asarray(b.subrewards, np.float32)
        with torch.no_grad():
            st = torch.as_tensor(s)
            r = self.discriminator.logits(st, torch.as_tensor(s_next), torch.as_tensor(phi),
                                          policy_log_prob(self.policy, st, torch.as_tensor(a)))
        reward = r.numpy().astype(np.float32)
        self._log.append((s, a, s_next, phi))
        self._obs = np.asarray(b.obs, np.float32)
        return StepBatch(obs=b.obs, subrewards=reward[:, None], rewards=reward,
                         terminated=b.terminated, truncated=b.truncated, active=b.active,
                         episode_start=b.episode_start, action_mask=b.action_mask,
                         final_obs=b.final_obs)

    def set_weights(self, weights: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Accepts the constant context [1] only (AIRL's policy is not contextual)."""
        check_simplex(weights, 1)

    def action_mask(self) -> np.ndarray:
        return self.env.action_mask()

    def config_dict(self) -> dict[str, Any]:
        return {**self.env.config_dict(), "reward": "airl"}

    def drain(self) -> Transitions:
        """Transitions since the last drain, (T, N, ...), and forget them."""
        if not self._log:
            raise RuntimeError("AIRLRewardEnv.drain: no steps recorded")
        cols = [np.stack(c) for c in zip(*self._log, strict=True)]
        self._log = []
        return Transitions(*cols)


def expert_transitions(traj: Trajectories) -> list[Transitions]:
    """One :class:`Transitions` per expert episode (its valid steps only); s' comes from the
    recorded observations and each episode's ``final_obs``."""
    out = []
    for e in range(traj.num_episodes):
        n = int(traj.lengths[e])
        out.append(Transitions(traj.obs[e, :n], traj.actions[e, :n], traj.next_obs(e),
                               traj.subrewards[e, :n]))
    return out


def save_checkpoint(path: str | os.PathLike, policy: ContextualActorCritic,
                    disc: AIRLDiscriminator, metadata: dict[str, Any]) -> Path:
    """{format, policy, discriminator, metadata_json} via torch.save, written atomically."""
    buf = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, "policy": policy.state_dict(),
                "discriminator": disc.state_dict(),
                "metadata_json": json.dumps(metadata, sort_keys=True)}, buf)  # fmt: skip
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | os.PathLike, policy: ContextualActorCritic,
                    disc: AIRLDiscriminator) -> dict[str, Any]:
    """Load a :func:`save_checkpoint` file into ``policy`` and ``disc`` (weights_only, so it
    can never run code); returns its metadata. Anything unreadable raises ValueError."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise ValueError(f"{path}: not a readable AIRL checkpoint ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an AIRL checkpoint (format {CHECKPOINT_FORMAT!r} missing)")
    try:
        meta = json.loads(payload["metadata_json"])
        policy.load_state_dict(payload["policy"], strict=True)
        disc.load_state_dict(payload["discriminator"], strict=True)
    except (KeyError, TypeError, RuntimeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: AIRL checkpoint does not fit this task/config: {exc}") from exc
    return meta
