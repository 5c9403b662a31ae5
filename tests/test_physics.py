"""The arena's physics (arena/physics.py) calls chipmunk through pymunk's cffi module; these
tests hold it to the same world built and stepped through pymunk's public API
(arena/physics_reference.py): the same bodies end at the same positions bit for bit."""

from __future__ import annotations

import numpy as np

from arena.config import PAPER
from arena.physics import PhysicsWorld
from arena.physics_reference import PublicPymunkWorld


def test_direct_world_equals_the_public_pymunk_api() -> None:
    rng = np.random.default_rng(3)
    direct, public = PhysicsWorld(5, PAPER), PublicPymunkWorld(5, PAPER)
    for episode in range(2):  # the second episode rebuilds (and frees) every space
        start = rng.uniform(-12, 12, size=(5, 6, 2))
        for world in (direct, public):
            for a in range(5):
                world.reset_arena(a, start[a])
        for t in range(60):
            v = rng.uniform(-9, 9, size=(5, 6, 2))
            got, want = direct.step(v), public.step(v)
            np.testing.assert_array_equal(got, want)
            if t == 20:  # a clamp of two arenas and a dead unit on both sides
                clamped = np.clip(got[[1, 3]], -5, 5)
                for world in (direct, public):
                    world.set_positions(np.array([1, 3]), clamped)
                    world.remove_unit(2, 4 - episode)
            if t == 40 and episode == 1:  # one arena reset mid-run, as an auto-reset does
                pos = rng.uniform(-12, 12, size=(6, 2))
                for world in (direct, public):
                    world.reset_arena(3, pos)
    # The positions returned are a copy: stepping again does not change them.
    before = direct.step(np.zeros((5, 6, 2)))
    kept = before.copy()
    direct.step(np.ones((5, 6, 2)))
    np.testing.assert_array_equal(before, kept)


def test_a_dead_unit_passes_through_the_others() -> None:
    world = PhysicsWorld(1, PAPER)
    # Unit 0 drives into unit 1 from the left: it pushes a live unit, passes a dead one.
    start = np.array([[-4.0, 0], [0, 0], [0, 8], [0, -8], [8, 8], [8, -8]])
    for dead in (False, True):
        world.reset_arena(0, start)
        if dead:
            world.remove_unit(0, 1)
        v = np.zeros((1, 6, 2))
        v[0, 0] = (8.0, 0.0)
        for _ in range(6):
            pos = world.step(v)
        pushed = np.abs(pos[0, 1] - start[1]).max()
        assert (pushed == 0.0) if dead else (pushed > 0.1), pushed
