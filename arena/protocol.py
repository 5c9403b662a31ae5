"""The array interface shared by every batched environment of the toolkit.

The battle arena (:class:`arena.VectorArena`) and the navigation task
(:class:`arena.navigation.VectorNavigation`) both speak it, so the contextual PPO
trainer, the IRL rollouts and the recorders are written once against it.

A batched environment holds ``num_agents`` rows (one row per controllable agent
slot, e.g. ``num_arenas * 6`` units). Every row has reward weights ``w`` on the
simplex over ``subreward_names``; the environment computes the sub-reward vector
``phi`` and the scalar reward ``w . phi``. Observations do *not* include ``w``:
a :class:`Policy` is a function ``(obs, w, mask) -> actions`` and appends ``w`` itself.

Rows are grouped into ``num_slots`` independent episode streams ("slots": an arena of six
units, a navigation task) of ``agents_per_slot`` rows each, row ``r`` in slot
``r // agents_per_slot``. ``reset(seed)`` takes an int or one ``np.random.SeedSequence`` per
slot, and a slot's episodes depend only on its own seed: that is what lets a population be
split into shards that reproduce the whole-population run. An env may also offer
``reset_slots(slots, seeds) -> (obs, mask)``: a new episode in some slots only, slot
``slots[i]`` seeded by ``seeds[i]`` exactly as ``reset`` would seed it, the others playing
on; it returns the observations and action masks of those slots' rows (the arena and
MOGymnasiumBatch offer it;
:mod:`irl.episode_queue` refills a slot with it as soon as the learner's episode ends).

Actions are MultiDiscrete by default: (N, A) int64, component ``a`` in ``[0, action_nvec[a])``.
An env with continuous actions has an ``action_box`` (:class:`ActionBox`) instead: actions
are (N, A) floats, ``action_nvec`` is empty and the mask has no columns; an action outside
the box is clipped to it, as a Gaussian policy's samples may fall outside
(:func:`action_box` reads the attribute, None for a discrete env).

Auto-reset: when an episode ends, the rows of that episode are reset inside the
same ``step`` call. The returned ``obs`` is then the first observation of the new
episode and ``episode_start`` is ``True`` for those rows; ``subrewards``,
``rewards``, ``terminated`` and ``truncated`` still describe the step that ended
the old episode, and ``final_obs`` holds the observation each row's ended episode finished
on (Gymnasium's same-step auto-reset, declared as ``metadata["autoreset_mode"]``). The
caller may give the new episode new weights with
``set_weights(w, rows)`` before the next ``step``.

Rows that are not acting (a dead unit waiting for the end of its arena's
episode) have ``active == False``: their action was ignored, and their
sub-rewards are zero. ``active`` tells whether the row acted in *this* step, so a
trainer keeps exactly the transitions where it is ``True``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium.vector import AutoresetMode

AUTORESET_MODE = AutoresetMode.SAME_STEP
"""How every batched env of the toolkit resets (see the module docstring)."""


@dataclass(frozen=True, eq=False)
class ActionBox:
    """Continuous actions: component ``a`` lies in ``[low[a], high[a]]`` (finite bounds)."""

    low: np.ndarray  # (A,) float64
    high: np.ndarray  # (A,) float64

    def __post_init__(self) -> None:
        low = np.asarray(self.low, np.float64).reshape(-1)
        high = np.asarray(self.high, np.float64).reshape(-1)
        if low.shape != high.shape or not low.size:
            raise ValueError(f"ActionBox: expected low and high of one non-empty shape, got "
                             f"{low.shape} and {high.shape}")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(f"ActionBox: expected finite bounds with high > low, got low "
                             f"{low.tolist()}, high {high.tolist()}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @property
    def dim(self) -> int:
        return int(self.low.size)

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, ActionBox) and np.array_equal(self.low, other.low)
                and np.array_equal(self.high, other.high))

    def __str__(self) -> str:
        return "box " + " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(self.low, self.high,
                                                                         strict=True))

    def to_dict(self) -> dict[str, list[float]]:
        return {"low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActionBox:
        return cls(np.asarray(d["low"], np.float64), np.asarray(d["high"], np.float64))

    def clip(self, actions: np.ndarray) -> np.ndarray:
        return np.clip(actions, self.low, self.high)


def action_box(env_or_policy: Any) -> ActionBox | None:
    """The :class:`ActionBox` of an env or policy with continuous actions, else None."""
    return getattr(env_or_policy, "action_box", None)


def action_width(env_or_policy: Any) -> int:
    """A: the length of an action row (components, or dimensions of the box)."""
    box = action_box(env_or_policy)
    return box.dim if box is not None else len(env_or_policy.action_nvec)


class Policy(Protocol):
    """The toolkit's one policy shape, over a batch of rows.

    ``obs`` (n, D) float32, ``w`` (n, K) reward weights, ``mask`` (n, sum(action_nvec)) bool
    of allowed choices or None when everything is allowed -> actions (n, A) int64 (floats in
    the env's :class:`ActionBox` for continuous actions). Bots, frozen learners and trained
    policies all have it, so they mix per row.
    """

    def __call__(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None
                 ) -> np.ndarray: ...


@dataclass(frozen=True)
class StepBatch:
    """What one ``step`` of a batched environment returns (arrays over rows)."""

    obs: np.ndarray  # (N, D) float32, next observation (first of a new episode after a reset)
    subrewards: np.ndarray  # (N, K) float32, phi of the step just taken
    rewards: np.ndarray  # (N,) float32, w . phi with the weights the step was taken under
    terminated: np.ndarray  # (N,) bool, the row's agent reached a terminal state (death)
    truncated: np.ndarray  # (N,) bool, the episode hit its time limit
    active: np.ndarray  # (N,) bool, the row acted in this step
    episode_start: np.ndarray  # (N,) bool, obs is the first observation of a new episode
    action_mask: np.ndarray  # (N, sum(action_nvec)) bool, allowed choices for the next step
    final_obs: np.ndarray | None = None  # (N, D) last observation of each row's episode
    # before an auto-reset (equal to obs for rows not reset); None when no episode ended
    info: Mapping[str, Any] = field(default_factory=dict)  # engine-specific extras, named in
    # the engine's docstring (the arena: "events", and "final_state" when an episode ended)


@runtime_checkable
class BatchedEnv(Protocol):
    """A batch of environments with numpy arrays in and out (see module docstring)."""

    metadata: dict[str, Any]  # includes "autoreset_mode": AUTORESET_MODE
    num_agents: int  # N rows
    num_slots: int  # independent episode streams
    agents_per_slot: int  # rows per slot (N = num_slots * agents_per_slot)
    observation_size: int
    observation_names: tuple[str, ...]  # (D,)
    action_nvec: np.ndarray  # (A,) int64, sizes of the MultiDiscrete action components
    subreward_names: tuple[str, ...]
    weights: np.ndarray  # (N, K) float64, current reward weights of every row

    def reset(self, seed: int | list[np.random.SeedSequence] | None = None) -> np.ndarray:
        """Reset every episode (slot j seeded by ``seed[j]`` when given a list); return the
        observations (N, D) float32."""
        ...

    def config_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-able dict, tagged ``"env": <engine class name>``."""
        ...

    def step(self, actions: np.ndarray) -> StepBatch:
        """Apply actions (N, A) int64 to every row and advance one step."""
        ...

    def set_weights(self, weights: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Set the reward weights of ``rows`` (all rows if None); each row on the simplex."""
        ...

    def action_mask(self) -> np.ndarray:
        """Allowed choices for the next step, (N, sum(action_nvec)) bool."""
        ...


def check_slot_seeds(slots: np.ndarray, seeds: Any, num_slots: int) -> np.ndarray:
    """``reset_slots``' arguments checked: the slot indices as int64, or ValueError naming a
    slot out of range or seeds that are not one SeedSequence per slot."""
    idx = np.asarray(slots, np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= num_slots):
        raise ValueError(f"slots: expected indices in [0, {num_slots}), got {idx}")
    if len(seeds) != idx.size or not all(isinstance(q, np.random.SeedSequence) for q in seeds):
        raise ValueError(f"seeds: expected {idx.size} SeedSequences, one per slot")
    return idx


def check_simplex(weights: np.ndarray, num_subrewards: int, what: str = "weights") -> np.ndarray:
    """Validate reward weights of shape (..., K): finite, non-negative, summing to 1.

    Returns them as float64; raises ValueError naming what was wrong otherwise.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.shape[-1:] != (num_subrewards,):
        raise ValueError(
            f"{what}: expected {num_subrewards} values per row (one per sub-reward), "
            f"got shape {w.shape}"
        )
    if not np.all(np.isfinite(w)):
        raise ValueError(f"{what}: expected finite values, got {w.tolist()}")
    if np.any(w < 0):
        raise ValueError(f"{what}: expected non-negative values, got {w.tolist()}")
    sums = w.sum(axis=-1)
    if not np.allclose(sums, 1.0, atol=1e-6):
        raise ValueError(
            f"{what}: expected values summing to 1, got sums {np.atleast_1d(sums).tolist()}"
        )
    return w
