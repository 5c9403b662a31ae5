"""A contextual policy played less rationally: a uniformly random valid action at a rate.

Real players are noisier than a trained policy. :class:`RandomActing` plays the policy but
replaces each step's action, with probability ``epsilon``, by a uniformly random valid
action (every component drawn uniformly among the choices the action mask allows; for
continuous actions a uniform point of the action box). It is
how :mod:`irl.response` simulates a rationality level ``epsilon`` of the policy, and how a
population of such players is simulated to check it. Its state dict is the policy's plus
``epsilon``; :func:`irl.response.model.policy_sha256` hashes ``base`` alone, so response models of
one policy at several rationality levels share its hash.

In a rollout (:mod:`irl.rollouts`: response models, simulated populations, IRL's
simulations) it is keyed per episode like the policy itself: which steps act at random, and
how, is hashed from each row's own key (:class:`irl.rollouts.SlotSeededActor`), so the
numbers do not depend on how the episodes are batched or sharded. Called on its own, as a
plain policy, its draws come from two generators seeded once, so they depend on the
batching; their distribution does not. (Rate models made before the keyed draws, such as
the ``random*`` models shipped beside v2, drew that way inside rollouts too: the same
distribution, other numbers.)
"""

from __future__ import annotations

import numpy as np
import torch

from arena.protocol import ActionBox, action_box
from irl.seeds import SeedTag
from selfplay.checkpoint import ContextualPolicy
from selfplay.policy import ContextualActorCritic


class RandomActing(torch.nn.Module):
    """``policy`` with a uniformly random valid action at rate ``epsilon`` per step."""

    def __init__(self, policy: ContextualPolicy | ContextualActorCritic, epsilon: float,
                 seed: int = 0) -> None:  # fmt: skip
        super().__init__()
        if not 0.0 <= float(epsilon) <= 1.0:
            raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
        self.base = policy.module if isinstance(policy, ContextualPolicy) else policy
        self.register_buffer("epsilon", torch.tensor(float(epsilon), dtype=torch.float64))
        # A run-level stream, (tag,), with a tag irl.seeds.SeedTag leaves free.
        seq = np.random.SeedSequence(int(seed), spawn_key=(SeedTag.RANDOM_ACTIONS,))
        self.rng = np.random.default_rng(seq)
        self.generator = torch.Generator().manual_seed(int(seq.generate_state(1)[0]))

    @property
    def action_box(self) -> ActionBox | None:
        """The base policy's action box (None: categorical components)."""
        return action_box(self.base)

    def forward(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        actions = self.base.act(obs, w, mask, generator=self.generator)
        n = len(actions)
        swap = self.rng.random(n) < float(self.epsilon)
        if not swap.any():
            return actions
        box = self.action_box
        if box is not None:  # uniform in the box
            actions[swap] = box.low + self.rng.random((int(swap.sum()), box.dim)) * (
                box.high - box.low)
            return actions
        sizes = list(self.base.action_nvec)
        allowed = np.ones((n, sum(sizes)), bool) if mask is None else np.asarray(mask, bool)
        start = 0
        for c, size in enumerate(sizes):
            # Uniform among the allowed choices: the largest of uniform keys on them.
            keys = self.rng.random((int(swap.sum()), size)) * allowed[swap, start:start + size]
            actions[swap, c] = keys.argmax(axis=1)
            start += size
        return actions
