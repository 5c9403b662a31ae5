"""The arena as RLlib trains on it: contexts drawn per episode, w in the observation.

:class:`ContextualArenaEnv` is a PettingZoo ``ParallelEnv`` over the arena's own
:class:`arena.pettingzoo_env.ArenaParallelEnv` that does for RLlib what
:class:`selfplay.ppo.PPOTrainer` does for our trainer:

* every episode each of the six units draws its context w from a
  :class:`selfplay.context.ContextSampler` (the same samplers ``--context`` names);
* the observation is a Dict, ``{"observations": concat(obs, w), "action_mask": flat mask}``,
  RLlib's convention for action masking (its ``action_masking_rlm`` example): the 64 + K
  inputs are the paper's, the mask is the arena's per-component masks joined (sum(nvec)
  entries, 1 = allowed) so the module can apply it to every head;
* the reward is the scalarisation ``w . phi`` of the sub-reward vector the arena puts in
  ``infos[agent]["subrewards"]``.

:func:`make_rllib_env` wraps it in RLlib's ``ParallelPettingZooEnv`` (the function
registered with ``ray.tune.registry.register_env``). Nothing here imports Ray at module
level: the wrapper itself is plain PettingZoo and is tested without the extra.
"""

from __future__ import annotations

import functools
import itertools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from arena.actions import ACTION_NVEC
from arena.config import ArenaConfig
from arena.observe import OBS_HIGH, OBS_LOW, OBSERVATION_NAMES
from arena.pettingzoo_env import AGENT_NAMES, ArenaParallelEnv
from selfplay.context import ContextSampler, context_sampler
from selfplay.ray_import import require_ray

ENV_NAME = "crlirl_contextual_arena"
"""The name :func:`register` gives the env in Ray's registry."""


def agent_observation_space(k: int) -> spaces.Dict:
    """What every agent sees: ``"observations"`` = concat(obs, w) (64 + K) and its flat
    ``"action_mask"`` (27, 1 = allowed)."""
    low = np.concatenate([OBS_LOW, np.zeros(k, np.float32)])
    high = np.concatenate([OBS_HIGH, np.ones(k, np.float32)])
    return spaces.Dict({
        "observations": spaces.Box(low, high, dtype=np.float32),
        "action_mask": spaces.Box(0.0, 1.0, (int(ACTION_NVEC.sum()),), dtype=np.float32),
    })


