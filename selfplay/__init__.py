"""Everything that makes a contextual policy: bots, the policy network, contexts, contextual
PPO, checkpoints, the self-play schedule and training.

Light imports only: torch-heavy submodules are resolved on first use.
"""

from __future__ import annotations

from arena.lazy import lazy_exports

_EXPORTS = {
    "BOTS": "selfplay.bots",
    "FrozenPolicy": "selfplay.bots",
    "HeuristicBot": "selfplay.bots",
    "RandomBot": "selfplay.bots",
    "ContextSampler": "selfplay.context",
    "EpisodeRecord": "selfplay.context",
    "archetype_returns": "selfplay.context",
    "ContextualActorCritic": "selfplay.policy",
    "MASKED_LOGIT": "selfplay.policy",
    "PPOConfig": "selfplay.ppo",
    "PPOTrainer": "selfplay.ppo",
    "save_policy": "selfplay.checkpoint",
    "load_policy": "selfplay.checkpoint",
    "ContextualPolicy": "selfplay.checkpoint",
    "save_trainer_state": "selfplay.checkpoint",
    "load_trainer_state": "selfplay.checkpoint",
    "TrainConfig": "selfplay.training",
    "load_arena_policy": "selfplay.training",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_exports(__name__, _EXPORTS)
