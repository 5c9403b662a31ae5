"""Recording views of the envs a user steps: PettingZoo parallel and AEC, Gymnasium.

Each wraps an env and behaves exactly like it (the same calls, the same returns, every
attribute passed through), recording the named units' steps as the user plays. A match is an
episode of the env (``reset`` to its end); a unit's episode ends at its death, when it leaves
``env.agents``. A ``reset`` in the middle of a match drops that match. ``close()`` merges
the streamed parts into the file; until then every finished match is already on disk
(:mod:`irl.record.stream`).

Recorded observations are the 64 features the policy reads (``arena.OBSERVATION_NAMES``),
without the w the env appends; actions the MultiDiscrete ones; sub-rewards
``infos[agent]["subrewards"]`` (the arena) or the reward vector (MO-Gymnasium). Arguments
after ``out`` are the :class:`irl.record.recorder.Recorder`'s.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.conversions import parallel_to_aec

from arena.core import VectorArena
from arena.pettingzoo_env import ArenaParallelEnv
from arena.single_agent import SingleAgentArena
from irl.lineup import unit_layout
from irl.record.recorder import EpisodeBuffer, Game, Recorder
from irl.trajectories import env_config_dict

__all__ = ["RecordDemos", "RecordDemosParallel", "arena_game", "record_aec"]

_ONE = np.zeros(1, np.int64)  # slot 0 (a user-stepped env plays one match at a time)


def arena_game(core: VectorArena) -> Game:
    """The :class:`Game` of an arena: its config, the 64 features, its six units."""
    if core.config.action_mode != "discrete":
        raise ValueError("record: demonstrations hold MultiDiscrete actions; this arena has "
                         f"action_mode={core.config.action_mode!r} (use 'discrete')")
    names, teams = unit_layout(core)
    return Game(env_config_dict(core), tuple(core.observation_names),
                tuple(core.subreward_names), tuple(int(n) for n in core.action_nvec),
                names, teams)


class RecordDemosParallel:
    """The PettingZoo parallel arena (``arena.parallel_env(...)``), recording demonstrations.

    ``env = RecordDemosParallel(arena.parallel_env(), "players.npz", units=["home_0"],
    players={"home_0": 7}, others=HeuristicBot())``, then play it as the env itself and
    ``env.close()``. ``env.recorder`` is the :class:`~irl.record.recorder.Recorder`.
    """

    def __init__(self, env: Any, out: str | os.PathLike, **recorder: Any) -> None:
        base = getattr(env, "unwrapped", env)
        if not isinstance(base, ArenaParallelEnv):
            raise ValueError(f"RecordDemosParallel records the arena's PettingZoo env "
                             f"(arena.parallel_env()), got {type(base).__name__}")
        self.env = env
        self._core = base.core
        game = arena_game(self._core)
        self.recorder = Recorder(out, game, **recorder)
        self._pos = {u: i for i, u in enumerate(self.recorder.unit_names)}
        self._d = len(game.observation_names)
        self._buf = EpisodeBuffer(1, len(self._pos), game, base.config.max_steps)
        self._obs: dict[str, np.ndarray] = {}
        self._match: int | None = None

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def path(self) -> Any:
        """The file written by :meth:`close` (None before, or when no match finished)."""
        return self.recorder.path

    def reset(self, seed: int | None = None, options: dict | None = None):
        out = self.env.reset(seed=seed, options=options)
        self._buf.start(0, self._core.weights.copy())  # an unfinished match is dropped
        self._match = self.recorder.next_match()
        self._obs = out[0]
        return out

    def step(self, actions: dict[str, Any]):
        out = self.env.step(actions)  # the env checks the actions first
        obs, _, _, _, infos = out
        if self._match is not None:
            acted = [a for a in actions if a in self._pos]
            if acted:
                d = self._d
                self._buf.add(np.zeros(len(acted), np.int64),
                              np.array([self._pos[a] for a in acted]),
                              np.stack([np.asarray(self._obs[a], np.float32)[:d] for a in acted]),
                              np.stack([np.asarray(actions[a], np.int64) for a in acted]),
                              np.stack([infos[a]["subrewards"] for a in acted]),
                              np.stack([np.asarray(obs[a], np.float32)[:d] for a in acted]))
            if not self.env.agents:
                self.recorder.add_match(self._match, self._buf.take(0))
                self.recorder.flush()
                self._match = None
        self._obs = obs
        return out

    def close(self) -> None:
        """Write the demonstrations file (:meth:`Recorder.close`), then close the env."""
        try:
            self.recorder.close()
        finally:
            self.env.close()


def record_aec(env: Any, out: str | os.PathLike, **recorder: Any) -> Any:
    """The AEC arena (``arena.env(...)``) recording demonstrations: use the env this returns
    instead of ``env`` (the same PettingZoo AEC env, built the same way over the same
    arena, whose parallel steps go through :class:`RecordDemosParallel`); ``close()`` writes
    the file. Also takes the parallel env itself."""
    return parallel_to_aec(RecordDemosParallel(getattr(env, "unwrapped", env), out, **recorder))


class RecordDemos(gym.Wrapper):
    """A Gymnasium env recording demonstrations: the arena's one-unit view
    (:class:`arena.SingleAgentArena`: its controlled unit, ``others`` described from the
    env's own) or an MO-Gymnasium env made by ``mo_gymnasium.make`` (one unit, ``"agent"``;
    observations flattened as :class:`arena.mo_gymnasium_env.MOGymnasiumBatch` does with
    ``scale_observations`` and ``env_kwargs``, whose ``config_dict()`` the file names, so
    IRL simulates the same env).

    ``players`` is one id (default 0), ``{unit: id}`` or a callable ``(match, unit) -> id``.
    """

    def __init__(self, env: gym.Env, out: str | os.PathLike, *, players: Any = 0,
                 scale_observations: bool = True, env_kwargs: dict[str, Any] | None = None,
                 **recorder: Any) -> None:
        super().__init__(env)
        base = env.unwrapped
        self._phi_in_info = isinstance(base, SingleAgentArena)
        if self._phi_in_info:
            game, unit = arena_game(base.core), base.agent
            self._flat = lambda o: np.asarray(o, np.float32)[:len(game.observation_names)]
            self._start = np.zeros(len(game.action_nvec), np.int64)
            self._weights = lambda: base.core.weights.copy()
            recorder.setdefault("others", base.others if base.others is not None
                                else "bot:unmasked_random")  # the env's own uniform draws
        else:
            game, self._flat, self._start = _mo_game(env, scale_observations, env_kwargs or {})
            unit = "agent"
            self._weights = lambda: None
            if isinstance(recorder.get("true_weights"), str):
                raise ValueError("true_weights='env': an MO-Gymnasium env has no weights; give "
                                 "the players' w (a vector, {unit: w} or a callable)")
        self.recorder = Recorder(out, game, units=[unit], players=players, **recorder)
        self._buf = EpisodeBuffer(1, 1, game, int(game.env_config.get("max_steps", 160)))
        self._obs: np.ndarray | None = None
        self._match: int | None = None

    @property
    def path(self) -> Any:
        return self.recorder.path

    def reset(self, **kwargs: Any):
        out = self.env.reset(**kwargs)
        self._buf.start(0, self._weights())
        self._match = self.recorder.next_match()
        self._obs = self._flat(out[0])
        return out

    def step(self, action: Any):
        out = self.env.step(action)
        obs, reward, terminated, truncated, info = out
        if self._match is not None:
            phi = info["subrewards"] if self._phi_in_info else reward
            if self._start is None:  # continuous actions, recorded as taken
                act = np.atleast_1d(np.asarray(action, np.float32))
            else:
                act = np.atleast_1d(np.asarray(action, np.int64)) - self._start
            nxt = self._flat(obs)
            self._buf.add(_ONE, _ONE, self._obs[None], act[None],
                          np.asarray(phi, np.float32)[None], nxt[None])
            self._obs = nxt
            if terminated or truncated:
                self.recorder.add_match(self._match, self._buf.take(0))
                self.recorder.flush()
                self._match = None
        return out

    def close(self) -> None:
        try:
            self.recorder.close()
        finally:
            super().close()


def _mo_game(env: gym.Env, scale: bool, env_kwargs: dict[str, Any]) -> tuple[Game, Any, Any]:
    """The Game of an MO-Gymnasium env as the batched adapter of the same id describes it,
    its observation transform and the action offset."""
    # The adapter's own transform: the recorded features must be exactly its own.
    from arena.mo_gymnasium_env import MOGymnasiumBatch, observation_transform

    spec = env.spec
    if spec is None or not isinstance(getattr(env.unwrapped, "reward_space", None), spaces.Box):
        raise ValueError("RecordDemos records arena.SingleAgentArena or an MO-Gymnasium env "
                         f"made by mo_gymnasium.make (a spec and a reward_space); got "
                         f"{type(env.unwrapped).__name__}")
    adapter = MOGymnasiumBatch(spec.id, 1, max_episode_steps=spec.max_episode_steps,
                               scale_observations=scale, **env_kwargs)
    try:
        if adapter.single_observation_space != env.observation_space \
                or adapter.single_action_space != env.action_space:  # fmt: skip
            raise ValueError(f"{spec.id}: the env differs from mo_gymnasium.make({spec.id!r}, "
                             f"**{env_kwargs}) (spaces); pass the env_kwargs it was made with")
        box = adapter.action_box
        game = Game(adapter.config_dict(), adapter.observation_names, adapter.subreward_names,
                    tuple(int(n) for n in adapter.action_nvec), ("agent",), ("agent",),
                    None if box is None else box.to_dict())
    finally:
        adapter.close()
    flat, _ = observation_transform(env.observation_space, scale)
    if game.action_box is not None:
        return game, flat, None
    start = np.atleast_1d(np.asarray(getattr(env.action_space, "start", 0), np.int64))
    return game, flat, start
