"""Any MOMAland parallel environment (multi-agent, a reward vector per agent) as a batched env.

:class:`MOMAlandBatch` runs ``num_envs`` copies of a MOMAland parallel env behind the
toolkit's batched protocol (:class:`arena.protocol.BatchedEnv`): slot ``j`` is copy ``j``,
its rows are the env's ``possible_agents`` in order (``agents_per_slot`` of them), phi of
a row is that agent's reward vector and its reward ``w . phi`` under the row's own weights.
So one shared contextual policy trains on every agent, each drawing its own w per episode
(:mod:`selfplay.mo_training`), and every agent's weights are inferred from its episodes.
::

    from arena.momaland_batch import MOMAlandBatch

    env = MOMAlandBatch("catch_v0", num_envs=8)           # 8 x 4 drones, Box(3) actions
    obs = env.reset(seed=0)                               # (32, 15) float32

Every agent must have the same observation, action and reward spaces (one network plays
them all; a ValueError names the agent that differs). Observations and actions are handled
as :class:`arena.mo_gymnasium_env.MOGymnasiumBatch` handles them (Box observations with
finite bounds scaled to [-1, 1], Discrete/Tuple/Dict flattened; Discrete and MultiDiscrete
actions, or a 1-D Box, clipped). An agent that leaves the episode early (terminated or
truncated while others play on) waits: its row is inactive, with zero sub-rewards, until
its copy's episode ends, when every agent has left or the time limit
(``max_episode_steps``, default the env's own, else 1000) is reached; then the copy resets
in the same step (Gymnasium's same-step auto-reset, ``final_obs`` per row). A slot's
episodes depend on its own seed only. MOMAland is imported in this module only:
``pip install 'crlirl[mo]'``.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces

from arena.mo_gymnasium_env import (
    EnvCopies,
    MOGymnasiumConfig,
    action_spec,
    checked_actions,
    copy_seeds,
    observation_transform,
)
from arena.protocol import AUTORESET_MODE, StepBatch


def momaland_module(env_id: str) -> Any:
    """The MOMAland module of ``env_id`` (a key of ``momaland.utils.all_modules``)."""
    try:
        registry = importlib.import_module("momaland.utils.all_modules").all_environments
    except ImportError as e:
        raise ImportError("arena.momaland_batch needs MOMAland: pip install 'crlirl[mo]' "
                          "(or pip install 'momaland>=0.2,<0.3')") from e
    if env_id not in registry:
        raise ValueError(f"unknown MOMAland env {env_id!r}: expected one of "
                         f"{sorted(registry)}")
    module = registry[env_id]
    if not hasattr(module, "parallel_env"):  # connect4, breakthrough, ingenious, same_game
        raise ValueError(f"MOMAland env {env_id!r} is turn-based (it has only an AEC env, "
                         "no parallel_env); the batch steps every agent at once, so it takes "
                         "MOMAland's parallel envs: "
                         f"{sorted(n for n, m in registry.items() if hasattr(m, 'parallel_env'))}")
    return module


class MOMAlandBatch(EnvCopies):
    """``num_envs`` copies of a MOMAland parallel env; one row per (copy, agent).

    Arguments:
        env_id: a MOMAland env name (``"catch_v0"``, ``"moitem_gathering_v0"``, ...).
        num_envs: slots, each its own copy and episode stream.
        max_episode_steps: the time limit of a copy's episode (default: the env's own
            ``max_cycles`` / ``num_timesteps`` if it has one, else 1000).
        seed: seeds the first ``reset()`` when it is given none.
        scale_observations: map Box observations with finite bounds to [-1, 1].
        env_kwargs: passed to the env's ``parallel_env``.
    """

    def __init__(self, env_id: str, num_envs: int = 1, *, max_episode_steps: int | None = None,
                 seed: int | None = None, scale_observations: bool = True,
                 **env_kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) \
                or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        module = momaland_module(env_id)
        with warnings.catch_warnings():
            # crazyrl and others declare float64 Box bounds of float32 spaces; gymnasium
            # warns once per copy, which buries a user's output.
            warnings.filterwarnings("ignore", message=".*precision lowered by casting")
            self.envs = [module.parallel_env(**env_kwargs) for _ in range(int(num_envs))]
        first = self.envs[0]
        self.agent_names = tuple(first.possible_agents)
        # The lineup's units (irl.lineup.unit_layout): the agents, each its own team, as
        # MOMAland says nothing of teams.
        self.unit_names = self.unit_teams = self.agent_names
        a0 = self.agent_names[0]
        obs_space, act_space = first.observation_space(a0), first.action_space(a0)
        reward_space = first.reward_space(a0)
        for agent in self.agent_names[1:]:
            if (first.observation_space(agent) != obs_space or first.action_space(agent)
                    != act_space or first.reward_space(agent) != reward_space):  # fmt: skip
                raise ValueError(f"{env_id}: agent {agent!r} has other spaces than {a0!r}; one "
                                 "shared contextual policy needs the same spaces for all")
        if not isinstance(reward_space, spaces.Box) or len(reward_space.shape) != 1:
            raise ValueError(f"{env_id}: expected a vector reward (a 1-D Box reward_space), "
                             f"got {reward_space!r}")
        own = getattr(first, "max_cycles", None) or getattr(first, "num_timesteps", None)
        limit = int(max_episode_steps or own or 1000)
        self.config = MOGymnasiumConfig(env_id, limit, dict(env_kwargs), bool(scale_observations))
        self.action_nvec, self._action_start, self.action_box = action_spec(act_space)
        self._discrete = isinstance(act_space, spaces.Discrete)
        self._action_dtype = act_space.dtype
        self._flat, d = observation_transform(obs_space, scale_observations)
        k, p = int(reward_space.shape[0]), len(self.agent_names)
        self.reward_space = reward_space
        self.metadata = {"autoreset_mode": AUTORESET_MODE, "env_id": env_id}
        self.num_slots, self.agents_per_slot = int(num_envs), p
        self.num_agents = self.num_slots * p
        self.observation_size = int(d)
        self.observation_names = tuple(f"obs_{i}" for i in range(d))
        self.subreward_names = tuple(f"objective_{j}" for j in range(k))
        self.weights = np.full((self.num_agents, k), 1.0 / k)
        self._seed = seed
        self._obs = np.zeros((self.num_agents, d), np.float32)
        self._playing = np.zeros(self.num_agents, bool)  # the agent is in its episode
        self._steps = np.zeros(self.num_slots, np.int64)
        self._started = False

    # --------------------------------------------------------------------- protocol
    def _rows(self, slot: int) -> slice:
        p = self.agents_per_slot
        return slice(slot * p, (slot + 1) * p)

    def _reset_copy(self, slot: int, seed: int | None) -> None:
        obs, _ = self.envs[slot].reset(seed=seed)
        rows = self._rows(slot)
        self._obs[rows] = [self._flat(obs[a]) for a in self.agent_names]
        self._playing[rows] = [a in obs for a in self.agent_names]
        self._steps[slot] = 0

    def reset(self, seed: int | list[np.random.SeedSequence] | None = None) -> np.ndarray:
        """Reset every copy; copy ``j`` is seeded by child ``j`` of ``SeedSequence(seed)``
        (or by ``seed[j]``). Without a seed the copies go on from their generators (the
        constructor's ``seed`` the first time)."""
        if seed is None and not self._started and self._seed is not None:
            seed = self._seed
        seeds = copy_seeds(seed, self.num_slots)
        for slot, s in enumerate(seeds):
            self._reset_copy(slot, s)
        self._started = True
        return self._obs.copy()

    def step(self, actions: np.ndarray) -> StepBatch:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        n, k, p = self.num_agents, len(self.subreward_names), self.agents_per_slot
        a = checked_actions(np.asarray(actions), n, self.action_nvec, self._action_start,
                            self.action_box, self._action_dtype)
        phi = np.zeros((n, k), np.float32)
        term, trunc = np.zeros(n, bool), np.zeros(n, bool)
        active = self._playing.copy()
        start = np.zeros(n, bool)
        final = None
        for slot, env in enumerate(self.envs):
            base = slot * p
            act = {name: (int(a[base + i, 0]) if self._discrete else a[base + i])
                   for i, name in enumerate(self.agent_names) if self._playing[base + i]}
            obs, rew, te, tr, _ = env.step(act)
            self._steps[slot] += 1
            out_of_time = self._steps[slot] >= self.config.max_steps
            for i, name in enumerate(self.agent_names):
                r = base + i
                if not self._playing[r]:
                    continue
                phi[r] = np.asarray(rew.get(name, 0.0), np.float32).reshape(k)
                term[r] = bool(te.get(name, False))
                trunc[r] = bool(tr.get(name, False)) or (out_of_time and not term[r])
                if name in obs:
                    self._obs[r] = self._flat(obs[name])
                self._playing[r] = not (term[r] or trunc[r])
            if not self._playing[base:base + p].any():  # every agent has left: a new episode
                if final is None:
                    final = self._obs.copy()
                final[base:base + p] = self._obs[base:base + p]
                self._reset_copy(slot, None)  # the copy's generator goes on
                start[base:base + p] = True
        if final is not None:
            final[~start] = self._obs[~start]
        rewards = np.einsum("nk,nk->n", phi.astype(np.float64), self.weights).astype(np.float32)
        return StepBatch(obs=self._obs.copy(), subrewards=phi, rewards=rewards,
                         terminated=term, truncated=trunc, active=active, episode_start=start,
                         action_mask=self.action_mask(), final_obs=final)
