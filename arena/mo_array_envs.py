"""MO-Gymnasium envs whose copies step as numpy arrays: Gymnasium vector envs, bit for bit.

MO-Gymnasium has no vector envs of its own (``MOSyncVectorEnv`` loops over copies, and
``MOAsyncVectorEnv`` runs a process per copy), so an env as cheap as mountain car spends
its time in Python per copy. The classes here are ``gymnasium.vector.VectorEnv``\\ s with
Gymnasium's same-step autoreset (``final_obs`` in the infos, as ``SyncVectorEnv`` in that
mode) that step every copy at once, with the float operations of MO-Gymnasium's own env in
the same order and precision, so every copy's episode equals the per-copy env's bit for bit
(``tests/test_mo_array_envs.py`` holds them to it). :class:`arena.mo_gymnasium_env.
MOGymnasiumBatch` steps an env as arrays when its id or its registration's entry point is
in :data:`ARRAY_ENVS`; :func:`register_array_env` adds one of your own.

A copy is seeded as ``env.reset(seed=s)`` seeds the env (its own ``np_random``), so a
slot's episodes depend on its own seed only, as with the per-copy loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space


class _MountainCarArrays(VectorEnv):
    """What both mountain cars share: seeding, resets, the time limit and same-step
    autoreset; a subclass gives the spaces and ``_physics``."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}
    # the constants of Gymnasium's mountain cars, which MO-Gymnasium keeps
    MIN_POSITION, MAX_POSITION, MAX_SPEED = -1.2, 0.6, 0.07
    single_reward_space: spaces.Box

    def __init__(self, num_envs: int, max_episode_steps: int, goal_velocity: float,
                 render_mode: str | None) -> None:
        if render_mode is not None:
            raise ValueError(f"{type(self).__name__} does not render; use the per-copy env "
                             "(vectorization='sync') to render")
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.goal_velocity = goal_velocity
        self.single_observation_space = spaces.Box(
            np.array([self.MIN_POSITION, -self.MAX_SPEED], np.float32),
            np.array([self.MAX_POSITION, self.MAX_SPEED], np.float32), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._position = np.zeros(self.num_envs)
        self._velocity = np.zeros(self.num_envs)
        self._elapsed = np.zeros(self.num_envs, np.int64)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._started = False

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every copy, or with ``options={"reset_mask": mask}`` (Gymnasium's option)
        the copies where the (num_envs,) bool ``mask`` is True, the others playing on.
        ``seed`` is one per copy (a list, None for "go on"; entries outside the mask are
        ignored) or an int ``s`` for seeds ``s, s + 1, ...`` (Gymnasium's convention)."""
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"options: {type(self).__name__} takes only reset_mask, got "
                             f"{options!r}")
        if mask is None:
            mask = np.ones(self.num_envs, bool)
        elif not self._started:
            raise RuntimeError("reset() every copy before resetting some (reset_mask)")
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != bool:
            raise ValueError(f"reset_mask: expected ({self.num_envs},) bools, got "
                             f"{mask.dtype} of shape {mask.shape}")
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: expected {self.num_envs} seeds, got {len(seeds)}")
        rows = np.flatnonzero(mask)
        for i in rows:
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        self._restart(rows)
        self._started = True
        return self._observations(), {}

    def _restart(self, rows: np.ndarray) -> None:
        # the env's reset: position ~ U(-0.6, -0.4) from the copy's own generator
        self._position[rows] = [self._rngs[i].uniform(low=-0.6, high=-0.4) for i in rows]
        self._velocity[rows] = 0.0
        self._elapsed[rows] = 0

    def _observations(self) -> np.ndarray:
        return np.stack([self._position, self._velocity], axis=1).astype(np.float32)

    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        terminated, reward = self._physics(np.asarray(actions))
        self._elapsed += 1
        truncated = self._elapsed >= self.max_episode_steps  # TimeLimit's rule
        infos: dict[str, Any] = {}
        done = terminated | truncated
        obs = self._observations()
        if done.any():
            rows = np.flatnonzero(done)
            final = np.full(self.num_envs, None, dtype=object)
            for i in rows:
                final[i] = obs[i].copy()
            infos = {"final_obs": final, "_final_obs": done.copy()}
            self._restart(rows)
            obs[rows] = self._observations()[rows]
        return obs, reward, terminated, truncated, infos

    def _physics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every copy one step: (terminated, rewards (num_envs, K))."""
        raise NotImplementedError


class MOMountainCarArrays(_MountainCarArrays):
    """``mo_gymnasium``'s ``MOMountainCar`` (mo-mountaincar-v0 and its -3d, -timemove and
    -timespeed variants, by the same keyword arguments) for ``num_envs`` copies, each under
    ``TimeLimit(max_episode_steps)``.

    ``single_reward_space`` is one copy's reward vector (MO-Gymnasium's ``reward_space``);
    ``step`` returns rewards of shape (num_envs, K).
    """

    GOAL_POSITION, FORCE, GRAVITY = 0.5, 0.001, 0.0025
    single_action_space = spaces.Discrete(3)

    def __init__(self, num_envs: int, max_episode_steps: int = 200, *,
                 add_speed_objective: bool = False, remove_move_penalty: bool = False,
                 merge_move_penalty: bool = False, goal_velocity: float = 0,
                 render_mode: str | None = None) -> None:
        super().__init__(num_envs, max_episode_steps, goal_velocity, render_mode)
        self.add_speed_objective = bool(add_speed_objective)
        self.remove_move_penalty = bool(remove_move_penalty)
        self.merge_move_penalty = bool(merge_move_penalty)
        k = 3 + self.add_speed_objective - (2 if self.remove_move_penalty else
                                            1 if self.merge_move_penalty else 0)
        low, high = np.full(k, -1.0, np.float32), np.zeros(k, np.float32)
        if self.add_speed_objective:
            low[-1], high[-1] = 0.0, 1.1
        self.single_reward_space = spaces.Box(low, high, (k,), np.float32)

    def _physics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = actions.reshape(-1)
        if a.shape != (self.num_envs,) or a.dtype.kind not in "iu" \
                or np.any((a < 0) | (a > 2)):  # fmt: skip
            raise ValueError(f"actions: expected {self.num_envs} integers in [0, 3), got "
                             f"{actions!r}")
        # MOMountainCar.step, in float64 as its Python floats and numpy scalars compute it
        v = self._velocity + ((a - 1) * self.FORCE + np.cos(3 * self._position) * -self.GRAVITY)
        v = np.clip(v, -self.MAX_SPEED, self.MAX_SPEED)
        p = np.clip(self._position + v, self.MIN_POSITION, self.MAX_POSITION)
        v[(p == self.MIN_POSITION) & (v < 0)] = 0.0
        terminated = (p >= self.GOAL_POSITION) & (v >= self.goal_velocity)
        reward = np.zeros((self.num_envs, self.single_reward_space.shape[0]), np.float32)
        reward[:, 0] = np.where(terminated, 0.0, -1.0)
        if not self.remove_move_penalty:
            if self.merge_move_penalty:
                reward[:, 1] = np.where(a == 1, 0.0, -1.0)
            else:
                reward[:, 1] = np.where(a != 0, 0.0, -1.0)
                reward[:, 2] = np.where(a != 2, 0.0, -1.0)
        if self.add_speed_objective:
            reward[:, -1] = 15 * np.abs(v)
        self._position, self._velocity = p, v
        return terminated, reward


class MOContinuousMountainCarArrays(_MountainCarArrays):
    """``mo_gymnasium``'s ``MOContinuousMountainCar`` (mo-mountaincarcontinuous-v0: time and
    fuel) for ``num_envs`` copies, each under ``TimeLimit(max_episode_steps)``."""

    GOAL_POSITION, POWER = 0.45, 0.0015
    single_action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    single_reward_space = spaces.Box(np.float32([-1, -1]), np.float32([0, 0]), (2,), np.float32)

    def __init__(self, num_envs: int, max_episode_steps: int = 999, *,
                 goal_velocity: float = 0, render_mode: str | None = None) -> None:
        super().__init__(num_envs, max_episode_steps, goal_velocity, render_mode)
        # The env keeps its state in float64 after a reset and in float32 after a step, and
        # its arithmetic follows: rows of each kind are advanced in their own precision.
        self._fresh = np.ones(self.num_envs, bool)

    def _restart(self, rows: np.ndarray) -> None:
        super()._restart(rows)
        self._fresh[rows] = True

    def _physics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if actions.shape not in ((self.num_envs, 1), (self.num_envs,)) \
                or actions.dtype != np.float32 or not np.all(np.abs(actions) <= 1):  # fmt: skip
            raise ValueError(f"actions: expected {self.num_envs} float32 values in [-1, 1], "
                             f"got {actions.dtype} of shape {actions.shape}")
        force = actions.reshape(-1)  # within the bounds, the env's min/max keep it as is
        terminated = np.zeros(self.num_envs, bool)
        for rows, dtype in ((np.flatnonzero(self._fresh), np.float64),
                            (np.flatnonzero(~self._fresh), np.float32)):
            if rows.size:
                terminated[rows] = self._advance(rows, force[rows], dtype)
        self._fresh[:] = False
        reward = np.empty((self.num_envs, 2), np.float32)
        reward[:, 0] = np.where(terminated, 0.0, -1.0)
        reward[:, 1] = -(force.astype(np.float64) ** 2)  # -math.pow(action[0], 2)
        return terminated, reward

    def _advance(self, rows: np.ndarray, force: np.ndarray, dtype: type) -> np.ndarray:
        """MOContinuousMountainCar.step for rows whose state is of ``dtype``: numpy's rules
        for arrays are its rules for the env's scalars, except that ``math.cos`` works in
        float64 and hands back a Python float, which the float32 force term then rounds."""
        p = self._position[rows].astype(dtype)
        v = self._velocity[rows].astype(dtype)
        cos = 0.0025 * np.cos((3 * p).astype(np.float64))
        v = v + (force * self.POWER - cos.astype(np.float32))
        v = np.where(v > self.MAX_SPEED, self.MAX_SPEED, v)
        v = np.where(v < -self.MAX_SPEED, -self.MAX_SPEED, v)
        p = p + v
        p = np.where(p > self.MAX_POSITION, self.MAX_POSITION, p)
        p = np.where(p < self.MIN_POSITION, self.MIN_POSITION, p)
        v = np.where((p == self.MIN_POSITION) & (v < 0), 0, v)
        terminated = (p >= self.GOAL_POSITION) & (v >= self.goal_velocity)
        # the env stores its state as float32
        self._position[rows] = p.astype(np.float32)
        self._velocity[rows] = v.astype(np.float32)
        return terminated


# an env id, or the entry point of a registration -> its array-stepping vector env
ARRAY_ENVS: dict[str, type[VectorEnv]] = {
    "mo_gymnasium.envs.mountain_car.mountain_car:MOMountainCar": MOMountainCarArrays,
    "mo_gymnasium.envs.continuous_mountain_car.continuous_mountain_car:"
    "MOContinuousMountainCar": MOContinuousMountainCarArrays,
}


def register_array_env(key: str, cls: type[VectorEnv]) -> None:
    """Make ``MOGymnasiumBatch`` step an env of your own as arrays: ``key`` is a registered
    env id, or an entry point (``"package.module:Class"``) that covers every id registered
    with it; ``cls(num_envs, max_episode_steps, **env_kwargs)`` is a Gymnasium vector env
    with ``metadata["autoreset_mode"] = AutoresetMode.SAME_STEP`` (``final_obs`` and
    ``_final_obs`` in the infos of a step that ends episodes), ``single_observation_space``,
    ``single_action_space``, ``single_reward_space`` (one copy's 1-D Box of sub-rewards),
    ``max_episode_steps``, ``reset(seed=[one int or None per copy])`` and ``step(actions)``
    taking (num_envs,) integers for a Discrete action or (num_envs, d) floats for a Box, and
    returning rewards of shape (num_envs, K). Hold it to the per-copy env bit for bit, as
    ``tests/test_mo_array_envs.py`` does the mountain cars: checkpoints and demonstrations
    do not record which way an env was stepped."""
    if not isinstance(key, str) or not key:
        raise ValueError(f"key: expected an env id or an entry point, got {key!r}")
    if not (isinstance(cls, type) and issubclass(cls, VectorEnv)):
        raise ValueError(f"cls: expected a gymnasium.vector.VectorEnv subclass, got {cls!r}")
    if cls.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
        raise ValueError(f"{cls.__name__}: expected metadata['autoreset_mode'] = "
                         f"AutoresetMode.SAME_STEP, got {cls.metadata.get('autoreset_mode')!r}")
    ARRAY_ENVS[key] = cls


def array_env_for(env_id: str) -> type[VectorEnv] | None:
    """The array-stepping vector env of a registered id (by its id, else by its entry
    point), or None if it has none."""
    from gymnasium.envs.registration import registry

    if env_id in ARRAY_ENVS:
        return ARRAY_ENVS[env_id]
    entry = getattr(registry.get(env_id), "entry_point", None)
    return ARRAY_ENVS.get(entry) if isinstance(entry, str) else None
