"""pymunk bodies and contacts for a batch of arenas; every game rule lives elsewhere.

Each arena has its own chipmunk space, rebuilt at every reset. That costs tens of
microseconds per episode and buys two properties the toolkit relies on: an arena's episode
depends only on its own seed (never on its neighbours in the batch or on how many arenas run),
and a reset carries no contact caches over from the previous episode, so the same seed gives
the same episode bit for bit. Velocities go in and positions come out through
``pymunk.batch``'s body iterators, so no Python loop touches individual bodies in the hot
path.

Everything calls chipmunk through pymunk's own cffi module (``pymunk._chipmunk``, pinned
with pymunk to 7.3.x). A reset makes the space, bodies and shapes with the C calls that
``pymunk.Space``, ``Body``, ``Circle`` and ``Segment`` make, in their order, without the
Python objects around them (six times faster: pymunk's constructors are Python). A step is
``cpSpaceStep`` and the batch iterators with one prepared struct per arena, writing straight
into numpy arrays; ``Space.step`` and ``pymunk.batch`` add Python bookkeeping this world never
needs (deferred adds and removes, post-step callbacks, a new struct per call). Either way the
C calls and their data are pymunk's, so the numbers are too: ``tests/test_physics.py`` holds
this world to the same one built and stepped through the public API
(:class:`arena.physics_reference.PublicPymunkWorld`), bit for bit.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from itertools import repeat

import numpy as np
import pymunk.batch as pb
from pymunk._chipmunk import ffi, lib

from arena.config import ArenaConfig

UNITS_PER_ARENA = 6
# Units never collide with anything once dead: they leave the field. (group, categories, mask)
_GHOST = (0, 0, 0)


def wall_corners(config: ArenaConfig) -> list[tuple[float, float]]:
    """The four walls' end points: thick walls just outside the field, so nothing tunnels
    through a 2-unit slab (radius ``WALL_RADIUS``)."""
    h = config.half_size + 1.0
    return [(-h, -h), (h, -h), (h, h), (-h, h)]


WALL_RADIUS = 1.0


def _build_space(config: ArenaConfig, unit_positions: np.ndarray
                 ) -> tuple[object, list[object], Callable[[], None]]:
    """A new space with the six units at ``unit_positions``, the statues and the walls; its
    cpSpace, the units' cpShapes and the function that frees them all.

    The calls are pymunk's: ``Space()``, its ``static_body`` (added at once),
    ``Body(1, inf)`` with its position set, ``Circle``/``Segment``, then ``space.add`` of
    units, unit shapes, statues and walls (bodies first). pymunk's defaults are the arena's
    (10 solver iterations, no friction, no bounce), so nothing else is set. A body's user
    data is its row in the batch iterators (the static body's 0, the units' 1-6) instead of
    pymunk's object handle; nothing in the simulation reads it."""
    space = lib.cpSpaceNew()
    static = lib.cpBodyNewStatic()
    lib.cpSpaceAddBody(space, static)
    bodies = []
    for i, xy in enumerate(unit_positions.tolist()):
        body = lib.cpBodyNew(1.0, float("inf"))
        lib.cpBodySetUserData(body, ffi.cast("void *", i + 1))
        lib.cpBodySetPosition(body, xy)
        bodies.append(body)
    units = [lib.cpCircleShapeNew(body, config.unit_radius, (0.0, 0.0)) for body in bodies]
    offset = config.statue_offset
    statues = [lib.cpCircleShapeNew(static, config.statue_radius, (sign * offset, sign * offset))
               for sign in (-1.0, 1.0)]  # fmt: skip
    corners = wall_corners(config)
    walls = [lib.cpSegmentShapeNew(static, corners[i], corners[(i + 1) % 4], WALL_RADIUS)
             for i in range(4)]  # fmt: skip
    for body in bodies:
        lib.cpSpaceAddBody(space, body)
    shapes = [*units, *statues, *walls]
    for shape in shapes:
        lib.cpSpaceAddShape(space, shape)

    def free() -> None:  # pymunk's order: out of the space, the space, then its members
        for shape in shapes:
            lib.cpSpaceRemoveShape(space, shape)
        for body in (*bodies, static):
            lib.cpSpaceRemoveBody(space, body)
        lib.cpSpaceFree(space)
        for shape in shapes:
            lib.cpShapeFree(shape)
        for body in (*bodies, static):
            lib.cpBodyFree(body)

    return space, units, free


class _Freer:
    """Frees an arena's space and its members when the arena drops it (a reset, or the
    world going away)."""

    __slots__ = ("free",)

    def __init__(self, free: Callable[[], None]) -> None:
        self.free = free

    def __del__(self) -> None:
        self.free()


_run = deque(maxlen=0).extend  # consumes an iterator in C, keeping nothing


