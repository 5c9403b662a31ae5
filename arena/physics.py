"""pymunk bodies and contacts for a batch of arenas; every game rule lives elsewhere.

Each arena has its own ``pymunk.Space``, rebuilt at every reset. That costs a few tens of
microseconds per episode and buys two properties the toolkit relies on: an arena's episode
depends only on its own seed (never on its neighbours in the batch or on how many arenas run),
and a reset carries no contact caches over from the previous episode, so the same seed gives
the same episode bit for bit. Velocities go in and positions come out through
``pymunk.batch``'s body iterators, so no Python loop touches individual bodies in the hot
path.

The hot loop calls chipmunk through pymunk's own cffi module (``pymunk._chipmunk``, pinned
with pymunk to 7.3.x): ``cpSpaceStep`` and the batch iterators with one prepared struct per
arena, writing straight into numpy arrays. ``Space.step`` and ``pymunk.batch`` spend most
of their time in Python bookkeeping this world never needs (deferred adds and removes,
post-step callbacks, a new struct per call): stepping this way is the same C calls on the
same data, so the same numbers (``tests/test_physics.py`` checks it against the public API),
in about half the time.
"""

from __future__ import annotations

import numpy as np
import pymunk
import pymunk.batch as pb
from pymunk._chipmunk import ffi, lib

from arena.config import ArenaConfig

UNITS_PER_ARENA = 6
# Units never collide with anything once dead: they leave the field.
_GHOST = pymunk.ShapeFilter(categories=0, mask=0)


class PhysicsWorld:
    """Rigid-body physics of ``num_arenas`` independent arenas (units, statues, walls)."""

    def __init__(self, num_arenas: int, config: ArenaConfig) -> None:
        self.config = config
        self.num_arenas = num_arenas
        self.spaces: list[pymunk.Space | None] = [None] * num_arenas
        self.shapes: list[list[pymunk.Circle]] = [[] for _ in range(num_arenas)]
        # One row per body that pymunk.batch iterates: the 6 units, then the static body.
        self._velocity = np.zeros((num_arenas, UNITS_PER_ARENA + 1, 2), dtype=np.float64)
        # A spare row: chipmunk's array grows (realloc) when a push fills it, and this
        # memory is numpy's, so the 7 bodies' 14 floats must never fill it.
        self._positions = np.zeros((num_arenas, UNITS_PER_ARENA + 2, 2), dtype=np.float64)
        self._cp: list[object] = [None] * num_arenas  # each space's cpSpace pointer
        self._set_buffers, self._get_buffers = [], []  # keep the arrays' cffi views alive
        self._set_data, self._get_data = [], []
        for a in range(num_arenas):
            for array, buffers, data, field in (
                    (self._velocity[a], self._set_buffers, self._set_data, pb.BodyFields.VELOCITY),
                    (self._positions[a], self._get_buffers, self._get_data,
                     pb.BodyFields.POSITION)):  # fmt: skip
                buf = pb.Buffer()
                buf.set_float_buf(array)
                item = ffi.new("pmBatchedData *")
                item.fields = field.value
                item.floatArray = buf._float_arr
                item.intArray = buf._int_arr
                buffers.append(buf)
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
        cfg = self.config
        # pymunk's defaults are what the arena wants (10 solver iterations, no friction, no
        # bounce), so nothing is set that need not be: each attribute write costs a Python
        # call, and resets happen every episode.
        space = pymunk.Space()
        static = space.static_body
        bodies = [pymunk.Body(1.0, float("inf")) for _ in range(UNITS_PER_ARENA)]
        for body, (x, y) in zip(bodies, unit_positions.tolist(), strict=True):
            body.position = (x, y)
        shapes = [pymunk.Circle(body, cfg.unit_radius) for body in bodies]
        statues = [pymunk.Circle(static, cfg.statue_radius, (sign * cfg.statue_offset,) * 2)
                   for sign in (-1.0, 1.0)]
        # Thick walls just outside the field: nothing tunnels through a 2-unit slab.
        h, r = cfg.half_size + 1.0, 1.0
        corners = [(-h, -h), (h, -h), (h, h), (-h, h)]
        walls = [pymunk.Segment(static, corners[i], corners[(i + 1) % 4], r) for i in range(4)]
        space.add(*[x for pair in zip(bodies, shapes, strict=True) for x in pair], *statues,
                  *walls)
        self.spaces[arena] = space
        self._cp[arena] = space._space
        self.shapes[arena] = shapes
        if not self._order_checked:  # a property of pymunk.batch, not of an episode
            self._check_body_order(space, bodies)
            self._order_checked = True

    def _check_body_order(self, space: pymunk.Space, bodies: list[pymunk.Body]) -> None:
        buf = pb.Buffer()
        pb.get_space_bodies(space, pb.BodyFields.BODY_ID, buf)
        ids = list(memoryview(buf.int_buf()).cast("P"))
        if ids[:UNITS_PER_ARENA] != [b.id for b in bodies]:
            raise RuntimeError("pymunk.batch body order differs from insertion order")

    def remove_unit(self, arena: int, unit: int) -> None:
        """A dead unit stops colliding (its body stays, so batch layouts stay fixed)."""
        self.shapes[arena][unit].filter = _GHOST

    def step(self, velocities: np.ndarray) -> np.ndarray:
        """Drive units at ``velocities`` (A, 6, 2) for one env step; return positions (A, 6, 2)."""
        self._velocity[:, :UNITS_PER_ARENA] = velocities
        dt, substeps = self._dt, range(self.config.physics_substeps)
        each, step = lib.cpSpaceEachBody, lib.cpSpaceStep  # looked up once, not per arena
        set_fn, get_fn = self._set_fn, self._get_fn
        for cp, set_data, get_data in zip(self._cp, self._set_data, self._get_data,
                                          strict=True):  # fmt: skip
            # The iterators read and write from the array's start: num is their cursor.
            set_data.floatArray.num = 0
            each(cp, set_fn, set_data)
            for _ in substeps:
                step(cp, dt)
            get_data.floatArray.num = 0
            each(cp, get_fn, get_data)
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
