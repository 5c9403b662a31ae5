"""The contextual actor-critic pi(a | s, w), V(s, w) (Section 3.2.3).

The reward weights w are concatenated to the observation, as in the paper and in
morl-baselines' Envelope Q-learning, so one network serves every user preference. Actions are
MultiDiscrete: the actor's logits are split by ``action_nvec`` into independent categoricals
whose log-probabilities and entropies add up (CleanRL's MultiDiscrete PPO). Continuous
actions have a sibling with the same methods, :class:`selfplay.gaussian_policy.GaussianActorCritic`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

MASKED_LOGIT = -1e8  # logit given to disallowed choices: probability exactly 0 in float32


class ChoiceGrid(NamedTuple):
    """An action mask laid out on the (components, widest) grid of
    :meth:`ContextualActorCritic.score_grid`, for N rows (or broadcast over any N)."""

    keep: torch.Tensor | None
    """(N, C, 1) float: 0 for a fully masked component (scored uniform), else 1; None: 1."""
    bias: torch.Tensor
    """(N, C, W) or (C, W) float: -inf on the padding and masked choices, else 0."""
    blocked: torch.Tensor
    """(N, C, W) or (C, W) bool: the padding and the masked choices."""

    def rows(self, index: slice | torch.Tensor) -> ChoiceGrid:
        """The grid of some rows (a broadcast grid is everyone's)."""
        if self.keep is None:
            return self
        take = rows_of(index)
        return ChoiceGrid(take(self.keep), take(self.bias), take(self.blocked))


def rows_of(index: slice | torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
    """``x -> x[index]`` along the first axis: a view for a slice, ``index_select`` for an
    index tensor (3-5x faster than advanced indexing on CPU)."""
    if isinstance(index, slice):
        return lambda x: x[index]
    return lambda x: x.index_select(0, index)


def _chosen_and_entropy(logp: torch.Tensor, action: torch.Tensor, choices: ChoiceGrid
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Log-probability of ``action`` (N, A) and the entropy, summed over the components of
    grid log-probabilities (N, C, W)."""
    chosen = logp.gather(-1, action.long().unsqueeze(-1)).squeeze(-1).sum(-1)
    finite = logp.masked_fill(choices.blocked, 0.0)  # exp(0) * 0 = 0: no nan, no gradient
    return chosen, -(finite.exp() * finite).sum((-1, -2))


def merge_moments(count: Any, mean: Any, var: Any, n: int, batch_mean: Any, batch_var: Any
                  ) -> tuple[Any, Any, Any]:
    """(count, mean, variance) of running statistics after a batch of ``n`` rows with its
    own mean and (biased) variance: Chan et al.'s parallel update, as Gymnasium's
    ``RunningMeanStd``. Plain arithmetic, so floats, numpy arrays and tensors all work."""
    total = count + n
    delta = batch_mean - mean
    return (total, mean + delta * n / total,
            (var * count + batch_var * n + delta * delta * count * n / total) / total)


def tanh_mlp(sizes: Sequence[int], out_gain: float, generator: torch.Generator | None
             ) -> nn.Module:
    """Tanh MLP with orthogonal init: gain sqrt(2) on hidden layers, ``out_gain`` on the head."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layer = nn.Linear(n_in, n_out)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(layer.weight, out_gain if last else math.sqrt(2), generator=generator)
        nn.init.zeros_(layer.bias)
        layers.append(layer)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class ContextualActorCritic(nn.Module):
    """Separate actor and critic MLPs over ``concat(obs, w)``.

    Args:
        obs_size: length D of an observation row (without w).
        num_subrewards: K, the length of w.
        action_nvec: sizes of the MultiDiscrete action components.
        hidden_sizes: widths of the hidden layers (the paper uses two).
        seed: seeds the orthogonal initialisation (None: torch's global generator).
    """

    def __init__(
        self,
        obs_size: int,
        num_subrewards: int,
        action_nvec: Sequence[int],
        hidden_sizes: Sequence[int] = (64, 64),
        seed: int | None = None,
    ) -> None:
        super().__init__()
        nvec = [int(n) for n in np.asarray(action_nvec).reshape(-1)]
        if obs_size < 1 or num_subrewards < 1 or not nvec or min(nvec) < 1:
            raise ValueError(
                f"bad policy shape: obs_size={obs_size}, num_subrewards={num_subrewards}, "
                f"action_nvec={nvec}"
            )
        hidden = [int(h) for h in hidden_sizes]
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden_sizes must be positive widths, got {hidden_sizes!r}")
        self.obs_size, self.num_subrewards = int(obs_size), int(num_subrewards)
        self.action_nvec, self.hidden_sizes = tuple(nvec), tuple(hidden)
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        n_in = self.obs_size + self.num_subrewards
        self.actor = tanh_mlp([n_in, *hidden, sum(nvec)], 0.01, gen)
        self.critic = tanh_mlp([n_in, *hidden, 1], 1.0, gen)
        # score_grid()'s layout: component i's choices at row i of a (components, widest) grid,
        # read from the logits with one extra column standing for the padding.
        width, total, cols = max(nvec), sum(nvec), []
        for offset, size in zip(np.cumsum([0, *nvec[:-1]]), nvec, strict=True):
            cols += [int(offset) + j if j < size else total for j in range(width)]
        self.register_buffer("_grid", torch.tensor(cols), persistent=False)
        self.register_buffer("_padding", torch.tensor(cols).view(len(nvec), width) == total,
                             persistent=False)

    def architecture(self) -> dict[str, Any]:
        """Constructor arguments (JSON-able), used by :mod:`selfplay.checkpoint`."""
        return {
            "obs_size": self.obs_size,
            "num_subrewards": self.num_subrewards,
            "action_nvec": list(self.action_nvec),
            "hidden_sizes": list(self.hidden_sizes),
        }

    def _inputs(self, obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        if obs.shape[-1] != self.obs_size or w.shape[-1] != self.num_subrewards:
            raise ValueError(
                f"expected obs (..., {self.obs_size}) and w (..., {self.num_subrewards}), got "
                f"{tuple(obs.shape)} and {tuple(w.shape)}"
            )
        return torch.cat([obs, w.to(obs.dtype)], dim=-1)

    def actor_parameters(self) -> list[nn.Parameter]:
        """What the actor's optimiser steps."""
        return list(self.actor.parameters())

    def get_value(self, obs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """V(s, w), shape (N,)."""
        return self.critic(self._inputs(obs, w)).squeeze(-1)

    def log_probs(
        self, obs: torch.Tensor, w: torch.Tensor, mask: torch.Tensor | None = None
    ) -> list[torch.Tensor]:
        """Per-component log-probabilities, a list of (N, n_i) tensors (masked choices -> ~-1e8)."""
        logits = self.actor(self._inputs(obs, w))
        if mask is not None:
            logits = logits.masked_fill(~mask.to(torch.bool), MASKED_LOGIT)
        return [torch.log_softmax(part, dim=-1) for part in logits.split(self.action_nvec, -1)]

    def log_probs_over_w(self, obs: torch.Tensor, components: Sequence[int] | None = None
                         ) -> Callable[[torch.Tensor, Any], list[torch.Tensor]]:
        """:meth:`log_probs` (unmasked) at fixed observations, as a function of w (and of
        which rows: an index array, or None for all), of ``components`` alone in that order
        (None: all): the observations' share of the first layer is computed once and the
        head only for those components, for a likelihood of the same steps at many w
        (:mod:`irl.action_read`)."""
        if obs.shape[-1] != self.obs_size:
            raise ValueError(f"expected obs (..., {self.obs_size}), got {tuple(obs.shape)}")
        comps = list(range(len(self.action_nvec))) if components is None else list(components)
        first, hidden, head = self.actor[0], self.actor[1:-1], self.actor[-1]
        from_obs = obs @ first.weight[:, :self.obs_size].T + first.bias
        w_part = first.weight[:, self.obs_size:].T
        offsets = np.cumsum([0, *self.action_nvec])
        keep = torch.as_tensor(np.concatenate([np.arange(offsets[c], offsets[c + 1])
                                               for c in comps]))
        head_w, head_b = head.weight[keep].T, head.bias[keep]
        sizes = [self.action_nvec[c] for c in comps]

        def at(w: torch.Tensor, rows: Any = None) -> list[torch.Tensor]:
            base = from_obs if rows is None else from_obs[torch.as_tensor(rows)]
            if rows is not None:
                w = w[torch.as_tensor(rows)]
            logits = hidden(base + w.to(obs.dtype) @ w_part) @ head_w + head_b
            return [torch.log_softmax(part, dim=-1) for part in logits.split(sizes, -1)]

        return at

    def get_action_and_value(
        self,
        obs: torch.Tensor,
        w: torch.Tensor,
        action: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample (or score a given) action: returns (action (N, A) int64, log-prob (N,),
        entropy (N,), value (N,)). A fully masked component falls back to uniform.

        The draw is Gumbel-max on every component at once, on :meth:`score_grid`'s grid:
        the same distribution as the per-component :meth:`log_probs` that :meth:`act` and
        IRL's float64 rollouts draw from (those stay as they were, so their episodes stay
        bit for bit), from a different stream of random numbers."""
        x = self._inputs(obs, w)
        choices = self.choice_grid(mask)
        logp = self._grid_log_probs(x, choices)
        if action is None:
            u = torch.rand(logp.shape, generator=generator)
            action = (logp.detach() - (-u.log()).log()).argmax(-1)
        chosen, entropy = _chosen_and_entropy(logp, action, choices)
        return action.long(), chosen, entropy, self.critic(x).squeeze(-1)

    def choice_grid(self, mask: torch.Tensor | None) -> ChoiceGrid:
        """The action mask (N, sum nvec) as the grid's methods read it; None: all allowed."""
        padding = self._padding
        if mask is None:
            return ChoiceGrid(None, torch.zeros(padding.shape).masked_fill(padding, -math.inf),
                              padding)
        allowed = torch.cat([mask.to(torch.bool), mask.new_zeros(mask.shape[0], 1,
                                                                 dtype=torch.bool)], -1)
        # blocked: the masked choices and the padding (the extra column is False)
        blocked = ~allowed.index_select(1, self._grid).view(-1, *padding.shape)
        fully = blocked.all(-1, keepdim=True)
        blocked = torch.where(fully, padding, blocked)
        return ChoiceGrid((~fully).float(), torch.zeros(blocked.shape).masked_fill(
            blocked, -math.inf), blocked)

    def score_grid(
        self, obs: torch.Tensor, w: torch.Tensor, action: torch.Tensor, choices: ChoiceGrid
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The learner's forward: (log-prob (N,), entropy (N,), value (N,)) of given actions,
        ``get_action_and_value(obs, w, action, mask)[1:]`` with the mask laid out beforehand
        by :meth:`choice_grid` (a learner scores one batch many times)."""
        x = self._inputs(obs, w)
        chosen, entropy = _chosen_and_entropy(self._grid_log_probs(x, choices), action, choices)
        return chosen, entropy, self.critic(x).squeeze(-1)

    def grid_log_probs(self, obs: torch.Tensor, w: torch.Tensor,
                       mask: torch.Tensor | None = None) -> torch.Tensor:
        """pi's log-probabilities on the (N, components, widest) grid: choice j of
        component c at ``[:, c, j]``, -inf on the padding and the masked choices."""
        return self._grid_log_probs(self._inputs(obs, w), self.choice_grid(mask))

    def _grid_log_probs(self, x: torch.Tensor, choices: ChoiceGrid) -> torch.Tensor:
        """(N, components, widest) log-probabilities, -inf off the choices. All components go
        through one log-softmax: the actor's head writes the grid directly (its weight rows
        gathered, zero rows for the padding), and the padding and masked choices get -inf
        (-1e8 would send every exp() down libm's slow underflow path, which costs more than
        the softmax itself). A fully masked component is uniform, as in :meth:`log_probs`."""
        *body, head = self.actor
        h = x
        for layer in body:
            h = layer(h)
        weight = torch.cat([head.weight, head.weight.new_zeros(1, head.weight.shape[1])])
        bias = torch.cat([head.bias, head.bias.new_zeros(1)])
        grid = nn.functional.linear(h, weight.index_select(0, self._grid),
                                    bias.index_select(0, self._grid))
        grid = grid.view(-1, *self._padding.shape)
        if choices.keep is not None:
            grid = grid * choices.keep
        return torch.log_softmax(grid + choices.bias, dim=-1)

    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray,
        w: np.ndarray,
        mask: np.ndarray | None = None,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """numpy-facing policy: obs (N, D), w (N, K) or (K,), mask (N, sum nvec) -> (N, A) int64.

        ``deterministic`` takes the most likely choice of every component.
        """
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        if obs_t.ndim == 1:
            obs_t = obs_t[None]
        w_t = torch.as_tensor(np.asarray(w, dtype=np.float32))
        w_t = w_t.expand(obs_t.shape[0], -1) if w_t.ndim == 1 else w_t
        mask_t = None if mask is None else torch.as_tensor(np.asarray(mask, dtype=bool))
        logps = self.log_probs(obs_t, w_t, mask_t)
        if deterministic:
            out = torch.stack([lp.argmax(-1) for lp in logps], dim=-1)
        else:
            out = torch.cat(
                [torch.multinomial(lp.exp(), 1, generator=generator) for lp in logps], dim=-1
            )
        return out.numpy().astype(np.int64)
