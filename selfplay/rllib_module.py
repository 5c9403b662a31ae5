"""Our contextual actor-critic as an RLlib RLModule (new API stack).

:class:`ContextualRLModule` holds one :class:`selfplay.policy.ContextualActorCritic` under
``self.net`` and nothing else, so what RLlib trains is our network, with our masks and our
initialisation: the actor's log-probabilities on the (components, widest) grid of our
trainer's learner (:meth:`ContextualActorCritic.grid_log_probs`: -inf off the choices, a
fully masked component uniform) are the inputs of :class:`GridMultiCategorical`, which scores
and samples every component at once (one gather, one entropy, one Gumbel-max draw, where
RLlib's ``TorchMultiCategorical`` builds a validated ``torch.distributions.Categorical`` per
component and normalises each again), and the critic is RLlib's value function
(``ValueFunctionAPI``, which PPO's GAE and value loss call). The export to our checkpoint
format is then its state dict with the ``net.`` prefix taken off
(:func:`policy_from_rllib_state`).

The observations are :class:`selfplay.rllib_env.ContextualArenaEnv`'s Dict:
``"observations"`` = concat(obs, w) (D + K), ``"action_mask"`` (sum(nvec), 1 = allowed), or
the same numbers as one flat row, concat(obs, w, mask) (:mod:`selfplay.rllib_vector_env`).
The module config (``RLModuleSpec(model_config=...)``) is :func:`module_config`'s dict.

This module imports Ray at the top: import it only where RLlib is used.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from selfplay.policy import ContextualActorCritic
from selfplay.ray_import import require_ray

require_ray("the RLlib module", "ray.rllib")

from ray.rllib.core.columns import Columns  # noqa: E402
from ray.rllib.core.distribution.distribution import Distribution  # noqa: E402
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI  # noqa: E402
from ray.rllib.core.rl_module.torch.torch_rl_module import TorchRLModule  # noqa: E402

PREFIX = "net."


class GridMultiCategorical(Distribution):
    """Independent categoricals over a MultiDiscrete action's components from one
    (N, C * W) tensor of log-probabilities on the (components, widest) grid, -inf off the
    choices (:meth:`ContextualActorCritic.grid_log_probs`, flattened). ``grid=(C, W)`` comes
    from :meth:`get_partial_dist_cls`."""

    def __init__(self, logits: torch.Tensor, grid: tuple[int, int]) -> None:
        super().__init__()
        self.grid = tuple(grid)
        self.logp_grid = logits.reshape(*logits.shape[:-1], *self.grid)

    @classmethod
    def from_logits(cls, logits: torch.Tensor, **kwargs: Any) -> GridMultiCategorical:
        return cls(logits, **kwargs)

    @staticmethod
    def required_input_dim(space: gym.Space, grid: tuple[int, int] = (0, 0), **kwargs: Any
                           ) -> int:
        return int(grid[0] * grid[1])

    def _finite(self) -> torch.Tensor:
        # exp(0) * 0 = 0 off the choices: no nan, no gradient (as our learner's entropy)
        return self.logp_grid.masked_fill(torch.isneginf(self.logp_grid), 0.0)

    def logp(self, value: torch.Tensor, **kwargs: Any) -> torch.Tensor:
        picked = self.logp_grid.gather(-1, value.long().unsqueeze(-1)).squeeze(-1)
        return picked.sum(-1)

    def entropy(self, **kwargs: Any) -> torch.Tensor:
        f = self._finite()
        return -(f.exp() * f).sum((-1, -2))

    def kl(self, other: GridMultiCategorical, **kwargs: Any) -> torch.Tensor:
        f = self._finite()
        g = other.logp_grid.masked_fill(torch.isneginf(self.logp_grid), 0.0)
        return (f.exp() * (f - g)).sum((-1, -2))

    def sample(self, *, sample_shape: tuple[int, ...] = (), **kwargs: Any) -> torch.Tensor:
        u = torch.rand((*sample_shape, *self.logp_grid.shape))  # Gumbel-max, every component
        return (self.logp_grid - (-u.log()).log()).argmax(-1)

    def rsample(self, *args: Any, **kwargs: Any) -> torch.Tensor:
        raise NotImplementedError("a categorical action has no reparameterised sample")

    def to_deterministic(self) -> _GridArgmax:
        return _GridArgmax(self.logp_grid)


class _GridArgmax(Distribution):
    """The most likely choice of every component (``forward_inference``'s actions)."""

    def __init__(self, logp_grid: torch.Tensor) -> None:
        super().__init__()
        self.logp_grid = logp_grid

    def sample(self, **kwargs: Any) -> torch.Tensor:
        return self.logp_grid.argmax(-1)

    def logp(self, value: torch.Tensor, **kwargs: Any) -> torch.Tensor:
        raise NotImplementedError("a deterministic action has no log-probability")

    rsample = logp
    kl = logp
    entropy = logp

    @staticmethod
    def required_input_dim(space: gym.Space, **kwargs: Any) -> int:
        raise NotImplementedError

    @classmethod
    def from_logits(cls, logits: torch.Tensor, **kwargs: Any) -> _GridArgmax:
        raise NotImplementedError


def module_config(num_subrewards: int, hidden_sizes: Sequence[int], seed: int | None) -> dict:
    """The ``model_config`` of :class:`ContextualRLModule` (JSON-able)."""
    return {"num_subrewards": int(num_subrewards),
            "hidden_sizes": [int(h) for h in hidden_sizes],
            "seed": None if seed is None else int(seed)}


class ContextualRLModule(TorchRLModule, ValueFunctionAPI):
    """pi(a | s, w) and V(s, w) of one shared ContextualActorCritic (see the module doc)."""

    def setup(self) -> None:
        cfg = self.model_config or {}
        k = int(cfg["num_subrewards"])
        nvec = [int(n) for n in self.action_space.nvec]
        self.nvec = nvec
        space = self.observation_space
        if isinstance(space, gym.spaces.Dict):
            size = int(space["observations"].shape[0])
        else:  # flat rows: concat(obs, w, mask)
            size = int(space.shape[0]) - sum(nvec)
        self.obs_size, self.k = size - k, k
        # Seeded like our trainer's network, so the same seed starts from the same weights
        # on the learner and on every env runner (which RLlib then overwrites anyway).
        self.net = ContextualActorCritic(self.obs_size, k, nvec,
                                         hidden_sizes=tuple(cfg.get("hidden_sizes", (64, 64))),
                                         seed=cfg.get("seed"))
        grid = (len(nvec), max(nvec))
        self.action_dist_cls = GridMultiCategorical.get_partial_dist_cls(grid=grid)

    def split_batch(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, ...]:
        """(obs, w, mask as bool) of a batch's observations, a Dict or flat rows."""
        obs = batch[Columns.OBS]
        if isinstance(obs, Mapping):
            x, mask = obs["observations"].float(), obs["action_mask"]
        else:  # the vector route's flat rows: concat(obs, w, mask)
            x, mask = obs[..., :self.obs_size + self.k].float(), obs[..., self.obs_size + self.k:]
        return x[..., :self.obs_size], x[..., self.obs_size:], mask > 0.5

    def _forward(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        s, w, mask = self.split_batch(batch)
        return {Columns.ACTION_DIST_INPUTS: self.net.grid_log_probs(s, w, mask).flatten(-2)}

    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        s, w, _ = self.split_batch(batch)
        return self.net.get_value(s, w)


def policy_from_rllib_state(state: Mapping[str, Any], num_subrewards: int, obs_size: int,
                            action_nvec: Sequence[int], hidden_sizes: Sequence[int]
                            ) -> ContextualActorCritic:
    """Our network from the RLlib module's state dict (numpy arrays or tensors, keys
    ``net.*``), loaded strictly: a key or shape that differs raises."""
    policy = ContextualActorCritic(obs_size, num_subrewards, action_nvec,
                                   hidden_sizes=tuple(hidden_sizes))
    weights = {k[len(PREFIX):]: torch.as_tensor(np.asarray(v)) for k, v in state.items()
               if k.startswith(PREFIX)}
    policy.load_state_dict(weights, strict=True)
    return policy.eval()