class ContextualArenaEnv(ParallelEnv):
    """The battle arena with a fresh context w per unit and episode (see the module doc).

    Args:
        config: the arena (``ArenaConfig``); its ``subrewards`` are the phi that w weighs.
        sampler: draws the (6, K) contexts of each episode; default one-hot w (the paper's
            Dirichlet alpha -> 0) seeded by ``seed``.
        seed: seed of the default sampler (ignored when ``sampler`` is given).
    """

    metadata = {"name": "crlirl_contextual_arena_v0", "render_modes": [],
                "is_parallelizable": True}

    def __init__(self, config: ArenaConfig, sampler: ContextSampler | None = None,
                 seed: int | np.random.SeedSequence | None = None) -> None:
        if config.action_mode != "discrete":
            raise ValueError("ContextualArenaEnv: the contextual policy acts in "
                             "action_mode='discrete' only")
        self.arena = ArenaParallelEnv(config, include_weights=False)
        self.config = config
        self.k = len(config.subrewards)
        if sampler is None:
            rng = np.random.default_rng(seed)
            sampler = ContextSampler(self.k, alpha=0.0, seed=rng)
        if sampler.num_subrewards != self.k:
            raise ValueError(f"sampler draws K={sampler.num_subrewards} weights, the arena has "
                             f"{self.k} sub-rewards {list(config.subrewards)}")
        self.sampler = sampler
        self.possible_agents = list(AGENT_NAMES)
        self.agents: list[str] = []
        self.render_mode = None
        self.weights = np.zeros((len(AGENT_NAMES), self.k))

    @functools.cache  # noqa: B019 - PettingZoo wants the same object back
    def observation_space(self, agent: str) -> spaces.Dict:
        return agent_observation_space(self.k)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.MultiDiscrete:
        return self.arena.action_space(agent)

    @property
    def observation_names(self) -> tuple[str, ...]:
        """Names of the ``"observations"`` entries: the 64 features, then ``w_<name>``."""
        return OBSERVATION_NAMES + tuple(f"w_{n}" for n in self.config.subrewards)

    def _view(self, obs: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, dict]:
        out = {}
        for a, raw in obs.items():
            i = AGENT_NAMES.index(a)
            mask = np.concatenate([np.asarray(m, np.float32) for m in infos[a]["action_mask"]])
            out[a] = {"observations": np.concatenate(
                          [raw, self.weights[i].astype(np.float32)]).astype(np.float32),
                      "action_mask": mask}  # fmt: skip
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        # One draw per unit per episode, as our trainer's shared mode does; the arena gets
        # the same w so its own infos["weights"] agree with what the policy sees.
        self.weights = self.sampler.sample(len(AGENT_NAMES))
        weights = {a: self.weights[i] for i, a in enumerate(AGENT_NAMES)}
        obs, infos = self.arena.reset(seed=seed, options={"weights": weights})
        self.agents = list(self.arena.agents)
        return self._view(obs, infos), infos

    def step(self, actions: dict[str, Any]):
        obs, _, terms, truncs, infos = self.arena.step(
            {a: np.asarray(act, np.int64) for a, act in actions.items()})
        rewards = {a: float(self.weights[AGENT_NAMES.index(a)] @ infos[a]["subrewards"])
                   for a in obs}
        self.agents = list(self.arena.agents)
        if not self.agents and not all(terms.values()):
            # The time limit ended the episode while some unit died in that same last step.
            # Report that unit truncated too (PettingZoo allows both), so the episode ends
            # for RLlib: ParallelPettingZooEnv sets "__all__" only when every acting agent
            # is terminated, or every one truncated, and would otherwise step an empty env.
            truncs = dict.fromkeys(truncs, True)
        return self._view(obs, infos), rewards, terms, truncs, infos

    def render(self) -> None:
        return None

    def close(self) -> None:
        self.arena.close()


def env_seed(seed: int, worker_index: int, vector_index: int = 0) -> np.random.SeedSequence:
    """The seed of one env runner's env: contexts differ across workers, reproducibly."""
    return np.random.SeedSequence(int(seed), spawn_key=(int(worker_index), int(vector_index)))


_BUILT = itertools.count()


def make_rllib_env(env_config: dict[str, Any]) -> Any:
    """RLlib's env creator: ``env_config`` holds ``arena_config`` (``ArenaConfig.to_dict()``),
    ``context`` and ``seed``; RLlib's ``EnvContext`` adds ``worker_index``."""
    wrappers = require_ray("RLlib training", "ray.rllib.env.wrappers.pettingzoo_env")
    config = ArenaConfig.from_dict(env_config["arena_config"])
    # RLlib hands every env of a runner's vector the same EnvContext, so the envs a
    # process builds are numbered here: each gets its own context stream, reproducibly.
    seq = env_seed(env_config.get("seed", 0), getattr(env_config, "worker_index", 0),
                   next(_BUILT))
    sampler = context_sampler(env_config.get("context", "one_hot"), len(config.subrewards),
                              seed=np.random.default_rng(seq))
    return wrappers.ParallelPettingZooEnv(ContextualArenaEnv(config, sampler))


def register() -> str:
    """Register :func:`make_rllib_env` with Ray under :data:`ENV_NAME`; returns the name."""
    registry = require_ray("RLlib training", "ray.tune.registry")
    registry.register_env(ENV_NAME, make_rllib_env)
    return ENV_NAME
