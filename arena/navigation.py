"""The m-D navigation task of Section 4.1.2 / Appendix B.4, batched and as a Gymnasium env.

An agent moves in R^m with discrete axis-aligned strides; there are K goals on the sphere of
radius 0.5 and sub-reward k is the negative squared distance to goal k after the move. For
weights w on the simplex the optimal resting point is the weighted barycentre sum_k w_k g_k
(Appendix C), which is what makes the task a clean test of weight recovery.

:class:`VectorNavigation` holds thousands of tasks as numpy arrays and speaks the
:class:`arena.protocol.BatchedEnv` interface; :class:`NavigationEnv` is a thin single-task
Gymnasium view over ``VectorNavigation(1)``, so both share one copy of the dynamics.

Start positions are drawn from a counter-based hash (splitmix64) of a per-task key and the
task's episode index. That keeps every reset vectorised (no Python loop over tasks) while task
``i`` of a batch still reproduces a batch of one seeded with the ``i``-th spawned seed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from arena.cli import positive_int
from arena.protocol import AUTORESET_MODE, StepBatch, check_simplex

POSITION_BOUND = 1.0  # positions are clipped to [-1, 1]^m, so observations stay in [-1, 1]


def goal_candidates(num_goals: int, dims: int, seed: int, candidates: int = 1000) -> np.ndarray:
    """``candidates`` random sets of ``num_goals`` points on the radius-0.5 sphere in R^dims.

    Returns (candidates, K, m). Exposed so tests can check that :func:`goal_positions` picks
    the best of exactly these sets.
    """
    if num_goals < 1 or dims < 1 or candidates < 1:
        raise ValueError(
            f"goal_candidates: need num_goals, dims, candidates >= 1, got "
            f"{num_goals}, {dims}, {candidates}"
        )
    rng = np.random.default_rng(seed)
    pts = rng.standard_normal((candidates, num_goals, dims))
    norms = np.linalg.norm(pts, axis=-1, keepdims=True)
    norms[norms == 0] = 1.0  # probability zero, but never divide by zero
    return 0.5 * pts / norms


def min_pairwise_distance(points: np.ndarray) -> np.ndarray:
    """Smallest distance between two different points, over the last two axes (..., K, m).

    Returns ``inf`` for a single point, so K = 1 is well defined.
    """
    p = np.asarray(points, dtype=np.float64)
    k = p.shape[-2]
    if k < 2:
        return np.full(p.shape[:-2], np.inf)
    d = np.linalg.norm(p[..., :, None, :] - p[..., None, :, :], axis=-1)
    d[..., np.arange(k), np.arange(k)] = np.inf
    return d.min(axis=(-1, -2))


def goal_positions(num_goals: int, dims: int, seed: int, candidates: int = 1000) -> np.ndarray:
    """Appendix B.4.1: of ``candidates`` random goal sets keep the one with the largest
    minimum pairwise distance. Returns (K, m) float64; same seed, same goals."""
    sets = goal_candidates(num_goals, dims, seed, candidates)
    return sets[int(np.argmax(min_pairwise_distance(sets)))]


def optimal_position(goals: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted barycentre sum_k w_k g_k, the minimiser of sum_k w_k ||x - g_k||^2 (App. C).

    ``goals`` is (K, m); ``w`` is (K,) or (N, K); returns (m,) or (N, m).
    """
    g = np.asarray(goals, dtype=np.float64)
    return check_simplex(w, g.shape[0]) @ g


