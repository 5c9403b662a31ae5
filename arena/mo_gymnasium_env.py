"""Any Gymnasium environment with a vector reward (MO-Gymnasium) as a batched environment.

MO-Gymnasium's convention: ``step`` returns a numpy reward *vector* whose space is
``env.unwrapped.reward_space``. :class:`MOGymnasiumBatch` runs ``num_envs`` copies of such an
env behind the toolkit's batched protocol (:class:`arena.protocol.BatchedEnv`): one row per
copy, the reward vector as the sub-rewards phi, the scalar reward ``w . phi`` under each
row's weights, Gymnasium's same-step auto-reset with ``final_obs``. So the rollout loop,
``irl.rollouts.simulate`` and everything written against the protocol run on it::

    from arena.mo_gymnasium_env import MOGymnasiumBatch

    env = MOGymnasiumBatch("deep-sea-treasure-v0", num_envs=8)
    obs = env.reset(seed=0)                                    # (8, 2) float32

Supported: ``Discrete`` and ``MultiDiscrete`` actions (``action_nvec`` ``[n]`` or the
``nvec``; a ``start`` offset is added back), and 1-D ``Box`` actions with finite bounds
(``action_box``: float actions, clipped to the box before the env sees them, the mask
without columns); ``Box``, ``Discrete`` (one-hot) and ``MultiDiscrete`` observations,
flattened to float32 and, for a Box with finite bounds, scaled to [-1, 1] unless
``scale_observations=False``; Tuple and Dict observations flattened (discrete parts one-hot).
Not supported (ValueError naming it): unbounded or multi-dimensional Box actions, and
Tuple/Dict actions.
Every action is always allowed (the mask is all True); rows never wait (``active`` is all
True); a row's episode ends at the env's termination or its time limit (truncation).
The copies are stepped one by one, or all at once as numpy arrays where
:mod:`arena.mo_array_envs` has the env (the mountain cars; the same episodes bit for bit).
MO-Gymnasium is imported in this module only: ``pip install 'crlirl[mo]'``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from arena.mo_array_envs import ARRAY_ENVS, array_env_for
from arena.protocol import AUTORESET_MODE, ActionBox, StepBatch, check_simplex, check_slot_seeds


@dataclass(frozen=True)
class MOGymnasiumConfig:
    """What a batch of env copies was built from (:class:`MOGymnasiumBatch`, or
    :class:`arena.momaland_batch.MOMAlandBatch`); ``max_steps`` is the time limit."""

    env_id: str
    max_steps: int
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    scale_observations: bool = True


def _mo_gymnasium():
    try:
        import mo_gymnasium
    except ImportError as e:
        raise ImportError("arena.mo_gymnasium_env needs MO-Gymnasium: pip install 'crlirl[mo]' "
                          "(or pip install 'mo-gymnasium>=1.3.2,<1.4')") from e
    return mo_gymnasium


def action_spec(space: spaces.Space) -> tuple[np.ndarray, np.ndarray, ActionBox | None]:
    """(action_nvec, start offset, box) of an action space."""
    if isinstance(space, spaces.Discrete):
        return np.array([space.n], np.int64), np.array([space.start], np.int64), None
    if isinstance(space, spaces.MultiDiscrete) and space.nvec.ndim == 1:
        return space.nvec.astype(np.int64), np.asarray(space.start, np.int64), None
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"action space {space}: continuous actions need finite bounds "
                             "(a Gaussian policy is scaled to the box)")
        return np.zeros(0, np.int64), np.zeros(0, np.int64), ActionBox(low, high)
    raise ValueError(f"action space {space}: only Discrete, 1-D MultiDiscrete and 1-D Box "
                     "actions are supported")


def box_scale(space: spaces.Box, scale: bool) -> tuple[np.ndarray, np.ndarray]:
    """(mid, half) of a Box: observations map to (o - mid) / half, [-1, 1] where its bounds
    are finite (every dimension left as is where they are not, or without ``scale``)."""
    low = np.asarray(space.low, np.float64).reshape(-1)
    high = np.asarray(space.high, np.float64).reshape(-1)
    finite = np.isfinite(low) & np.isfinite(high) & (high > low)
    with np.errstate(invalid="ignore"):  # inf - inf where a bound is infinite
        mid = np.where(finite, (low + high) / 2, 0.0)
        half = np.where(finite, (high - low) / 2, 1.0)
    if not scale:
        mid, half = np.zeros_like(mid), np.ones_like(half)
    return mid, half


MAX_OBSERVATION_FEATURES = 4096
"""The longest flat observation the adapters take. The policies are MLPs over the flat
vector, and a rollout keeps every step's: an image (``minecart-rgb-v0``: 480 x 480 x 3, 691,200
features) would ask for a buffer of 133 GB before the first update."""


def observation_transform(space: spaces.Space, scale: bool) -> tuple[Any, int]:
    """A function obs -> flat float32 vector, and its length (shared by the adapters and
    recorders of MO-Gymnasium and MOMAland envs, so recorded features are the adapter's).
    Raises ValueError for a space of more than :data:`MAX_OBSERVATION_FEATURES` features."""
    if isinstance(space, spaces.Box | spaces.Discrete | spaces.MultiDiscrete | spaces.Tuple
                  | spaces.Dict) and spaces.flatdim(space) > MAX_OBSERVATION_FEATURES:
        raise ValueError(f"observation space {space}: {spaces.flatdim(space):,} features once "
                         f"flattened, more than the {MAX_OBSERVATION_FEATURES:,} an MLP policy "
                         "here takes (an image needs features of its own: wrap the env in a "
                         "gymnasium.ObservationWrapper that returns a short 1-D Box)")
    if isinstance(space, spaces.Box):
        mid, half = box_scale(space, scale)
        return (lambda o: ((np.asarray(o, np.float64).reshape(-1) - mid) / half)
                .astype(np.float32)), mid.size
    if isinstance(space, spaces.Discrete | spaces.MultiDiscrete | spaces.Tuple | spaces.Dict):
        # one-hot the discrete parts, flatten the rest (no scaling inside a Tuple or Dict)
        return (lambda o: spaces.flatten(space, o).astype(np.float32)), spaces.flatdim(space)
    raise ValueError(f"observation space {space}: only Box, Discrete, MultiDiscrete, Tuple "
                     "and Dict observations are supported")


def copy_seeds(seed: int | list[np.random.SeedSequence] | None, num_slots: int
               ) -> list[int | None]:
    """The integer seed of every copy: child ``j`` of ``SeedSequence(seed)``, or ``seed[j]``
    (one SeedSequence per slot); all None without a seed (the copies go on)."""
    if seed is None:
        return [None] * num_slots
    if isinstance(seed, list | tuple):
        if len(seed) != num_slots or not all(isinstance(s, np.random.SeedSequence)
                                             for s in seed):  # fmt: skip
            raise ValueError(f"seed: expected {num_slots} SeedSequences (one per slot), got "
                             f"{len(seed)} items")
        seqs = list(seed)
    else:
        if isinstance(seed, bool) or int(seed) != seed:
            raise ValueError(f"seed: expected an int or a list, got {seed!r}")
        seqs = np.random.SeedSequence(int(seed)).spawn(num_slots)
    return [int(s.generate_state(1, np.uint32)[0]) for s in seqs]


def checked_actions(a: np.ndarray, n: int, nvec: np.ndarray, start: np.ndarray,
                    box: ActionBox | None, dtype: Any) -> np.ndarray:
    """(n, A) actions as the env takes them: a box's clipped to it and cast to its dtype, or
    components offset by the space's ``start``; ValueError naming a bad shape or value."""
    if box is not None:
        if a.shape != (n, box.dim) or a.dtype.kind not in "fiu":
            raise ValueError(f"actions: expected numbers of shape ({n}, {box.dim}), got "
                             f"{a.shape} {a.dtype}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions: expected finite values, got NaN or infinity")
        return box.clip(a).astype(dtype)
    if a.shape != (n, len(nvec)) or a.dtype.kind not in "iu":
        raise ValueError(f"actions: expected integers of shape ({n}, {len(nvec)}), got "
                         f"{a.shape} {a.dtype}")
    if np.any(a < 0) or np.any(a >= nvec):
        raise ValueError(f"actions: expected values in [0, {nvec.tolist()}), got "
                         f"{a.min(axis=0).tolist()}..{a.max(axis=0).tolist()}")
    return a + start


class EnvCopies:
    """What a batch of env copies shares, whichever family they come from: its
    configuration as a dict, the rows' weights, an all-allowed action mask and closing the
    copies (``envs``)."""

    envs: list[Any]
    config: MOGymnasiumConfig
    num_agents: int
    subreward_names: tuple[str, ...]
    action_nvec: np.ndarray
    weights: np.ndarray

    def config_dict(self) -> dict[str, Any]:
        c = self.config
        return {"env": type(self).__name__, "env_id": c.env_id, "max_steps": c.max_steps,
                "env_kwargs": dict(c.env_kwargs), "scale_observations": c.scale_observations}

    def set_weights(self, weights: np.ndarray, rows: np.ndarray | None = None) -> None:
        w = check_simplex(weights, len(self.subreward_names))
        idx = slice(None) if rows is None else np.asarray(rows, np.int64)
        self.weights[idx] = w

    def action_mask(self) -> np.ndarray:
        return np.ones((self.num_agents, int(self.action_nvec.sum())), bool)

    def close(self) -> None:
        for e in self.envs:
            e.close()
        vector = getattr(self, "_vector", None)
        if vector is not None:
            vector.close()


class MOGymnasiumBatch(EnvCopies):
    """``num_envs`` copies of a vector-reward Gymnasium env behind the batched protocol.

    Arguments:
        env_id: an id for ``mo_gymnasium.make`` (e.g. ``"deep-sea-treasure-v0"``), or
            ``env_fn``: a callable returning such an env (a vector reward and
            ``unwrapped.reward_space``), for environments registered elsewhere.
        num_envs: rows (slots), each its own copy and episode stream.
        max_episode_steps: the time limit (default: the env's registered one, else 1000).
        seed: seeds the first ``reset()`` when it is given none.
        scale_observations: map Box observations with finite bounds to [-1, 1].
        vectorization: ``"auto"`` steps the copies as arrays where the id's env has an
            array-stepping twin (:mod:`arena.mo_array_envs`: the same episodes bit for bit,
            many times faster) and one by one otherwise; ``"sync"`` always one by one
            (each copy its own env object, as ``gymnasium.vector.SyncVectorEnv``);
            ``"array"`` insists on the twin.
        env_kwargs: passed to ``make`` / ``env_fn``.
    """

    def __init__(self, env_id: str | None = None, num_envs: int = 1, *, env_fn=None,
                 max_episode_steps: int | None = None, seed: int | None = None,
                 scale_observations: bool = True, vectorization: str = "auto",
                 **env_kwargs: Any) -> None:
        if (env_id is None) == (env_fn is None):
            raise ValueError("give exactly one of env_id (an MO-Gymnasium id) and env_fn")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) \
                or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        if vectorization not in ("auto", "sync", "array"):
            raise ValueError(f"vectorization: expected 'auto', 'sync' or 'array', got "
                             f"{vectorization!r}")
        self.envs: list[Any] = []
        self._vector: Any = None
        array_env = None
        if env_fn is None and vectorization != "sync":
            _mo_gymnasium()  # registers the ids
            array_env = array_env_for(env_id)
        if vectorization == "array" and array_env is None:
            raise ValueError(f"vectorization='array': {env_id or 'env_fn'} has no array-"
                             f"stepping env (arena.mo_array_envs has {sorted(ARRAY_ENVS)})")
        if array_env is not None:
            spec = gym.spec(env_id)
            limit = max_episode_steps or spec.max_episode_steps or 1000
            self._vector = array_env(int(num_envs), int(limit),
                                     **{**spec.kwargs, **env_kwargs})
        elif env_fn is None:
            make = _mo_gymnasium().make
            kw = dict(env_kwargs)
            if max_episode_steps is not None:
                kw["max_episode_steps"] = int(max_episode_steps)
            with warnings.catch_warnings():
                # deep-sea-treasure and others declare float64 Box bounds of float32 spaces;
                # gymnasium warns once per copy, which buries a user's output.
                warnings.filterwarnings("ignore", message=".*precision lowered by casting")
                self.envs = [make(env_id, **kw) for _ in range(num_envs)]
        else:
            self.envs = [env_fn(**env_kwargs) for _ in range(num_envs)]
            if max_episode_steps is not None:
                self.envs = [gym.wrappers.TimeLimit(e, int(max_episode_steps))
                             for e in self.envs]
        if self._vector is not None:
            v = self._vector
            limit, name, reward_space = v.max_episode_steps, env_id, v.single_reward_space
            self.single_observation_space = v.single_observation_space
            self.single_action_space = v.single_action_space
        else:
            first = self.envs[0]
            spec = getattr(first, "spec", None)
            limit = max_episode_steps or getattr(spec, "max_episode_steps", None)
            name = env_id or getattr(spec, "id", None) or type(first.unwrapped).__name__
            reward_space = getattr(first.unwrapped, "reward_space", None)
            self.single_observation_space = first.observation_space
            self.single_action_space = first.action_space
        self.config = MOGymnasiumConfig(str(name), int(limit or 1000), dict(env_kwargs),
                                        bool(scale_observations))
        if not isinstance(reward_space, spaces.Box) or len(reward_space.shape) != 1:
            raise ValueError(f"{name}: expected a vector reward with a 1-D Box "
                             f"unwrapped.reward_space, got {reward_space!r}")
        action_space = self.single_action_space
        self.action_nvec, self._action_start, self.action_box = action_spec(action_space)
        self._discrete = isinstance(action_space, spaces.Discrete)
        self._action_dtype = action_space.dtype
        space = self.single_observation_space
        self._flat, d = observation_transform(space, scale_observations)
        # A 1-D Box observation (most envs) is scaled for all copies at once after the step
        # loop, the same elementwise arithmetic as ``_flat`` row by row.
        self._box_scale: tuple[np.ndarray, np.ndarray] | None = None
        if isinstance(space, spaces.Box) and len(space.shape) == 1:
            self._box_scale = box_scale(space, scale_observations)
        k = int(reward_space.shape[0])
        self.reward_space = reward_space
        self.metadata = {"autoreset_mode": AUTORESET_MODE, "env_id": self.config.env_id}
        self.num_agents = self.num_slots = int(num_envs)
        self.agents_per_slot = 1
        self.observation_size = int(d)
        self.observation_names = tuple(f"obs_{i}" for i in range(d))
        self.subreward_names = tuple(f"objective_{j}" for j in range(k))
        self.weights = np.full((self.num_agents, k), 1.0 / k)
        self._seed = seed
        self._obs = np.zeros((self.num_agents, d), np.float32)
        self._started = False

    # --------------------------------------------------------------------- protocol
    def reset(self, seed: int | list[np.random.SeedSequence] | None = None) -> np.ndarray:
        """Reset every copy; copy ``j`` is seeded by child ``j`` of ``SeedSequence(seed)``
        (or by ``seed[j]``), so a slot's episodes depend on its own seed only. Without a seed
        the copies go on from their generators (the constructor's ``seed`` the first time)."""
        if seed is None and not self._started and self._seed is not None:
            seed = self._seed
        seeds = copy_seeds(seed, self.num_slots)
        if self._vector is not None:
            self._obs[:] = self._transform(self._vector.reset(seed=seeds)[0])
            self._started = True
            return self._obs.copy()
        for i, (e, s) in enumerate(zip(self.envs, seeds, strict=True)):
            obs, _ = e.reset(seed=s)
            self._obs[i] = self._flat(obs)
        self._started = True
        return self._obs.copy()

    def reset_slots(self, slots: np.ndarray, seeds: list[np.random.SeedSequence]
                    ) -> tuple[np.ndarray, np.ndarray]:
        """A new episode in copies ``slots`` only, copy ``slots[i]`` seeded by ``seeds[i]``
        as ``reset`` seeds it (the same episode bit for bit), the others playing on; returns
        their observations and action masks (:mod:`irl.episode_queue` refills a slot with
        it the step its episode ends)."""
        if not self._started:
            raise RuntimeError("call reset() before reset_slots()")
        idx = check_slot_seeds(slots, seeds, self.num_slots)
        ints = copy_seeds(list(seeds), idx.size)
        if self._vector is not None:
            mask = np.zeros(self.num_slots, bool)
            mask[idx] = True
            per_copy: list[int | None] = [None] * self.num_slots
            for i, s in zip(idx.tolist(), ints, strict=True):
                per_copy[i] = s
            obs = self._vector.reset(seed=per_copy, options={"reset_mask": mask})[0]
            self._obs[idx] = self._transform(obs[idx])
        else:
            for i, s in zip(idx.tolist(), ints, strict=True):
                self._obs[i] = self._flat(self.envs[i].reset(seed=s)[0])
        return self._obs[idx].copy(), self.action_mask()[idx]

    def step(self, actions: np.ndarray) -> StepBatch:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        n = self.num_agents
        a = checked_actions(np.asarray(actions), n, self.action_nvec, self._action_start,
                            self.action_box, self._action_dtype)
        if self._vector is not None:
            phi, term, trunc, final = self._step_arrays(a)
            start = term | trunc
        else:
            phi, term, trunc, start, final = self._step_copies(a)
        rewards = np.einsum("nk,nk->n", phi.astype(np.float64), self.weights).astype(np.float32)
        return StepBatch(obs=self._obs.copy(), subrewards=phi, rewards=rewards,
                         terminated=term, truncated=trunc, active=np.ones(n, bool),
                         episode_start=start, action_mask=self.action_mask(), final_obs=final)

    def _step_arrays(self, a: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """One step of the array-stepping twin: (phi, terminated, truncated, final_obs)."""
        obs, r, term, trunc, info = self._vector.step(a[:, 0] if self._discrete else a)
        self._obs[:] = self._transform(obs)
        final = None
        if "final_obs" in info:
            rows = np.flatnonzero(info["_final_obs"])
            final = self._obs.copy()
            final[rows] = self._transform(np.stack(info["final_obs"][rows]))
        return (np.asarray(r, np.float32), np.asarray(term, bool), np.asarray(trunc, bool),
                final)

    def _step_copies(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray, np.ndarray | None]:
        """One step of every copy in turn: (phi, terminated, truncated, start, final_obs)."""
        n = self.num_agents
        k = len(self.subreward_names)
        phi = np.zeros((n, k), np.float32)
        term = np.zeros(n, bool)
        trunc = np.zeros(n, bool)
        start = np.zeros(n, bool)
        acts = a[:, 0].tolist() if self._discrete else a
        if self._box_scale is None:
            raw, last = [None] * n, {}
        else:
            raw, last = np.empty((n, self.observation_size)), {}
        for i, e in enumerate(self.envs):
            obs, r, terminated, truncated, _ = e.step(acts[i])
            phi[i] = r
            term[i], trunc[i] = terminated, truncated
            if terminated or truncated:
                last[i] = obs
                obs = e.reset()[0]  # the copy's generator goes on
                start[i] = True
            raw[i] = obs
        self._obs[:] = self._transform(raw)
        final = None
        if last:  # rows not reset: final_obs == obs
            final = self._obs.copy()
            rows = list(last)
            final[rows] = self._transform([last[i] for i in rows])
        return phi, term, trunc, start, final

    def _transform(self, raw: Any) -> np.ndarray:
        """Observations of some copies (an array of 1-D Box observations, or a list of any
        kind) as the float32 rows of the batch."""
        if self._box_scale is None:
            return np.stack([self._flat(o) for o in raw])
        mid, half = self._box_scale
        return ((np.asarray(raw, np.float64) - mid) / half).astype(np.float32)
