"""Where everything sits in the batch arrays, and what every unit sees of every entity.

An arena has 8 entities: its 6 units (0-2 home team, 3-5 away team) and the two statues (6
home, 7 away). Per-unit arrays are (A, U), per-entity arrays (A, E), pairwise ones (A, U, E).

The rules gather "the value of my focus" or "of my cast's target" many times a step. Numpy's
multi-dimensional fancy indexing costs several microseconds a call whatever the size, while a
1-D gather on a flattened array costs well under one, so every gather here goes through flat
indices built once per batch size (``unit_base``, ``arena_base``).
"""

from __future__ import annotations

import functools
from typing import Protocol

import numpy as np

U = 6  # units per arena
E = 8  # entities per arena: 6 units + 2 statues
NO_TARGET = -1
TEAM_OF_ENTITY = np.array([0, 0, 0, 1, 1, 1, 0, 1])
# Observation slot order per unit: own statue, friend 1, friend 2, enemy statue, enemies 1-3.
# Focus choice f in 1..7 targets OBS_ENTITIES[u, f - 1] (the paper's a5 and Derk's focus).
OBS_ENTITIES = np.array([
    [6, 1, 2, 7, 3, 4, 5],
    [6, 0, 2, 7, 3, 4, 5],
    [6, 0, 1, 7, 3, 4, 5],
    [7, 4, 5, 6, 0, 1, 2],
    [7, 3, 5, 6, 0, 1, 2],
    [7, 3, 4, 6, 0, 1, 2],
])
IS_ENEMY = TEAM_OF_ENTITY[None, :] != TEAM_OF_ENTITY[:U, None]  # (U, E)
IS_FRIEND_UNIT = (~IS_ENEMY) & (np.arange(E)[None, :] < U) & ~np.eye(U, E, dtype=bool)
IS_ENEMY_UNIT = IS_ENEMY & (np.arange(E)[None, :] < U)
NOT_SELF = ~np.eye(U, E, dtype=bool)
# Flat (unit, entity) index of each unit's 7 observation slots, and of its 3 enemy units.
SLOT_PAIRS = (np.arange(U)[:, None] * E + OBS_ENTITIES).ravel()
ENEMY_PAIRS = (np.arange(U)[:, None] * E + OBS_ENTITIES[:, 4:7]).ravel()
# Flat (unit, entity) offsets of each unit's row, for gathers from the (U, E) tables above.
UNIT_ROW_OFFSET = (np.arange(U) * E)[None, :]


def _with_no_target(table: np.ndarray) -> np.ndarray:
    """A (U, E) table with a False column 0 for NO_TARGET in front, flattened: read it at
    ``FOCUS_ROW + focus`` for any focus, NO_TARGET included, in one gather."""
    return np.concatenate([np.zeros((U, 1), bool), table], axis=1).ravel()


FOCUS_ROW = (np.arange(U) * (1 + E) + 1)[None, :]
FOCUS_IS_ENEMY = _with_no_target(IS_ENEMY)  # an enemy unit or the enemy statue
FOCUS_IS_NOT_ENEMY = _with_no_target(~IS_ENEMY)  # a teammate or the own statue
FOCUS_IS_ENEMY_UNIT = _with_no_target(IS_ENEMY_UNIT)
FOCUS_IS_FRIEND_UNIT = _with_no_target(IS_FRIEND_UNIT)


def _frozen(x: np.ndarray) -> np.ndarray:
    x.flags.writeable = False
    return x


@functools.cache
def unit_base(num_arenas: int, width: int = E) -> np.ndarray:
    """(A, U): flat index of element 0 of each (arena, unit) row of an (A, U, width) array."""
    return _frozen((np.arange(num_arenas * U) * width).reshape(num_arenas, U))


@functools.cache
def arena_base(num_arenas: int, width: int) -> np.ndarray:
    """(A, 1): flat index of element 0 of each arena's row of an (A, width) array."""
    return _frozen((np.arange(num_arenas) * width)[:, None])


def _pairs_of_every_arena(num_arenas: int, pairs: np.ndarray, width: int) -> np.ndarray:
    return _frozen(np.arange(num_arenas)[:, None] * width + pairs[None, :])


@functools.cache
def slot_pairs(num_arenas: int) -> np.ndarray:
    """(A, 42): flat indices into an (A, U, E) array of each unit's 7 observation slots."""
    return _pairs_of_every_arena(num_arenas, SLOT_PAIRS, U * E)


@functools.cache
def slot_entities(num_arenas: int) -> np.ndarray:
    """(A, 42): flat indices into an (A, E) array of the entity in each unit's 7 slots."""
    return _pairs_of_every_arena(num_arenas, OBS_ENTITIES.ravel(), E)


