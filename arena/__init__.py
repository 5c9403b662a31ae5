"""A pymunk Derk-style 3v3 battle arena (PettingZoo, Gymnasium and batched numpy views) and
the m-D navigation task of Tanskanen et al.

The batched core :class:`VectorArena` is the engine; ``parallel_env``, ``env`` and
:class:`SingleAgentArena` are thin adapters over it. Every default is the default game
(:data:`DEFAULT`, the shipped policy's sub-rewards ``damage_to_units, hp_healed``); the
paper's literal ``dmg, heal`` is :data:`PAPER`, and ``parallel_env(policy=p)`` plays the
arena a trained policy's checkpoint names.
"""

from arena.actions import ACTION_COMPONENTS, ACTION_NVEC
from arena.config import ALL_SUBREWARDS, DEFAULT, ITEMS, PAPER, PRESETS, ArenaConfig, ItemSpec
from arena.lazy import lazy_exports
from arena.observe import OBSERVATION_NAMES
from arena.protocol import BatchedEnv, StepBatch

# The engine and its views import pymunk and the env APIs: resolved on first use, so that
# what only needs the configuration or a file helper (e.g. irl.amortised) does not pay.
_LAZY = {
    "VectorArena": "arena.core",
    "AGENT_NAMES": "arena.pettingzoo_env",
    "ArenaParallelEnv": "arena.pettingzoo_env",
    "env": "arena.pettingzoo_env",
    "parallel_env": "arena.pettingzoo_env",
    "SingleAgentArena": "arena.single_agent",
}
__getattr__ = lazy_exports(__name__, _LAZY)


def _register() -> None:
    import pettingzoo

    pettingzoo.register("parallel", "DerkArena-v0", "arena.pettingzoo_env:parallel_env",
                        max_cycles=150)
    pettingzoo.register("aec", "DerkArena-v0", "arena.pettingzoo_env:env", max_cycles=150)


_register()

__all__ = [  # noqa: F822 (the lazy names resolve through __getattr__)
    "ACTION_COMPONENTS", "ACTION_NVEC", "AGENT_NAMES", "ALL_SUBREWARDS", "DEFAULT", "ITEMS",
    "OBSERVATION_NAMES", "PAPER", "PRESETS", "ArenaConfig", "ArenaParallelEnv", "BatchedEnv",
    "ItemSpec", "SingleAgentArena", "StepBatch", "VectorArena", "env", "parallel_env",
]
