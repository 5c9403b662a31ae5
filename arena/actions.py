"""Action formats of the arena: decoding, validation and the action mask.

``discrete`` is the paper's MultiDiscrete([5, 5, 5, 4, 8]) (Appendix B.5.2); ``hybrid`` is
Derk's own action: move in [-1, 1], rotate in [-1, 1], chase-focus in [0, 1], then the
casting slot (0 none, 1 arms/melee, 2 misc, 3 tail/heal) and the focus choice (0 keep, 1 own
statue, 2-3 teammates, 4 enemy statue, 5-7 enemies), passed as a float array of 5 columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arena.layout import U, focus_slot_pairs
from arena.situation import Situation
from arena.state import ArenaState

MOVE_CHOICES = np.array([-0.8, -0.4, 0.0, 0.4, 0.8])
ROTATE_CHOICES = np.array([-0.8, -0.4, 0.0, 0.4, 0.8])
CHASE_CHOICES = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
ACTION_NVEC = np.array([5, 5, 5, 4, 8], dtype=np.int64)
ACTION_COMPONENTS = ("move", "rotate", "chase_focus", "cast", "focus")
NUM_CAST, NUM_FOCUS = 4, 8
MOVE, ROTATE, CHASE, CAST, FOCUS = range(5)  # columns of an action row
# Where each component's choices start in a flat action mask (sum(ACTION_NVEC) columns).
MASK_OFFSETS = np.concatenate([[0], np.cumsum(ACTION_NVEC)[:-1]])

# The action vocabulary, named once. Choice indices of the discrete components:
MOVE_FULL_FORWARD = 4  # MOVE_CHOICES[4] = 0.8
ROTATE_LEFT, ROTATE_NONE, ROTATE_RIGHT = 4, 2, 0  # +0.8 turns counter-clockwise
CHASE_MOST = 4  # CHASE_CHOICES[4] = 0.9
# a4 (Appendix B.5.2): which slot to cast; a choice c > 0 uses slot c - 1.
CAST_NONE, CAST_MELEE, CAST_MISC, CAST_HEAL = 0, 1, 2, 3
# Derk's three item slots, as StepEvents.fired_slot and ArenaState.cast_slot name them.
SLOT_ARMS, SLOT_MISC, SLOT_TAIL = 0, 1, 2
MELEE_SLOT, HEAL_SLOT = CAST_MELEE - 1, CAST_HEAL - 1
# a5: 0 keep the focus, 1 own statue, 2-3 teammates, 4 enemy statue, 5-7 enemy units.
FOCUS_KEEP, FOCUS_OWN_STATUE, FOCUS_ENEMY_STATUE, FOCUS_ENEMY1 = 0, 1, 4, 5
_NVEC_U64 = ACTION_NVEC.astype(np.uint64)


@dataclass
class Commands:
    """Decoded per-unit commands, each (A, U)."""

    move: np.ndarray
    rotate: np.ndarray
    chase: np.ndarray
    cast: np.ndarray
    focus: np.ndarray


def validate(actions: object, num_rows: int, mode: str, names: list[str] | None = None
             ) -> np.ndarray:
    """Check an (N, 5) action array; raise ValueError naming the row (or agent) otherwise."""
    label = (lambda r: f"agent {names[r]!r}") if names else (lambda r: f"row {r}")
    arr = np.asarray(actions)
    if arr.shape != (num_rows, 5):
        raise ValueError(f"actions: expected shape ({num_rows}, 5), got {arr.shape}")
    if mode == "discrete":
        if arr.dtype.kind not in "iu":
            raise ValueError(
                f"actions: expected integers for MultiDiscrete{ACTION_NVEC.tolist()}, "
                f"got dtype {arr.dtype}"
            )
        arr = arr.astype(np.int64, copy=False)
        # One comparison finds both ends: a negative choice reads as a huge unsigned one.
        if (arr.view(np.uint64) >= _NVEC_U64).any():
            bad = (arr < 0) | (arr >= ACTION_NVEC[None, :])
            r, c = np.argwhere(bad)[0]
            raise ValueError(
                f"actions: {label(r)} component {ACTION_COMPONENTS[c]} = {arr[r, c]} is out of "
                f"range [0, {ACTION_NVEC[c] - 1}]"
            )
        return arr
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"actions: expected numbers for the hybrid action, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        r = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ValueError(f"actions: {label(r)} holds a non-finite value {arr[r].tolist()}")
    low = np.array([-1.0, -1.0, 0.0, 0, 0])
    high = np.array([1.0, 1.0, 1.0, NUM_CAST - 1, NUM_FOCUS - 1])
    bad = (arr < low) | (arr > high)
    bad[:, 3:] |= arr[:, 3:] != np.round(arr[:, 3:])
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(
            f"actions: {label(r)} component {ACTION_COMPONENTS[c]} = {arr[r, c]} is outside "
            f"[{low[c]}, {high[c]}]" + (" or not a whole number" if c >= 3 else "")
        )
    return arr


def decode(actions: np.ndarray, mode: str, num_arenas: int) -> Commands:
    """Validated (N, 5) actions to per-unit commands."""
    a = actions.reshape(num_arenas, U, 5)
    if mode == "discrete":
        return Commands(MOVE_CHOICES[a[..., 0]], ROTATE_CHOICES[a[..., 1]],
                        CHASE_CHOICES[a[..., 2]], a[..., 3], a[..., 4])
    return Commands(a[..., 0], a[..., 1], a[..., 2], a[..., 3].astype(np.int64),
                    a[..., 4].astype(np.int64))


def action_mask(state: ArenaState, sit: Situation) -> np.ndarray:
    """(A * U, 27) bool over the MultiDiscrete choices; the hybrid action uses the last 12.

    Movement choices are always allowed. A casting slot is allowed when it holds an item that
    is off cooldown and the unit is not busy (``sit.ready``); a focus choice when its target
    can be focused (``sit.can_focus``: both alive, within range, in front). "None" and
    "keep" are always allowed. A dead unit may only choose the first option of each component.
    """
    a = state.pos.shape[0]
    alive = state.alive[:, :U, None]
    mask = np.empty((a, U, int(ACTION_NVEC.sum())), bool)
    c, f = MASK_OFFSETS[CAST], MASK_OFFSETS[FOCUS]
    np.logical_or(alive, _FIRST_CHOICE[:c], out=mask[:, :, :c])  # moves: alive, or the first
    mask[:, :, c + CAST_NONE] = mask[:, :, f + FOCUS_KEEP] = True
    mask[:, :, c + 1:f] = sit.ready  # False if dead
    mask[:, :, f + 1:] = sit.can_focus.reshape(-1)[focus_slot_pairs(a)].reshape(a, U, 7)
    return mask.reshape(a * U, -1)


_FIRST_CHOICE = np.isin(np.arange(int(ACTION_NVEC.sum())), np.cumsum(ACTION_NVEC) - ACTION_NVEC)


def split_mask(flat: np.ndarray, mode: str = "discrete") -> tuple:
    """One row of the flat mask as Gymnasium's per-component tuple of int8 arrays, the form
    ``MultiDiscrete.sample(mask)`` (or, for the hybrid Tuple space, ``Tuple.sample``) takes."""
    parts = np.split(flat.astype(np.int8), np.cumsum(ACTION_NVEC)[:-1])
    return (None, parts[3], parts[4]) if mode == "hybrid" else tuple(parts)