@functools.cache
def focus_base(num_arenas: int) -> np.ndarray:
    """(A, U): where each (arena, unit) row of an (A, U, 1 + E) focus table starts, plus one,
    so that adding an entity index (or NO_TARGET, -1) finds its column."""
    return _frozen(unit_base(num_arenas, 1 + E) + 1)


@functools.cache
def focus_slot_pairs(num_arenas: int) -> np.ndarray:
    """(A, 42): flat indices into an (A, U, 1 + E) focus table of each unit's 7 slots."""
    pairs = (np.arange(U)[:, None] * (1 + E) + 1 + OBS_ENTITIES).ravel()
    return _pairs_of_every_arena(num_arenas, pairs, U * (1 + E))


@functools.cache
def enemy_pairs(num_arenas: int) -> np.ndarray:
    """(A, 18): flat indices into an (A, U, E) array of each unit's 3 enemy units."""
    return _pairs_of_every_arena(num_arenas, ENEMY_PAIRS, U * E)


@functools.cache
def enemy_entities(num_arenas: int) -> np.ndarray:
    """(A, 18): flat indices into an (A, E) array of each unit's 3 enemy units."""
    return _pairs_of_every_arena(num_arenas, OBS_ENTITIES[:, 4:7].ravel(), E)


def entity_index(index: np.ndarray) -> np.ndarray:
    """(A, U) flat indices into an (A, U, E) array at entity ``index``; NO_TARGET reads 0."""
    return unit_base(index.shape[0]) + np.maximum(index, 0)


def pick(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """values (A, X) gathered at index (A, U) along X; negative indices read element 0."""
    a, width = values.shape
    return values.reshape(-1)[arena_base(a, width) + np.maximum(index, 0)]


class Geometry:
    """Where every entity is seen from every unit: distances, signed bearings, directions.

    The four quantities live in one (4, A, U, E) array, made in one pass, and :meth:`at`
    gathers all of them at each unit's focus.
    """

    __slots__ = ("rel",)

    def __init__(self, rel: np.ndarray) -> None:
        self.rel = rel  # (4, A, U, E): distance, bearing, dx, dy

    @property
    def dist(self) -> np.ndarray:
        """(A, U, E) centre-to-centre distance."""
        return self.rel[0]

    @property
    def bearing(self) -> np.ndarray:
        """(A, U, E) angle of the entity relative to the unit's facing, in [-pi, pi)."""
        return self.rel[1]

    @property
    def dx(self) -> np.ndarray:
        """(A, U, E) x of the unit vector from unit to entity."""
        return self.rel[2]

    @property
    def dy(self) -> np.ndarray:
        """(A, U, E) its y."""
        return self.rel[3]

    def at(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Distance, bearing, dx, dy (each (A, U)) of entity ``index`` (A, U) seen by each
        unit; NO_TARGET reads entity 0, so callers mask those rows. Four 1-D gathers: one
        ``np.take(..., axis=1)`` costs more than all of them."""
        flat, i = self.rel.reshape(4, -1), entity_index(index)
        return flat[0][i], flat[1][i], flat[2][i], flat[3][i]


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Angles ``x`` with ``|x| < 3 pi`` (a difference or sum of two angles in [-pi, pi]) mapped
    to [-pi, pi), exactly as ``(x + pi) % (2 pi) - pi`` does: within that range the remainder
    is a single shift by 2 pi, which is exact, and two masked shifts cost half a float modulo.
    """
    y = x + np.pi
    y -= _TWO_PI * (y >= _TWO_PI)
    y += _TWO_PI * (y < 0.0)
    y -= np.pi
    return y


_TWO_PI = 2 * np.pi


class Placed(Protocol):
    """What :func:`geometry` reads of an :class:`arena.state.ArenaState`."""

    pos: np.ndarray  # (A, E, 2)
    heading: np.ndarray  # (A, U)


def geometry(state: Placed) -> Geometry:
    """Geometry of the entities at ``state.pos`` seen by units facing ``state.heading``."""
    pos, heading = state.pos, state.heading
    x, y = pos[..., 0], pos[..., 1]
    rel = np.empty((4, pos.shape[0], U, E))
    rx = np.subtract(x[:, None, :], x[:, :U, None], out=rel[2])
    ry = np.subtract(y[:, None, :], y[:, :U, None], out=rel[3])
    dist = np.sqrt(rx * rx + ry * ry, out=rel[0])
    bearing = np.subtract(np.arctan2(ry, rx), heading[:, :, None], out=rel[1])
    rel[1] = wrap_angle(bearing)
    inv = 1.0 / np.maximum(dist, 1e-9)
    rx *= inv
    ry *= inv
    return Geometry(rel)
