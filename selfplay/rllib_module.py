"""Our contextual actor-critic as an RLlib RLModule (new API stack).

:class:`ContextualRLModule` holds one :class:`selfplay.policy.ContextualActorCritic` under
``self.net`` and nothing else, so what RLlib trains is our network, with our masks and our
initialisation: the actor's per-component log-probabilities (masked choices at
``MASKED_LOGIT``, a fully masked component uniform) are the action-distribution inputs of an
RLlib ``TorchMultiCategorical`` over the MultiDiscrete heads, and the critic is RLlib's
value function (``ValueFunctionAPI``, which PPO's GAE and value loss call). The export to
our checkpoint format is then its state dict with the ``net.`` prefix taken off
(:func:`policy_from_rllib_state`).

The observations are :class:`selfplay.rllib_env.ContextualArenaEnv`'s Dict:
``"observations"`` = concat(obs, w) (D + K), ``"action_mask"`` (sum(nvec), 1 = allowed).
The module config (``RLModuleSpec(model_config=...)``) is :func:`module_config`'s dict.

This module imports Ray at the top: import it only where RLlib is used.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from selfplay.policy import ContextualActorCritic
from selfplay.ray_import import require_ray

require_ray("the RLlib module", "ray.rllib")

from ray.rllib.core.columns import Columns  # noqa: E402
from ray.rllib.core.distribution.torch.torch_distribution import (  # noqa: E402
    TorchMultiCategorical,
)
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI  # noqa: E402
from ray.rllib.core.rl_module.torch.torch_rl_module import TorchRLModule  # noqa: E402

PREFIX = "net."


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
        size = int(self.observation_space["observations"].shape[0])
        nvec = [int(n) for n in self.action_space.nvec]
        self.obs_size = size - k
        # Seeded like our trainer's network, so the same seed starts from the same weights
        # on the learner and on every env runner (which RLlib then overwrites anyway).
        self.net = ContextualActorCritic(self.obs_size, k, nvec,
                                         hidden_sizes=tuple(cfg.get("hidden_sizes", (64, 64))),
                                         seed=cfg.get("seed"))
        self.action_dist_cls = TorchMultiCategorical.get_partial_dist_cls(input_lens=nvec)

    def _split(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, ...]:
        obs = batch[Columns.OBS]
        x = obs["observations"].float()
        return x[..., :self.obs_size], x[..., self.obs_size:], obs["action_mask"] > 0.5

    def _forward(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        # Log-softmax outputs are valid logits: TorchCategorical normalises them again to
        # the same distribution, and masked choices keep probability exactly 0.
        s, w, mask = self._split(batch)
        return {Columns.ACTION_DIST_INPUTS: torch.cat(self.net.log_probs(s, w, mask), dim=-1)}

    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        s, w, _ = self._split(batch)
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
