"""The data of one contextual PPO update: the rollout buffer, its GAE advantages, the
flattened batch of real transitions cut into minibatches, and advantage normalisation per
context archetype."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from selfplay.context import EpisodeRecord
from selfplay.policy import ChoiceGrid, ContextualActorCritic, merge_moments, rows_of

__all__ = ["Batch", "RewardScale", "RolloutBuffer", "gae", "normalise_per_context"]


def normalise_per_context(adv: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Advantages normalised to mean 0, std 1 (unbiased) within each archetype (argmax of w);
    an archetype with a single sample gets 0. One pass per statistic, not one per group."""
    group = w.argmax(dim=-1)
    k = w.shape[-1]
    count = torch.bincount(group, minlength=k).to(adv.dtype)
    mean = adv.new_zeros(k).index_add_(0, group, adv) / count.clamp(min=1)
    dev = adv - mean.index_select(0, group)
    var = adv.new_zeros(k).index_add_(0, group, dev * dev) / (count - 1).clamp(min=1)
    scaled = dev / (var.sqrt().index_select(0, group) + 1e-8)
    return torch.where(count.index_select(0, group) > 1, scaled, torch.zeros_like(adv))


@dataclass
class RolloutBuffer:
    obs: torch.Tensor  # (T, L, D)
    w: torch.Tensor  # (T, L, K)
    mask: torch.Tensor | None  # (T, L, M) or None when every choice was allowed
    actions: torch.Tensor  # (T, L, A)
    logprobs: torch.Tensor  # (T, L)
    values: torch.Tensor  # (T, L)
    rewards: torch.Tensor  # (T, L)
    dones: torch.Tensor  # (T, L) bool: episode ended after this step
    active: torch.Tensor  # (T, L) bool: the transition is real
    episodes: list[EpisodeRecord] = field(default_factory=list)


def gae(buf: RolloutBuffer, next_value: torch.Tensor, gamma: float, lam: float
        ) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(lambda) advantages and returns of a rollout whose last step bootstraps from
    ``next_value``; inactive steps and episode ends cut the trace."""
    # A step is a boundary if its episode ended or the row is not acting in the next step.
    boundary = buf.dones.clone()
    boundary[:-1] |= ~buf.active[1:]
    advantages = torch.zeros_like(buf.rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(buf.rewards.shape[0])):
        nv = next_value if t == buf.rewards.shape[0] - 1 else buf.values[t + 1]
        nonterminal = (~boundary[t]).float()
        delta = buf.rewards[t] + gamma * nv * nonterminal - buf.values[t]
        last = delta + gamma * lam * nonterminal * last
        last = torch.where(buf.active[t], last, torch.zeros_like(last))
        advantages[t] = last
    return advantages, advantages + buf.values


@dataclass(frozen=True)
class Batch:
    """The rollout's real transitions, flattened over (time, row), with the action masks laid
    out once for the learner's forward (:meth:`ContextualActorCritic.score_grid`)."""

    obs: torch.Tensor
    w: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    choices: ChoiceGrid

    @staticmethod
    def of_active(buf: RolloutBuffer, advantages: torch.Tensor, returns: torch.Tensor,
                  policy: ContextualActorCritic) -> Batch:
        keep = buf.active.reshape(-1).nonzero().squeeze(-1)  # only real transitions

        def flat(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(-1, *x.shape[2:]).index_select(0, keep)

        return Batch(flat(buf.obs), flat(buf.w), flat(buf.actions), flat(buf.logprobs),
                      flat(buf.values), flat(advantages), flat(returns),
                      policy.choice_grid(None if buf.mask is None else flat(buf.mask)))

    def rows(self, index: slice | torch.Tensor) -> Batch:
        """Some rows: a slice (a view) or an index tensor."""
        take = rows_of(index)
        return Batch(take(self.obs), take(self.w), take(self.actions), take(self.logprobs),
                      take(self.values), take(self.advantages), take(self.returns),
                      self.choices.rows(index))

    def minibatches(self, perm: torch.Tensor, num: int) -> list[Batch]:
        """The batch in the order ``perm``, cut into ``num`` contiguous minibatches (the
        same ones as ``tensor_split(perm, num)``): one gather per field per epoch instead of
        one per minibatch."""
        shuffled = self.rows(perm)
        sizes = [part.numel() for part in torch.tensor_split(perm, num)]
        ends = np.cumsum(sizes).tolist()
        return [shuffled.rows(slice(end - size, end)) for size, end in zip(sizes, ends,
                                                                          strict=True)]


class RewardScale:
    """Rewards divided by the running standard deviation of each row's discounted return
    (Gymnasium's ``NormalizeReward``: the return is ``gamma * return * (1 - done) + r``, its
    variance pooled over rows and steps by Chan's parallel update). Its state is numpy arrays
    and counts, saved with the trainer for an exact resume."""

    def __init__(self, rows: int, gamma: float, epsilon: float = 1e-8) -> None:
        self.gamma, self.epsilon = float(gamma), float(epsilon)
        self.returns = np.zeros(rows)
        self.count, self.mean, self.var = 1e-4, 0.0, 1.0  # Gymnasium's starting values

    def __call__(self, rewards: np.ndarray, done: np.ndarray, active: np.ndarray
                 ) -> np.ndarray:
        """The scaled rewards of one step; ``done`` rows start a new return after it, and
        only ``active`` rows (that acted) count towards the variance."""
        r = np.asarray(rewards, np.float64)
        self.returns = self.returns * self.gamma + r
        x = self.returns[np.asarray(active, bool)]
        if x.size:
            self.count, self.mean, self.var = merge_moments(
                self.count, self.mean, self.var, x.size, float(x.mean()), float(x.var()))
        self.returns = np.where(done, 0.0, self.returns)
        return (r / np.sqrt(self.var + self.epsilon)).astype(np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"returns": self.returns.copy(),
                "moments": np.array([self.count, self.mean, self.var])}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.returns = np.asarray(state["returns"], np.float64).copy()
        self.count, self.mean, self.var = (float(x) for x in np.asarray(state["moments"]))
