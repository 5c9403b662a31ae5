"""The arena's physics (arena/physics.py) calls chipmunk through pymunk's cffi module; these
tests hold it to the public pymunk API: the same bodies, stepped the public way, end at the
same positions bit for bit."""

from __future__ import annotations

import numpy as np
import pymunk.batch as pb

from arena.config import PAPER
from arena.physics import UNITS_PER_ARENA, PhysicsWorld


def _public_step(world: PhysicsWorld, velocities: np.ndarray) -> np.ndarray:
    """One env step of ``world`` through Space.step and pymunk.batch."""
    out = np.empty((world.num_arenas, UNITS_PER_ARENA, 2))
    for a, space in enumerate(world.spaces):
        rows = np.zeros((UNITS_PER_ARENA + 1, 2))
        rows[:UNITS_PER_ARENA] = velocities[a]
        buf = pb.Buffer()
        buf.set_float_buf(rows)
        pb.set_space_bodies(space, pb.BodyFields.VELOCITY, buf)
        for _ in range(world.config.physics_substeps):
            space.step(world._dt)
        get = pb.Buffer()
        pb.get_space_bodies(space, pb.BodyFields.POSITION, get)
        flat = np.frombuffer(get.float_buf(), dtype=np.float64)
        out[a] = flat[:UNITS_PER_ARENA * 2].reshape(-1, 2)
    return out


def test_direct_stepping_equals_the_public_pymunk_api() -> None:
    rng = np.random.default_rng(3)
    start = rng.uniform(-12, 12, size=(5, 6, 2))
    direct, public = PhysicsWorld(5, PAPER), PhysicsWorld(5, PAPER)
    for a in range(5):
        direct.reset_arena(a, start[a])
        public.reset_arena(a, start[a])
    for t in range(60):
        v = rng.uniform(-9, 9, size=(5, 6, 2))
        got, want = direct.step(v), _public_step(public, v)
        np.testing.assert_array_equal(got, want)
        if t == 20:  # a clamp of two arenas and a dead unit on both sides
            clamped = np.clip(got[[1, 3]], -5, 5)
            direct.set_positions(np.array([1, 3]), clamped)
            for a, pos in zip((1, 3), clamped, strict=True):  # pymunk.batch's own call
                rows = np.vstack([pos, public.spaces[a].static_body.position])
                buf = pb.Buffer()
                buf.set_float_buf(rows)
                pb.set_space_bodies(public.spaces[a], pb.BodyFields.POSITION, buf)
            for world in (direct, public):
                world.remove_unit(2, 4)
    # The positions returned are a copy: stepping again does not change them.
    before = direct.step(np.zeros((5, 6, 2)))
    kept = before.copy()
    direct.step(np.ones((5, 6, 2)))
    np.testing.assert_array_equal(before, kept)