class PhysicsWorld:
    """Rigid-body physics of ``num_arenas`` independent arenas (units, statues, walls)."""

    def __init__(self, num_arenas: int, config: ArenaConfig) -> None:
        self.config = config
        self.num_arenas = num_arenas
        self._cp: list[object] = [None] * num_arenas  # each arena's cpSpace
        self.shapes: list[list[object]] = [[] for _ in range(num_arenas)]  # units' cpShapes
        self._free: list[_Freer | None] = [None] * num_arenas
        # One row per body that pymunk.batch iterates: the 6 units, then the static body.
        self._velocity = np.zeros((num_arenas, UNITS_PER_ARENA + 1, 2), dtype=np.float64)
        # A spare row: chipmunk's array grows (realloc) when a push fills it, and this
        # memory is numpy's, so the 7 bodies' 14 floats must never fill it.
        self._positions = np.zeros((num_arenas, UNITS_PER_ARENA + 2, 2), dtype=np.float64)
        # Every arena's velocity and position arrays (pmFloatArray: num, max, arr) side by
        # side in one block, so one numpy write rewinds all their cursors (num) per step.
        self._arrays = ffi.new(f"pmFloatArray[{2 * num_arenas}]")
        fields = np.frombuffer(ffi.buffer(self._arrays), np.int32).reshape(2 * num_arenas, -1)
        self._cursors = fields[:, 0]
        # The iterators take an int array too; these fields use none.
        self._no_ints = ffi.gc(lib.pmIntArrayNew(0), lib.pmIntArrayFree)
        self._views, self._set_data, self._get_data = [], [], []  # keep the cffi views alive
        for a in range(num_arenas):
            for i, array, data, field in (
                    (2 * a, self._velocity[a], self._set_data, pb.BodyFields.VELOCITY),
                    (2 * a + 1, self._positions[a], self._get_data, pb.BodyFields.POSITION)):
                view = ffi.from_buffer("cpFloat[]", array)
                self._arrays[i].arr, self._arrays[i].max = view, array.size
                item = ffi.new("pmBatchedData *")
                item.fields = field.value
                item.floatArray = self._arrays + i
                item.intArray = self._no_ints
                self._views.append(view)
                data.append(item)
        self._set_fn = ffi.addressof(lib, "pmSpaceBodySetIteratorFuncBatched")
        self._get_fn = ffi.addressof(lib, "pmSpaceBodyGetIteratorFuncBatched")
        # Positions go in the same way when a clamp moves units (the static body's row
        # stays at its own position, the origin, where every space puts it): one prepared
        # batch call per arena instead of six setters or pymunk.batch's Python wrapper.
        self._position = np.zeros((num_arenas, UNITS_PER_ARENA + 1, 2), dtype=np.float64)
        self._pos_buffers, self._pos_data = [], []
        for a in range(num_arenas):
            buf = pb.Buffer()
            buf.set_float_buf(self._position[a])
            item = ffi.new("pmBatchedData *")
            item.fields = pb.BodyFields.POSITION.value
            item.floatArray = buf._float_arr
            item.intArray = buf._int_arr
            self._pos_buffers.append(buf)
            self._pos_data.append(item)
        self._dt = config.step_seconds / config.physics_substeps
        self._order_checked = False

    def reset_arena(self, arena: int, unit_positions: np.ndarray) -> None:
        """Build a fresh space for ``arena`` with units at ``unit_positions`` (6, 2)."""
        self._free[arena] = None  # the previous episode's space goes first
        space, shapes, free = _build_space(self.config, unit_positions)
        self._cp[arena] = space
        self.shapes[arena] = shapes
        self._free[arena] = _Freer(free)
        if not self._order_checked:  # a property of chipmunk's body arrays, not of an episode
            buf = pb.Buffer()
            data = ffi.new("pmBatchedData *")
            data.fields = pb.BodyFields.BODY_ID.value
            data.floatArray, data.intArray = buf._float_arr, buf._int_arr
            lib.cpSpaceEachBody(space, ffi.addressof(lib, "pmSpaceBodyGetIteratorFuncBatched"),
                                data)  # fmt: skip
            ids = list(memoryview(buf.int_buf()).cast("P"))
            if ids != [*range(1, UNITS_PER_ARENA + 1), 0]:
                raise RuntimeError("chipmunk's body order differs from insertion order")
            self._order_checked = True

    def remove_unit(self, arena: int, unit: int) -> None:
        """A dead unit stops colliding (its body stays, so batch layouts stay fixed)."""
        lib.cpShapeSetFilter(self.shapes[arena][unit], _GHOST)

    def step(self, velocities: np.ndarray) -> np.ndarray:
        """Drive units at ``velocities`` (A, 6, 2) for one env step; return positions (A, 6, 2)."""
        self._velocity[:, :UNITS_PER_ARENA] = velocities
        self._cursors[:] = 0  # the iterators read and write from the array's start
        each, step, cp = lib.cpSpaceEachBody, lib.cpSpaceStep, self._cp
        # The arenas are separate spaces, so each phase may run over all of them in turn,
        # with the loop in C (map into a zero-length deque), not in bytecode per arena.
        _run(map(each, cp, repeat(self._set_fn), self._set_data))
        for _ in range(self.config.physics_substeps):
            _run(map(step, cp, repeat(self._dt)))
        _run(map(each, cp, repeat(self._get_fn), self._get_data))
        return self._positions[:, :UNITS_PER_ARENA].copy()

    def set_positions(self, arenas: np.ndarray, unit_positions: np.ndarray) -> None:
        """Move the units of ``arenas`` to ``unit_positions`` (len(arenas), 6, 2); used only
        when a clamp had to pull a unit back inside the field."""
        each, set_fn = lib.cpSpaceEachBody, self._set_fn
        for a, pos in zip(np.asarray(arenas).tolist(), unit_positions, strict=True):
            self._position[a, :UNITS_PER_ARENA] = pos
            data = self._pos_data[a]
            data.floatArray.num = 0  # the iterator reads from the array's start
            each(self._cp[a], set_fn, data)
