"""Bring your own contextual policy: morl-baselines' Envelope Q-learning as one of ours.

A preference-conditioned agent is a contextual policy already: Envelope Q-learning (Yang et
al. 2019, ``morl_baselines.multi_policy.envelope``) learns Q(s, w) in R^{A x K} and acts by
``argmax_a w . Q(s, w)[a]``. :class:`EnvelopePolicy` holds its Q-network and speaks the
toolkit's policy protocol, ``(obs, w, mask) -> actions``, so response models, amortised and
gradient IRL and the diagnostic run on it unchanged (its state dict names it, as
:func:`irl.response.policy_sha256` needs)::

    from morl_baselines.multi_policy.envelope.envelope import Envelope
    from selfplay.morl_baselines import EnvelopePolicy

    agent = Envelope(mo_gymnasium.make("deep-sea-treasure-v0"), log=False)
    agent.train(total_timesteps=..., eval_env=..., ref_point=...)
    policy = EnvelopePolicy.from_agent(agent)        # or EnvelopePolicy.load(file, ...)
    env = lambda n: MOGymnasiumBatch("deep-sea-treasure-v0", n, scale_observations=False)

Envelope sees the env's raw observations, so the batched env must not rescale them
(``scale_observations=False``). Its play is greedy, as its own ``eval``; the response
model's spread then comes from the env's randomness alone. Any other policy joins the same
way: a ``torch.nn.Module`` whose ``forward(obs (n, D) float32, w (n, K), mask (n, M) bool
or None)`` returns actions (n, A) (int64 components, or floats in an ``action_box``); a
stochastic one should draw from its own seeded generator.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = ["EnvelopePolicy"]


def _qnet_class() -> Any:
    try:
        from morl_baselines.multi_policy.envelope.envelope import QNet
    except ImportError as e:
        raise ImportError("selfplay.morl_baselines needs morl-baselines: pip install "
                          "'crlirl[morl]'") from e
    return QNet


class EnvelopePolicy(nn.Module):
    """An Envelope Q-network (``QNet``) as a greedy contextual policy over one Discrete
    action: ``argmax_a w . Q(obs, w)[a]``, masked choices excluded."""

    def __init__(self, q_net: nn.Module) -> None:
        super().__init__()
        self.q_net = q_net.eval()
        self.action_nvec = (int(q_net.action_dim),)
        self.num_subrewards = int(q_net.rew_dim)

    @classmethod
    def from_agent(cls, agent: Any) -> EnvelopePolicy:
        """The policy of a trained ``Envelope`` agent (a copy of its Q-network on CPU)."""
        import copy

        return cls(copy.deepcopy(agent.q_net).to("cpu"))

    @classmethod
    def load(cls, path: str | os.PathLike, obs_size: int, action_dim: int, rew_dim: int,
             net_arch: Sequence[int] = (256, 256, 256, 256)) -> EnvelopePolicy:
        """The Q-network of a file ``Envelope.save`` wrote (with ``save_replay_buffer=False``),
        read with ``torch.load(weights_only=True)``: the architecture is the agent's
        constructor arguments (the env's observation size, actions and objectives)."""
        try:
            saved = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # a replay buffer or any pickled object: refused unread
            raise ValueError(f"{path}: not a weights-only Envelope file ({type(exc).__name__}); "
                             "save it with Envelope.save(save_replay_buffer=False)") from exc
        if not isinstance(saved, dict) or "q_net_state_dict" not in saved:
            raise ValueError(f"{path}: expected Envelope.save's dict with q_net_state_dict")
        q_net = _qnet_class()((int(obs_size),), int(action_dim), int(rew_dim), list(net_arch))
        try:
            q_net.load_state_dict(saved["q_net_state_dict"])
        except RuntimeError as exc:
            raise ValueError(f"{path}: the Q-network does not fit obs_size={obs_size}, "
                             f"action_dim={action_dim}, rew_dim={rew_dim}, net_arch="
                             f"{list(net_arch)}: {exc}") from exc
        return cls(q_net)

    @torch.no_grad()
    def forward(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None
                ) -> np.ndarray:
        obs_t = torch.as_tensor(np.asarray(obs, np.float32))
        w_t = torch.as_tensor(np.asarray(w, np.float32)).expand(obs_t.shape[0], -1)
        q = self.q_net(obs_t, w_t)  # (n, A, K)
        score = torch.einsum("br,bar->ba", w_t, q)
        if mask is not None:
            score = score.masked_fill(~torch.as_tensor(np.asarray(mask, bool)), -torch.inf)
        return score.argmax(dim=1, keepdim=True).numpy().astype(np.int64)
