"""Bot policies for the battle arena, vectorised over every unit of a batch.

Every policy here is an :class:`arena.protocol.Policy`, ``(obs (n, 64), w (n, K), mask (n, 27)
or None) -> actions (n, 5) int64`` over the paper's MultiDiscrete action, so bots, frozen
learners and trained policies can be mixed per unit in self-play, IRL rollouts and recordings.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from arena import ACTION_NVEC, OBSERVATION_NAMES
from arena.actions import (
    CAST,
    CAST_MELEE,
    CAST_NONE,
    CHASE,
    CHASE_MOST,
    FOCUS,
    FOCUS_ENEMY1,
    MASK_OFFSETS,
    MOVE,
    MOVE_FULL_FORWARD,
    ROTATE,
    ROTATE_LEFT,
    ROTATE_NONE,
    ROTATE_RIGHT,
)
from arena.navigation import hashed_uniforms

_ENEMY_DIST = np.array([OBSERVATION_NAMES.index(f"Enemy{i}Distance") for i in (1, 2, 3)])
_ENEMY_ANGLE = _ENEMY_DIST + 1
_HAS_FOCUS = OBSERVATION_NAMES.index("HasFocus")
_FOCUS_ROT = OBSERVATION_NAMES.index("FocusRelativeRotation")


class HeuristicBot:
    """The paper's IRL bot: walk towards the nearest enemy and melee it when close (4.2.2).

    Each step it focuses the nearest living enemy unit, turns towards it, chases it with the
    strongest chase-focus and orders a melee strike while it is nearer than ``threshold``
    world units. It ignores ``w``.

    Args:
        threshold: melee distance in world units (2.0 = Talons' range).
        focus_range: the arena's observation distance scale (30).
    """

    def __init__(self, threshold: float = 2.0, focus_range: float = 30.0) -> None:
        if threshold <= 0:
            raise ValueError(f"threshold: expected a positive distance, got {threshold}")
        self.threshold = threshold / focus_range

    def __call__(self, obs: np.ndarray, w: np.ndarray | None = None,
                 mask: np.ndarray | None = None) -> np.ndarray:
        obs = np.asarray(obs)
        dist = obs[:, _ENEMY_DIST]
        nearest = np.argmin(dist, axis=1)
        rows = np.arange(len(obs))
        angle = obs[rows, _ENEMY_ANGLE[nearest]]
        acts = np.empty((len(obs), len(ACTION_NVEC)), np.int64)
        acts[:, MOVE] = MOVE_FULL_FORWARD
        # Turn towards the enemy until the focus (front half-plane only) can take over.
        acts[:, ROTATE] = np.where(angle > 0.05, ROTATE_LEFT,
                                   np.where(angle < -0.05, ROTATE_RIGHT, ROTATE_NONE))
        acts[:, CHASE] = CHASE_MOST
        acts[:, CAST] = np.where(dist[rows, nearest] < self.threshold, CAST_MELEE, CAST_NONE)
        acts[:, FOCUS] = FOCUS_ENEMY1 + nearest
        if mask is not None:  # never order a cast the arena would refuse anyway
            allowed = np.asarray(mask, bool)[rows, MASK_OFFSETS[CAST] + acts[:, CAST]]
            acts[:, CAST] = np.where(allowed, acts[:, CAST], CAST_NONE)
        return acts


class RandomBot:
    """Uniformly random actions (among the allowed ones when a mask is given), seeded.

    Called directly it draws from its own generator, so a row's actions depend on the batch
    it is in. A rollout that promises per-slot results (population IRL with shards) calls
    :meth:`for_rows` with each row's key and gets a bot whose noise is a hash of (row key,
    step, choice): a row then acts the same in any batch.
    """

    def __init__(self, seed: int | None = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray, w: np.ndarray | None = None,
                 mask: np.ndarray | None = None) -> np.ndarray:
        n = len(obs)
        return _gumbel_choice(self.rng.random((n, int(ACTION_NVEC.sum()))), mask)

    def for_rows(self, keys: np.ndarray) -> KeyedRandomBot:
        """The same bot for rows with these uint64 keys, one per row of every call."""
        return KeyedRandomBot(keys)


class KeyedRandomBot:
    """Uniformly random allowed actions with noise hashed from (row key, step, choice).
    Every row counts its own steps, so :meth:`restart` starts some rows afresh."""

    def __init__(self, keys: np.ndarray) -> None:
        self.keys = np.array(keys, np.uint64)
        self.steps = np.zeros(len(self.keys), np.uint64)

    def restart(self, rows: np.ndarray, keys: np.ndarray) -> None:
        """Rows ``rows`` (of this bot's) start an episode: new keys, step 0."""
        self.keys[rows] = keys
        self.steps[rows] = 0

    def __call__(self, obs: np.ndarray, w: np.ndarray | None = None,
                 mask: np.ndarray | None = None) -> np.ndarray:
        c = int(ACTION_NVEC.sum())
        counter = self.steps[:, None] * np.uint64(c) + np.arange(c, dtype=np.uint64)
        self.steps = self.steps + np.uint64(1)
        return _gumbel_choice(hashed_uniforms(self.keys, counter), mask)


def _gumbel_choice(noise: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Per component, the allowed choice with the largest uniform noise (a uniform pick)."""
    if mask is not None:
        noise = np.where(np.asarray(mask, bool), noise, -1.0)
    parts = np.split(noise, MASK_OFFSETS[1:], axis=1)
    return np.stack([p.argmax(axis=1) for p in parts], axis=1).astype(np.int64)


class FrozenPolicy:
    """A frozen copy of a contextual learner, acting on the ``w`` its rows were given.

    Self-play samples a new ``w`` for every bot at every episode start (Section 4.2.2); the
    trainer hands those weights in with the observations. ``refresh(module)`` copies the
    learner's current parameters in.
    """

    def __init__(self, module: torch.nn.Module, seed: int = 0, deterministic: bool = False
                 ) -> None:
        self.module = copy.deepcopy(module).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.deterministic = deterministic
        self.refreshes = 0

    def refresh(self, module: torch.nn.Module) -> None:
        self.module.load_state_dict(module.state_dict())
        self.refreshes += 1

    def __call__(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None
                 ) -> np.ndarray:
        return self.module.act(obs, w, mask, deterministic=self.deterministic,
                               generator=self.generator)


BOTS = {"heuristic": HeuristicBot, "random": RandomBot}
