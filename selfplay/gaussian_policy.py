"""The contextual actor-critic for continuous actions: a diagonal Gaussian pi(a | s, w).

The same shape as :class:`selfplay.policy.ContextualActorCritic` (w concatenated to the
observation, separate actor and critic MLPs, the same methods PPO, checkpoints and IRL's
rollouts call), with the categorical head replaced by a diagonal Gaussian over the env's
:class:`arena.protocol.ActionBox`. The actor's output is the mean in units of the box
(-1 and 1 at its edges); the log standard deviation is one learned parameter per dimension,
independent of the state (CleanRL's continuous PPO), started at ``log_std_init`` so that
the first samples span the box. Samples are not squashed: the env clips them to the box, and
PPO scores the unclipped sample, whose log-density is exact. "Greedy" play is the mean.

With ``obs_norm`` the network standardises each observation feature by a running mean and
variance it keeps as buffers (CleanRL's ``NormalizeObservation``, inside the network so that
the checkpoint carries it and IRL's rollouts see what training saw; clipped to +-10). The
trainer updates them after each PPO update (:meth:`update_observation_stats`), so that the
log-densities of one rollout and of its optimisation are computed under the same statistics.
Unbounded observations (MuJoCo's velocities) need it; bounded ones are already scaled to
[-1, 1] by the env adapter.

With ``std_from_w`` the log standard deviation is an affine function of w (still not of the
state): ``log_std = b + W w``, W started at zero. A state-independent spread is one spread
for every w, so where a sub-reward prices the action itself (MuJoCo's control cost) the
exploration noise costs every w alike and that sub-reward's return cannot follow w; letting
the spread follow w gives the policy that freedom and keeps CleanRL's design otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from arena.protocol import ActionBox
from selfplay.policy import ChoiceGrid, merge_moments, tanh_mlp

__all__ = ["GaussianActorCritic", "LOG_STD_RANGE"]

LOG_STD_RANGE = (-5.0, 2.0)
"""Bounds of the log standard deviation in box units: a policy that has collapsed its
spread to nothing, or blown it up, cannot push the log-density to overflow."""
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_COUNT_EPS = 1e-4  # Gymnasium's RunningMeanStd prior count: the first batch sets the stats


class GaussianActorCritic(nn.Module):
    """Separate actor and critic MLPs over ``concat(obs, w)``; actions in ``action_box``.

    Args:
        obs_size: length D of an observation row (without w).
        num_subrewards: K, the length of w.
        action_low, action_high: (A,) finite bounds of the action box.
        hidden_sizes: widths of the hidden layers.
        log_std_init: the starting log standard deviation, in units of the half-width.
        obs_norm: standardise observations by running statistics (see the module).
        std_from_w: the log standard deviation is affine in w (see the module).
        seed: seeds the orthogonal initialisation (None: torch's global generator).
    """

    def __init__(self, obs_size: int, num_subrewards: int, action_low: Sequence[float],
                 action_high: Sequence[float], hidden_sizes: Sequence[int] = (64, 64),
                 log_std_init: float = 0.0, obs_norm: bool = False,
                 std_from_w: bool = False, seed: int | None = None) -> None:
        super().__init__()
        box = ActionBox(np.asarray(action_low, np.float64), np.asarray(action_high, np.float64))
        hidden = [int(h) for h in hidden_sizes]
        if obs_size < 1 or num_subrewards < 1 or not hidden or min(hidden) < 1:
            raise ValueError(f"bad policy shape: obs_size={obs_size}, num_subrewards="
                             f"{num_subrewards}, hidden_sizes={hidden_sizes!r}")
        self.obs_size, self.num_subrewards = int(obs_size), int(num_subrewards)
        self.hidden_sizes, self.action_box = tuple(hidden), box
        self.action_nvec: tuple[int, ...] = ()  # no categorical components
        self.log_std_init = float(log_std_init)
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        n_in = self.obs_size + self.num_subrewards
        self.actor = tanh_mlp([n_in, *hidden, box.dim], 0.01, gen)
        self.critic = tanh_mlp([n_in, *hidden, 1], 1.0, gen)
        self.log_std = nn.Parameter(torch.full((box.dim,), self.log_std_init))
        self.std_from_w = bool(std_from_w)
        if self.std_from_w:  # log_std + W w; W = 0 starts as the state-independent spread
            self.log_std_w = nn.Parameter(torch.zeros(self.num_subrewards, box.dim))
        self.register_buffer("_centre", torch.tensor((box.low + box.high) / 2),
                             persistent=False)
        self.register_buffer("_half", torch.tensor((box.high - box.low) / 2), persistent=False)
        self.obs_norm = bool(obs_norm)
        if self.obs_norm:  # float64: a running sum over millions of rows stays exact enough
            self.register_buffer("obs_mean", torch.zeros(self.obs_size, dtype=torch.float64))
            self.register_buffer("obs_var", torch.ones(self.obs_size, dtype=torch.float64))
            self.register_buffer("obs_count", torch.tensor(_COUNT_EPS, dtype=torch.float64))

    def architecture(self) -> dict[str, Any]:
        """Constructor arguments (JSON-able), used by :mod:`selfplay.checkpoint`."""
        return {"obs_size": self.obs_size, "num_subrewards": self.num_subrewards,
                "action_low": self.action_box.low.tolist(),
                "action_high": self.action_box.high.tolist(),
                "hidden_sizes": list(self.hidden_sizes), "log_std_init": self.log_std_init,
                **({"obs_norm": True} if self.obs_norm else {}),
                **({"std_from_w": True} if self.std_from_w else {})}

    @torch.no_grad()
    def update_observation_stats(self, obs: torch.Tensor) -> None:
        """Merge a batch of observation rows (M, D) into the running mean and variance
        (Chan et al.'s parallel update, as Gymnasium's ``RunningMeanStd``)."""
        if not self.obs_norm or obs.numel() == 0:
            return
        x = obs.reshape(-1, self.obs_size).to(torch.float64)
        count, mean, var = merge_moments(self.obs_count, self.obs_mean, self.obs_var,
                                         x.shape[0], x.mean(0), x.var(0, unbiased=False))
        self.obs_count.copy_(count)
        self.obs_mean.copy_(mean)
        self.obs_var.copy_(var)

    def _inputs(self, obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        if obs.shape[-1] != self.obs_size or w.shape[-1] != self.num_subrewards:
            raise ValueError(f"expected obs (..., {self.obs_size}) and w (..., "
                             f"{self.num_subrewards}), got {tuple(obs.shape)} and "
                             f"{tuple(w.shape)}")  # fmt: skip
        if self.obs_norm:
            scale = (self.obs_var + 1e-8).rsqrt()
            obs = ((obs - self.obs_mean.to(obs.dtype)) * scale.to(obs.dtype)).clamp(-10.0, 10.0)
        return torch.cat([obs, w.to(obs.dtype)], dim=-1)

    def actor_parameters(self) -> list[nn.Parameter]:
        """What the actor's optimiser steps."""
        return [*self.actor.parameters(), self.log_std,
                *([self.log_std_w] if self.std_from_w else [])]

    def get_value(self, obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """V(s, w), shape (N,)."""
        return self.critic(self._inputs(obs, w)).squeeze(-1)

    def _loc_scale(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        centre, half = self._centre.to(x.dtype), self._half.to(x.dtype)
        if self.std_from_w:  # w is the last K columns of the network's input
            w = x[:, self.obs_size:]
            log_std = (self.log_std.to(x.dtype) + w @ self.log_std_w.to(x.dtype))
            scale = half * log_std.clamp(*LOG_STD_RANGE).exp()
        else:
            log_std = self.log_std.clamp(*LOG_STD_RANGE).to(x.dtype)
            scale = (half * log_std.exp()).expand(x.shape[0], -1)
        return centre + half * self.actor(x), scale

    def distribution(self, obs: torch.Tensor, w: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean (N, A), standard deviation (N, A)) of the action, in the env's units."""
        return self._loc_scale(self._inputs(obs, w))

    @staticmethod
    def _log_prob_entropy(action: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor
                          ) -> tuple[torch.Tensor, torch.Tensor]:
        z = (action.to(loc.dtype) - loc) / scale
        log_scale = scale.log()
        logp = (-0.5 * z * z - log_scale - _HALF_LOG_2PI).sum(-1)
        return logp, (0.5 + _HALF_LOG_2PI + log_scale).sum(-1)

    def get_action_and_value(self, obs: torch.Tensor, w: torch.Tensor,
                             action: torch.Tensor | None = None,
                             mask: torch.Tensor | None = None,
                             generator: torch.Generator | None = None
                             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample (or score a given) action: (action (N, A) float, log-density (N,), entropy
        (N,), value (N,)). ``mask`` is ignored (a box has nothing to mask)."""
        x = self._inputs(obs, w)
        loc, scale = self._loc_scale(x)
        if action is None:
            noise = torch.randn(loc.shape, generator=generator, dtype=loc.dtype)
            action = (loc + scale * noise).detach()
        logp, entropy = self._log_prob_entropy(action, loc, scale)
        return action, logp, entropy, self.critic(x).squeeze(-1)

    def choice_grid(self, mask: torch.Tensor | None) -> ChoiceGrid:
        """Nothing to lay out: a box has no choices (the learner's batch carries this)."""
        return ChoiceGrid(None, torch.zeros(0), torch.zeros(0, dtype=torch.bool))

    def score_grid(self, obs: torch.Tensor, w: torch.Tensor, action: torch.Tensor,
                   choices: ChoiceGrid) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The learner's forward: (log-density (N,), entropy (N,), value (N,)) of ``action``."""
        x = self._inputs(obs, w)
        logp, entropy = self._log_prob_entropy(action, *self._loc_scale(x))
        return logp, entropy, self.critic(x).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None,
            deterministic: bool = False, generator: torch.Generator | None = None
            ) -> np.ndarray:
        """numpy-facing policy: obs (N, D), w (N, K) or (K,) -> (N, A) float64 actions,
        unclipped (the env clips). ``deterministic`` plays the mean."""
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        if obs_t.ndim == 1:
            obs_t = obs_t[None]
        w_t = torch.as_tensor(np.asarray(w, dtype=np.float32))
        w_t = w_t.expand(obs_t.shape[0], -1) if w_t.ndim == 1 else w_t
        loc, scale = self.distribution(obs_t, w_t)
        if not deterministic:
            loc = loc + scale * torch.randn(loc.shape, generator=generator)
        return loc.numpy().astype(np.float64)
