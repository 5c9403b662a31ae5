"""The battle arena as a MOMAland environment: a vector reward per agent.

MOMAland (multi-objective multi-agent PettingZoo) wants ``step`` to return, for every agent,
the reward *vector* (here the sub-rewards phi, ``infos[agent]["subrewards"]`` of the
PettingZoo env), with its space in ``reward_space(agent)`` and ``reward_spaces``. Its
``LinearizeReward(env, {agent: w})`` then gives back scalar rewards ``w . phi``::

    from momaland.utils.parallel_wrappers import LinearizeReward
    from arena.momaland_env import parallel_env

    env = LinearizeReward(parallel_env(), {"home_0": np.array([0.9, 0.1])})

MOMAland 0.2.0's ``LinearizeReward`` changes the rewards only: its ``reward_space(agent)``
is still the env's vector Box. :func:`linearize` is the same wrapper (a subclass, the same
rewards) whose ``reward_space(agent)`` and ``reward_spaces`` are scalar for every weighted
agent: ``Box(shape=())``, the range of ``w . phi``::

    from arena.momaland_env import linearize, parallel_env

    env = linearize(parallel_env(), [0.9, 0.1])  # one w for every agent, or {agent: w}

:class:`MOArenaParallelEnv` is a ``momaland.utils.env.MOParallelEnv`` over one
:class:`arena.ArenaParallelEnv` (which stays as it is: scalar rewards, phi in the info), with
the same agents, spaces, masks (``infos[agent]["action_mask"]``) and episodes; ``env()`` is
its AEC view through MOMAland's ``mo_parallel_to_aec``. MOMAland is imported by this module
only: ``pip install 'crlirl[mo]'``.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces

try:
    from momaland.utils.conversions import mo_parallel_to_aec
    from momaland.utils.env import MOParallelEnv
    from momaland.utils.parallel_wrappers import LinearizeReward
except ImportError as e:
    raise ImportError("arena.momaland_env needs MOMAland: pip install 'crlirl[mo]' (or pip "
                      "install 'momaland>=0.2,<0.3')") from e

from arena.pettingzoo_env import ArenaParallelEnv


class MOArenaParallelEnv(MOParallelEnv):
    """The Derk-style 3v3 arena (see :class:`arena.ArenaParallelEnv`) with vector rewards.

    Rewards: ``rewards[agent]`` is the float32 vector phi of the configured sub-rewards
    (``config.subrewards``; names in ``subreward_names``), in ``reward_space(agent)``, a Box
    of ``arena.rewards.subreward_bounds``. The info keeps the PettingZoo env's keys and adds
    ``"scalar_reward"``: ``w . phi`` under the env's own weights.

    Observations: the 64 Derk features; the env's weights are appended only with
    ``include_weights=True`` (default False here: under ``LinearizeReward`` the weights that
    matter are the wrapper's, which the env cannot see).

    Arguments are those of :class:`arena.ArenaParallelEnv`. ``pickle`` and ``copy.deepcopy``
    copy the inner PettingZoo env, which rebuilds itself from its arguments and the weights
    in force (the episode in progress is not copied).
    """

    metadata = {
        "name": "derk_arena_mo_v0", "render_modes": ["rgb_array"], "render_fps": 7.5,
        "is_parallelizable": True,
    }

    def __init__(self, include_weights: bool = False, **kwargs: Any) -> None:
        self._wrap(ArenaParallelEnv(include_weights=include_weights, **kwargs))

    def _wrap(self, inner: ArenaParallelEnv) -> None:
        self.env = inner
        self.possible_agents = list(self.env.possible_agents)
        self.render_mode = self.env.render_mode
        self.subreward_names = tuple(self.env.config.subrewards)
        self.reward_spaces = {a: self.reward_space(a) for a in self.possible_agents}

    def __getstate__(self) -> dict[str, Any]:
        return {"env": self.env}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._wrap(state["env"])

    @property
    def agents(self) -> list[str]:
        return self.env.agents

    @agents.setter
    def agents(self, value: list[str]) -> None:  # ParallelEnv's own code may assign it
        self.env.agents = list(value)

    @property
    def config(self):
        return self.env.config

    @property
    def observation_names(self) -> tuple[str, ...]:
        return self.env.observation_names

    def observation_space(self, agent: str) -> spaces.Box:
        return self.env.observation_space(agent)  # cached there: the same object every time

    def action_space(self, agent: str) -> spaces.Space:
        return self.env.action_space(agent)

    @functools.cache  # noqa: B019 - MOMAland wants the same object back
    def reward_space(self, agent: str) -> spaces.Box:
        return self.env.reward_space(agent)

    @property
    def state_space(self) -> spaces.Box:
        return self.env.state_space

    def state(self) -> np.ndarray:
        return self.env.state()

    def reset(self, seed: int | None = None, options: dict | None = None):
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: dict[str, Any]):
        obs, scalar, terms, truncs, infos = self.env.step(actions)
        rewards = {a: np.asarray(infos[a]["subrewards"], np.float32) for a in scalar}
        for a in scalar:
            infos[a]["scalar_reward"] = scalar[a]
        return obs, rewards, terms, truncs, infos

    def render(self) -> np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def parallel_env(**kwargs: Any) -> MOArenaParallelEnv:
    """The MOMAland ParallelEnv of the arena (see :class:`MOArenaParallelEnv`)."""
    return MOArenaParallelEnv(**kwargs)


def env(**kwargs: Any):
    """The MOMAland AEC view of the arena (MOMAland's ``mo_parallel_to_aec``)."""
    return mo_parallel_to_aec(parallel_env(**kwargs))


def _dot_range(w: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple[float, float]:
    """The least and the greatest ``w . phi`` over the box ``low <= phi <= high``."""
    a, b = w * low, w * high
    zero = w == 0  # 0 * inf is 0 here, not nan
    lo = np.where(zero, 0.0, np.minimum(a, b)).sum()
    hi = np.where(zero, 0.0, np.maximum(a, b)).sum()
    return float(lo), float(hi)


class LinearizedReward(LinearizeReward):
    """MOMAland's ``LinearizeReward`` with the reward spaces of its scalar rewards.

    The rewards are ``LinearizeReward``'s: ``np.dot(phi, w)`` for every agent with weights (a
    0-d float64, as the weights are float64 arrays here), the vector phi for the others. So
    ``reward_space(agent)`` is, for a weighted agent, ``Box(lo, hi, shape=(), dtype=float64)``
    with ``[lo, hi]`` the range of ``w . phi`` over the env's per-step sub-reward box, and the
    env's own vector space for the others; ``reward_spaces`` holds the same objects.

    Shape ``()`` rather than ``(1,)``: the reward is a scalar (``np.ndim(reward) == 0``), and
    only ``Box(shape=())`` contains it. MOMAland's ``mo_parallel_to_aec`` expects vector
    rewards (it reads ``reward_space(agent).shape[0]``); for an AEC view of the linearized
    env use PettingZoo's ``parallel_to_aec``.
    """

    def __init__(self, env: Any, weights: dict[str, Any]) -> None:
        weights = {a: np.asarray(w, np.float64) for a, w in weights.items()}
        unknown = sorted(set(weights) - set(env.possible_agents))
        if unknown:
            raise ValueError(f"weights: unknown agent(s) {unknown}; agents: "
                             f"{list(env.possible_agents)}")
        for a, w in weights.items():
            shape = env.reward_space(a).shape
            if w.shape != shape:
                raise ValueError(f"weights[{a!r}]: expected shape {shape} (one weight per "
                                 f"sub-reward), got {w.shape}")
        super().__init__(env, weights)
        self.reward_spaces = {}
        for a in env.possible_agents:
            vector = env.reward_space(a)
            if a in weights:
                lo, hi = _dot_range(weights[a], vector.low.astype(np.float64),
                                    vector.high.astype(np.float64))
                self.reward_spaces[a] = spaces.Box(lo, hi, shape=(), dtype=np.float64)
            else:
                self.reward_spaces[a] = vector

    def reward_space(self, agent: str) -> spaces.Space:
        return self.reward_spaces[agent]


def linearize(env: Any, weights: Any) -> LinearizedReward:
    """``env`` (e.g. :func:`parallel_env`) with scalar rewards ``w . phi`` and their spaces.

    ``weights``: ``{agent: w}`` as for MOMAland's ``LinearizeReward`` (agents left out keep
    vector rewards), or one ``w`` (K,) for every agent. See :class:`LinearizedReward`.
    """
    if not isinstance(weights, dict):
        weights = dict.fromkeys(env.possible_agents, weights)
    return LinearizedReward(env, weights)
