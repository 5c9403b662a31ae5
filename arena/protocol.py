"""The array interface shared by every batched environment of the toolkit.

The battle arena (:class:`arena.VectorArena`) and the navigation task
(:class:`arena.navigation.VectorNavigation`) both speak it, so the contextual PPO
trainer, the IRL rollouts and the recorders are written once against it.

A batched environment holds ``num_agents`` rows (one row per controllable agent
slot, e.g. ``num_arenas * 6`` units). Every row has reward weights ``w`` on the
simplex over ``subreward_names``; the environment computes the sub-reward vector
``phi`` and the scalar reward ``w . phi``. Observations do *not* include ``w``:
a policy is a function ``(obs, w) -> actions`` and appends ``w`` itself.

Auto-reset: when an episode ends, the rows of that episode are reset inside the
same ``step`` call. The returned ``obs`` is then the first observation of the new
episode and ``episode_start`` is ``True`` for those rows; ``subrewards``,
``rewards``, ``terminated`` and ``truncated`` still describe the step that ended
the old episode. The caller may give the new episode new weights with
``set_weights(w, rows)`` before the next ``step``.

Rows that are not acting (a dead unit waiting for the end of its arena's
episode) have ``active == False``: their action was ignored, and their
sub-rewards are zero. ``active`` tells whether the row acted in *this* step, so a
trainer keeps exactly the transitions where it is ``True``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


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


@runtime_checkable
class BatchedEnv(Protocol):
    """A batch of environments with numpy arrays in and out (see module docstring)."""

    num_agents: int
    observation_size: int
    action_nvec: np.ndarray  # (A,) int64, sizes of the MultiDiscrete action components
    subreward_names: tuple[str, ...]
    weights: np.ndarray  # (N, K) float64, current reward weights of every row

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every episode; return the observations (N, D) float32."""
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
