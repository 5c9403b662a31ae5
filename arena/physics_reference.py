"""The arena's physics through pymunk's public API: the reference :mod:`arena.physics` is held to.

:class:`PublicPymunkWorld` builds every arena with ``pymunk.Space``, ``Body``, ``Circle`` and
``Segment``, steps it with ``Space.step`` and moves bodies through ``pymunk.batch``, as the
engine did before it called chipmunk directly. ``tests/test_physics.py`` checks that the
direct world ends every step at the same positions bit for bit, and
``benchmarks/bench_arena.py`` times the game with either (the before and after of the direct
calls). Nothing in the engine uses it.
"""

from __future__ import annotations

import numpy as np
import pymunk
import pymunk.batch as pb

from arena.config import ArenaConfig
from arena.physics import UNITS_PER_ARENA, WALL_RADIUS, PhysicsWorld, wall_corners

_GHOST = pymunk.ShapeFilter(categories=0, mask=0)


class PublicPymunkWorld(PhysicsWorld):
    """:class:`arena.physics.PhysicsWorld` with pymunk's objects and public calls throughout."""

    def __init__(self, num_arenas: int, config: ArenaConfig) -> None:
        super().__init__(num_arenas, config)
        self.spaces: list[pymunk.Space | None] = [None] * num_arenas
        self.bodies: list[list[pymunk.Body]] = [[] for _ in range(num_arenas)]
        self.unit_shapes: list[list[pymunk.Circle]] = [[] for _ in range(num_arenas)]
        # The engine's loop before the direct calls: a buffer per arena over its velocity
        # rows, made once, and one buffer the positions come back in.
        self._public_sets = []
        for a in range(num_arenas):
            buf = pb.Buffer()
            buf.set_float_buf(self._velocity[a])
            self._public_sets.append(buf)
        self._public_get = pb.Buffer()

    def reset_arena(self, arena: int, unit_positions: np.ndarray) -> None:
        cfg = self.config
        space = pymunk.Space()
        static = space.static_body
        bodies = [pymunk.Body(1.0, float("inf")) for _ in range(UNITS_PER_ARENA)]
        for body, (x, y) in zip(bodies, unit_positions.tolist(), strict=True):
            body.position = (x, y)
        shapes = [pymunk.Circle(body, cfg.unit_radius) for body in bodies]
        statues = [pymunk.Circle(static, cfg.statue_radius, (sign * cfg.statue_offset,) * 2)
                   for sign in (-1.0, 1.0)]  # fmt: skip
        corners = wall_corners(cfg)
        walls = [pymunk.Segment(static, corners[i], corners[(i + 1) % 4], WALL_RADIUS)
                 for i in range(4)]  # fmt: skip
        space.add(*[x for pair in zip(bodies, shapes, strict=True) for x in pair], *statues,
                  *walls)
        self.spaces[arena], self.bodies[arena], self.unit_shapes[arena] = space, bodies, shapes

    def remove_unit(self, arena: int, unit: int) -> None:
        self.unit_shapes[arena][unit].filter = _GHOST

    def step(self, velocities: np.ndarray) -> np.ndarray:
        self._velocity[:, :UNITS_PER_ARENA] = velocities
        out = np.empty((self.num_arenas, UNITS_PER_ARENA, 2))
        get = self._public_get
        for a, space in enumerate(self.spaces):
            assert space is not None, "reset_arena() every arena before step()"
            pb.set_space_bodies(space, pb.BodyFields.VELOCITY, self._public_sets[a])
            for _ in range(self.config.physics_substeps):
                space.step(self._dt)
            get.clear()
            pb.get_space_bodies(space, pb.BodyFields.POSITION, get)
            out[a] = np.frombuffer(get.float_buf(), dtype=np.float64, count=12).reshape(-1, 2)
        return out

    def set_positions(self, arenas: np.ndarray, unit_positions: np.ndarray) -> None:
        for a, pos in zip(np.asarray(arenas).tolist(), unit_positions, strict=True):
            space = self.spaces[a]
            assert space is not None
            rows = np.vstack([pos, space.static_body.position])
            buf = pb.Buffer()
            buf.set_float_buf(rows)
            pb.set_space_bodies(space, pb.BodyFields.POSITION, buf)
