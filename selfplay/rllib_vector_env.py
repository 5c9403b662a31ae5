"""The arena as one Gymnasium vector env of all its units, for RLlib's single-agent runner.

Shared-mode self-play trains one network on every unit, so each unit of every arena can be
one row of a ``gymnasium.vector.VectorEnv``: :class:`ContextualArenaVector` puts the six
units of ``num_arenas`` arenas of :class:`arena.VectorArena` side by side (``num_envs`` =
6 x arenas). RLlib's ``SingleAgentEnvRunner`` then runs its connectors and the module's
forward once per step over every row (``gym_env_vectorize_mode="vector_entry_point"``), where
the PettingZoo route (:mod:`selfplay.rllib_env`) passes one arena's agents through its
multi-agent connectors at a time. The rows carry what :class:`selfplay.rllib_env.
ContextualArenaEnv` gives each agent, flat: concat(obs, w, action mask), the reward
``w . phi``, a w drawn per unit and episode.

What differs from the PettingZoo route, both forced by a vector env's fixed rows:

* a unit that dies stays a row until its arena's episode ends: its action mask allows one
  choice per component (so its log-probability is 0 and the actor learns nothing from it)
  and its reward is 0; the critic sees those steps. Our trainer counts them as steps too
  (``global_step``) but leaves them out of the loss;
* the episode ends for every row at the arena's time limit (the arena's only end): rows of
  units alive then are truncated (RLlib bootstraps from their value), the dead terminated.

RLlib's vectors reset on the step after an episode ends (Gymnasium's ``NEXT_STEP`` mode):
the arena runs with ``autoreset=False``, shows the last step, and starts the next episodes
at the following ``step`` call, whose actions it ignores. All arenas start and end together,
so that call steps no arena at all.
"""

from __future__ import annotations

import itertools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from arena.actions import ACTION_NVEC
from arena.config import ArenaConfig
from arena.core import VectorArena
from arena.layout import U
from selfplay.context import ContextSampler, context_sampler
from selfplay.ray_import import require_ray
from selfplay.rllib_env import agent_observation_space

VECTOR_ENV_NAME = "crlirl_contextual_arena_vector"
"""The name :func:`register_vector` gives the env in Ray's registry."""


def row_spaces(k: int) -> tuple[spaces.Box, spaces.MultiDiscrete]:
    """One row's observation, concat(obs, w, action mask) (64 + K + 27 floats, the mask 1
    where allowed), and action space. The PettingZoo route's agents see the same numbers as
    a Dict (:func:`selfplay.rllib_env.agent_observation_space`); one flat array per step is
    what RLlib's runner splits into rows cheaply."""
    agent = agent_observation_space(k)
    parts = (agent["observations"], agent["action_mask"])
    low, high = (np.concatenate([getattr(p, end) for p in parts]) for end in ("low", "high"))
    return spaces.Box(low, high, dtype=np.float32), spaces.MultiDiscrete(ACTION_NVEC)


class ContextualArenaVector(gym.vector.VectorEnv):
    """Every unit of ``num_arenas`` arenas as one row of a vector env (module docstring).

    Args:
        num_arenas: arenas stepped side by side (``num_envs`` = 6 x this).
        config: the arena; its ``subrewards`` are the phi that w weighs.
        context: how each unit draws w every episode (:func:`selfplay.context.
            context_sampler`: one_hot, dirichlet, mix, grid).
        seed: seeds the arenas and the contexts when ``reset`` is given no seed.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_arenas: int, config: ArenaConfig, context: str = "one_hot",
                 seed: int | np.random.SeedSequence | None = None) -> None:
        if config.action_mode != "discrete":
            raise ValueError("ContextualArenaVector: the contextual policy acts in "
                             "action_mode='discrete' only")
        self.core = VectorArena(num_arenas, config, autoreset=False)
        self.config, self.context = config, context
        self.k = len(config.subrewards)
        self.num_envs = self.core.num_agents
        self.single_observation_space, self.single_action_space = row_spaces(self.k)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seed = seed
        self.sampler: ContextSampler | None = None
        self._obs = np.zeros((self.num_envs, self.core.observation_size), np.float32)
        self._mask = np.ones((self.num_envs, int(ACTION_NVEC.sum())), bool)
        self._pending = False  # the last step ended the episodes: the next step starts them

    def _start(self) -> None:
        """New contexts for every row, then the arenas' first observations."""
        self.core.set_weights(self.sampler.sample(self.num_envs))
        self._obs = self.core.observe()
        self._mask = self.core.action_mask()
        self._pending = False

    def _view(self) -> np.ndarray:
        return np.concatenate([self._obs, self.core.weights.astype(np.float32),
                               self._mask.astype(np.float32)], axis=1)

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        """Reset every arena. A seed (RLlib passes its config's seed plus the runner's
        index) seeds the arenas and the contexts apart, reproducibly."""
        root = self._seed if seed is None else seed
        if seed is not None or self.sampler is None:
            arenas, contexts = np.random.SeedSequence(root).spawn(2) if root is not None \
                else (None, None)
            self.core.reset(arenas)
            self.sampler = context_sampler(self.context, self.k,
                                           seed=np.random.default_rng(contexts))
        else:
            self.core.reset_arenas(np.arange(self.core.num_arenas))
        self._start()
        return self._view(), {}

    def step(self, actions: np.ndarray) -> tuple[Any, ...]:
        n = self.num_envs
        zeros = np.zeros(n, bool)
        if self._pending:  # NEXT_STEP: this call only starts the next episodes
            self.core.reset_arenas(np.arange(self.core.num_arenas))
            self._start()
            return self._view(), np.zeros(n, np.float32), zeros, zeros.copy(), {}
        batch = self.core.step(np.asarray(actions, np.int64).reshape(n, -1))
        self._obs, self._mask = batch.obs, batch.action_mask  # no reset: obs is the last
        ended = self.core.ended
        if ended.any() and not ended.all():  # the arenas start together and end at max_steps
            raise RuntimeError("ContextualArenaVector: arenas ended apart; they share one clock")
        if not ended.any():
            return self._view(), batch.rewards, zeros, zeros.copy(), {}
        self._pending = True
        alive = self.core.alive
        return self._view(), batch.rewards, ~alive, alive, {}


_BUILT = itertools.count()


def make_vector_env(env_config: dict[str, Any]) -> ContextualArenaVector:
    """RLlib's vector entry point: ``env_config`` holds ``arena_config``, ``context``,
    ``seed`` and (added by RLlib) ``num_envs``, which must be a multiple of the arena's six
    units."""
    num_envs = int(env_config.get("num_envs", U))
    if num_envs % U:
        raise ValueError(f"num_envs: expected a multiple of the arena's {U} units, got "
                         f"{num_envs}")
    config = ArenaConfig.from_dict(env_config["arena_config"])
    # RLlib reseeds with seed + worker index at the first reset; until then each env built
    # in this process has its own stream.
    seed = np.random.SeedSequence(int(env_config.get("seed", 0)), spawn_key=(next(_BUILT),))
    return ContextualArenaVector(num_envs // U, config, env_config.get("context", "one_hot"),
                                 seed)


def register_vector() -> str:
    """Register :func:`make_vector_env` with Ray under :data:`VECTOR_ENV_NAME`."""
    registry = require_ray("RLlib training", "ray.tune.registry")
    registry.register_env(VECTOR_ENV_NAME, make_vector_env)
    return VECTOR_ENV_NAME