@dataclass(frozen=True)
class NavConfig:
    """Parameters of the navigation task (defaults: the paper's 5-D task with 3 goals)."""

    dims: int = 5
    """m, the dimension of the space (Section 4.1.2: 5)."""
    num_goals: int = 3
    """K, goals and so sub-rewards (Figure 2: 2 to 8)."""
    max_steps: int = 150
    """Steps per episode before truncation."""
    strides: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3)
    """Step lengths of the stride action. 0.3 crosses to any goal (0.5 from the origin) in a
    handful of steps; the finest, 0.01, settles within 0.005 per axis of the barycentre."""
    start_half_width: float = 0.05
    """Start positions are uniform in the cube [-h, h]^m around the origin."""
    goal_seed: int = 0
    """Seed of the goal placement (B.4.1: the most spread of ``goal_candidates`` draws)."""
    goal_candidates: int = 1000
    """Random goal sets drawn to pick the most spread one from (B.4.1: 1000)."""

    def __post_init__(self) -> None:
        for name in ("dims", "num_goals", "max_steps", "goal_candidates"):
            positive_int("NavConfig", name, getattr(self, name))
        if not isinstance(self.goal_seed, (int, np.integer)) or isinstance(self.goal_seed, bool):
            raise ValueError(f"NavConfig.goal_seed must be an integer, got {self.goal_seed!r}")
        strides = np.asarray(self.strides, dtype=np.float64)
        if strides.ndim != 1 or strides.size < 1:
            raise ValueError(f"NavConfig.strides must be a non-empty tuple, got {self.strides!r}")
        if not np.all(np.isfinite(strides)) or np.any(strides <= 0) or np.any(strides > 1):
            raise ValueError(f"NavConfig.strides must lie in (0, 1], got {self.strides!r}")
        h = self.start_half_width
        if not np.isfinite(h) or not 0.0 <= h <= 0.5:
            raise ValueError(f"NavConfig.start_half_width must lie in [0, 0.5], got {h!r}")
        object.__setattr__(self, "strides", tuple(float(s) for s in strides))

    @property
    def action_nvec(self) -> np.ndarray:
        """MultiDiscrete sizes: direction (2m), stride, nuisance (2)."""
        return np.array([2 * self.dims, len(self.strides), 2], dtype=np.int64)

    @property
    def observation_size(self) -> int:
        return self.dims * (1 + self.num_goals)

    def goals(self) -> np.ndarray:
        return goal_positions(self.num_goals, self.dims, self.goal_seed, self.goal_candidates)


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def splitmix64(x: np.ndarray) -> np.ndarray:
    """Vectorised splitmix64 finaliser: a good 64-bit hash of each uint64 element."""
    with np.errstate(over="ignore"):
        z = x.astype(np.uint64) + _GOLDEN
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def hashed_uniforms(keys: np.ndarray, counters: np.ndarray) -> np.ndarray:
    """Uniforms in (0, 1), one per (row key, counter): ``keys`` (R,) uint64 and ``counters``
    (R, M) or (M,) uint64 give (R, M), each a hash of its own key and counter alone (the
    keyed action noise of IRL's rollouts and bots)."""
    with np.errstate(over="ignore"):
        bits = splitmix64(keys[:, None] + splitmix64(counters))
    return ((bits >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / (1 << 53))


SeedLike = int | np.random.SeedSequence | Sequence[np.random.SeedSequence] | None


def env_seeds(seed: SeedLike, num_envs: int) -> list[np.random.SeedSequence]:
    """Per-task seed sequences: ``SeedSequence(seed).spawn(num_envs)``, or the given list."""
    if isinstance(seed, Sequence) and not isinstance(seed, (str, bytes)):
        seqs = list(seed)
        if len(seqs) != num_envs or not all(isinstance(s, np.random.SeedSequence) for s in seqs):
            raise ValueError(f"seed: expected {num_envs} SeedSequence objects, got {seed!r}")
        return seqs
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return root.spawn(num_envs)


class VectorNavigation:
    """``num_envs`` navigation tasks stepped together (the BatchedEnv protocol).

    Observation row: [agent position (m), goal positions (K*m)] float32; w is not included.
    Action row: (direction = axis*2 + sign with sign 0 -> +, 1 -> -, stride index, nuisance).
    Episodes are truncated after ``max_steps`` and reset automatically; every row is always
    active, never terminated, and every action is always allowed.
    """

    def __init__(self, num_envs: int, config: NavConfig | None = None, seed: SeedLike = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise ValueError(f"num_envs must be an integer, got {num_envs!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.config = config if config is not None else NavConfig()
        c = self.config
        self.metadata = {"autoreset_mode": AUTORESET_MODE}
        self.num_agents = self.num_slots = int(num_envs)
        self.agents_per_slot = 1
        self.observation_size = c.observation_size
        self.action_nvec = c.action_nvec
        self.subreward_names = tuple(f"goal_{k}" for k in range(c.num_goals))
        self.observation_names = tuple(f"x_{j}" for j in range(c.dims)) + tuple(
            f"goal_{k}_x_{j}" for k in range(c.num_goals) for j in range(c.dims)
        )
        self.goals = c.goals()
        self._strides = np.asarray(c.strides, dtype=np.float64)
        self.weights = np.full((num_envs, c.num_goals), 1.0 / c.num_goals)
        self._keys = self._keys_from(seed)
        self._episode = np.full(num_envs, -1, dtype=np.int64)
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._pos = np.zeros((num_envs, c.dims))
        self._obs = np.empty((num_envs, self.observation_size), dtype=np.float32)
        self._obs[:, c.dims :] = self.goals.reshape(-1).astype(np.float32)
        self._rows = np.arange(num_envs)
        self._started = False

    def _keys_from(self, seed: SeedLike) -> np.ndarray:
        seqs = env_seeds(seed, self.num_agents)
        return np.array([s.generate_state(1, dtype=np.uint64)[0] for s in seqs], np.uint64)

    def _start_positions(self, rows: np.ndarray) -> np.ndarray:
        """Uniform start in [-h, h]^m, a pure function of (task key, episode index)."""
        m = self.config.dims
        counter = self._episode[rows, None].astype(np.uint64) * np.uint64(m) + np.arange(
            m, dtype=np.uint64
        )
        with np.errstate(over="ignore"):
            h = splitmix64(self._keys[rows, None] + splitmix64(counter))
        u = (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))
        return (2.0 * u - 1.0) * self.config.start_half_width

    def _begin_episodes(self, rows: np.ndarray) -> None:
        self._episode[rows] += 1
        self._t[rows] = 0
        self._pos[rows] = self._start_positions(rows)

    def _write_obs(self) -> np.ndarray:
        self._obs[:, : self.config.dims] = self._pos
        return self._obs.copy()

    def reset(self, seed: SeedLike = None) -> np.ndarray:
        """Start a new episode in every task. A seed re-seeds every task (``spawn``);
        without one each task continues its own stream with its next episode."""
        if seed is not None:
            self._keys = self._keys_from(seed)
            self._episode[:] = -1
        self._begin_episodes(self._rows)
        self._started = True
        return self._write_obs()

    def _validate_actions(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        expected = (self.num_agents, len(self.action_nvec))
        if a.shape != expected:
            raise ValueError(f"actions: expected shape {expected}, got {a.shape}")
        if a.dtype == np.bool_ or not (
            np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)
        ):
            raise ValueError(f"actions: expected an integer array, got dtype {a.dtype}")
        if np.issubdtype(a.dtype, np.floating):
            if not np.all(np.isfinite(a)):
                raise ValueError("actions: contain NaN or infinite values")
            if not np.all(a == np.round(a)):
                raise ValueError("actions: float actions must hold whole numbers")
        bad = (a < 0) | (a >= self.action_nvec)
        if np.any(bad):
            row, col = np.argwhere(bad)[0]
            raise ValueError(
                f"actions: component {col} of row {row} is {a[row, col]}, "
                f"outside [0, {self.action_nvec[col]})"
            )
        return a.astype(np.int64)

    def step(self, actions: np.ndarray) -> StepBatch:
        """Move every agent one stride; truncate and auto-reset rows at ``max_steps``."""
        if not self._started:
            raise RuntimeError("VectorNavigation.step called before reset")
        a = self._validate_actions(actions)  # raises before any state changes
        axis, sign = a[:, 0] // 2, 1.0 - 2.0 * (a[:, 0] % 2)
        self._pos[self._rows, axis] += sign * self._strides[a[:, 1]]
        np.clip(self._pos, -POSITION_BOUND, POSITION_BOUND, out=self._pos)
        diff = self._pos[:, None, :] - self.goals[None, :, :]
        phi = -np.einsum("nkm,nkm->nk", diff, diff)
        rewards = np.einsum("nk,nk->n", phi, self.weights)
        self._t += 1
        truncated = self._t >= self.config.max_steps
        final_obs = None
        if truncated.any():
            final_obs = self._write_obs()
            self._begin_episodes(np.flatnonzero(truncated))
        n = self.num_agents
        return StepBatch(
            obs=self._write_obs(), final_obs=final_obs,
            subrewards=phi.astype(np.float32),
            rewards=rewards.astype(np.float32),
            terminated=np.zeros(n, dtype=bool),
            truncated=truncated,
            active=np.ones(n, dtype=bool),
            episode_start=truncated.copy(),
            action_mask=self.action_mask(),
        )

    def set_weights(self, weights: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Set reward weights for ``rows`` (all if None); (K,) broadcasts to every row."""
        w = check_simplex(weights, self.config.num_goals)
        idx = self._rows if rows is None else self._rows[np.asarray(rows)]
        self.weights[idx] = w

    def action_mask(self) -> np.ndarray:
        return np.ones((self.num_agents, int(self.action_nvec.sum())), dtype=bool)

    def config_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-able dict, tagged ``"env": "VectorNavigation"``."""
        body = {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self.config).items()}
        return {"env": type(self).__name__, **body}

    def state_dict(self) -> dict[str, Any]:
        """Everything that determines future episodes (for trainer checkpoints)."""
        return {
            "keys": self._keys.copy(),
            "episode": self._episode.copy(),
            "t": self._t.copy(),
            "pos": self._pos.copy(),
            "weights": self.weights.copy(),
            "started": self._started,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if np.shape(state["pos"]) != self._pos.shape:
            raise ValueError(
                f"state for {np.shape(state['pos'])} positions, env has {self._pos.shape}"
            )
        self._keys = np.asarray(state["keys"], dtype=np.uint64).copy()
        self._episode = np.asarray(state["episode"], dtype=np.int64).copy()
        self._t = np.asarray(state["t"], dtype=np.int64).copy()
        self._pos = np.asarray(state["pos"], dtype=np.float64).copy()
        self.weights = np.asarray(state["weights"], dtype=np.float64).copy()
        self._started = bool(state["started"])
        self._write_obs()


class NavigationEnv(gym.Env):
    """## Description

    m-dimensional navigation with K goals (Tanskanen et al., Section 4.1.2). The agent moves
    along one axis per step; each goal gives a proximity sub-reward and the reward weights w
    (a point on the simplex, part of the state) say how much the user cares about each goal.
    The best place to be is the weighted barycentre ``sum_k w_k g_k``. This is a single-task
    view of :class:`VectorNavigation`; use that class for thousands of tasks at once.

    ## Action Space

    ``MultiDiscrete([2m, len(strides), 2])``: direction ``axis*2 + sign`` (sign 0 moves +,
    1 moves -), stride index into ``config.strides`` (default 0.01, 0.03, 0.1, 0.3) and a
    nuisance component with no effect. Positions are clipped to [-1, 1]^m.

    ## Observation Space

    ``Box(-1, 1, (m + K*m + K,), float32)``: agent position (m), goal positions (K*m, fixed;
    goals lie on the radius-0.5 sphere, maximally spread per Appendix B.4.1) and w (K).

    ## Rewards

    Sub-rewards ``r_k = -||x_{t+1} - g_k||^2`` (in ``info["subrewards"]``); reward ``w . r``.

    ## Starting State

    Position uniform in ``[-h, h]^m`` with ``h = config.start_half_width`` (default 0.05).

    ## Episode End

    Never terminated; truncated after ``config.max_steps`` steps (default 150).

    ## Arguments

    ``NavigationEnv(config=NavConfig(), weights=None)``; ``weights`` defaults to uniform and
    can be changed per episode with ``reset(options={"weights": w})``.

    ## Version History

    * v0: first version (goals seeded by ``config.goal_seed``, splitmix64 start positions).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, config: NavConfig | None = None, weights: np.ndarray | None = None):
        self.config = config if config is not None else NavConfig()
        self._vec = VectorNavigation(1, self.config, seed=None)
        if weights is not None:
            self._vec.set_weights(weights)
        k, d = self.config.num_goals, self.config.observation_size
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(d + k,), dtype=np.float32)
        self.action_space = gym.spaces.MultiDiscrete(self.config.action_nvec, dtype=np.int64)
        self.subreward_names = self._vec.subreward_names
        self.observation_names = self._vec.observation_names + tuple(f"w_{k}" for k in range(k))
        self.goals = self._vec.goals
        self._pending_obs: np.ndarray | None = None  # first obs of an auto-reset episode

    @property
    def weights(self) -> np.ndarray:
        return self._vec.weights[0].copy()

    def _full_obs(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self._vec.weights[0].astype(np.float32)])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and options.get("weights") is not None:
            self._vec.set_weights(options["weights"])
        if seed is not None:
            obs = self._vec.reset(seed)
        elif self._pending_obs is not None:  # the vector env already began the next episode
            obs = self._pending_obs
        else:
            obs = self._vec.reset(None)
        self._pending_obs = None
        return self._full_obs(obs[0]), {"weights": self.weights}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action)
        if a.shape != (len(self.config.action_nvec),):
            raise ValueError(
                f"action: expected shape ({len(self.config.action_nvec)},), got {a.shape}"
            )
        batch = self._vec.step(a[None])
        truncated = bool(batch.truncated[0])
        # Before auto-reset: Gymnasium wants the final state.
        obs = (batch.obs if batch.final_obs is None else batch.final_obs)[0]
        # The vector env already reset a truncated task; keep its obs for the next reset().
        self._pending_obs = batch.obs.copy() if truncated else None
        info = {"subrewards": batch.subrewards[0].copy(), "weights": self.weights}
        return self._full_obs(obs), float(batch.rewards[0]), False, truncated, info
