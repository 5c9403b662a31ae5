"""Speed of the battle arena on one core, against the bare pymunk loop as the floor.

    python benchmarks/bench_arena.py [--steps 300]

Prints unit-steps per second (one unit advanced by one env step of 8 game steps) of the full
game with random actions at 1, 32 and 128 arenas and, measured in the same run, of two bare
loops over the same bodies (velocities set, space stepped, positions read, nothing else):
the arena's own physics (``PhysicsWorld.step``: chipmunk through pymunk's cffi module) and
the same loop through pymunk's public API (``Space.step`` and ``pymunk.batch``, the arena's
loop before it called chipmunk directly), and of the game with that public-API physics: the
before and after of the direct calls, side by side.
Then the memory per arena: growth of a child process's resident set over a 128-arena run.
All in the paper's set-up (``arena.PAPER``), as the docs' figures (docs/arena.md).
For comparison, Derk does about 41,000 unit-steps/s with 512 arenas on a GTX 1070.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

import arena.core as core
from arena import VectorArena
from arena.config import PAPER
from arena.physics import PhysicsWorld
from arena.physics_reference import PublicPymunkWorld


def game_speed(num_arenas: int, steps: int, seed: int = 0, public_api: bool = False) -> float:
    # The paper's set-up, as for the figures this prints in the docs (its sub-rewards
    # take the engine's shortest path).
    core.PhysicsWorld = PublicPymunkWorld if public_api else PhysicsWorld  # type: ignore[misc]
    env = VectorArena(num_arenas, PAPER, seed=seed)
    core.PhysicsWorld = PhysicsWorld  # type: ignore[misc]
    env.reset()
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.action_nvec, size=(steps, env.num_agents, 5))
    env.step(actions[0])  # warm-up
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return steps * env.num_agents / (time.perf_counter() - start)


def bare_physics_speed(num_arenas: int, steps: int, seed: int = 0,
                       world_class: type[PhysicsWorld] = PhysicsWorld) -> float:
    """The bare loop: velocities set, spaces stepped, positions read, through the arena's
    physics or (``PublicPymunkWorld``) pymunk's public API."""
    world = world_class(num_arenas, PAPER)
    rng = np.random.default_rng(seed)
    for a in range(num_arenas):
        world.reset_arena(a, rng.uniform(-15, 15, size=(6, 2)))
    velocities = rng.uniform(-8, 8, size=(steps, num_arenas, 6, 2))
    start = time.perf_counter()
    for v in velocities:
        world.step(v)
    return steps * num_arenas * 6 / (time.perf_counter() - start)


def peak_memory_per_arena(num_arenas: int = 128, steps: int = 150) -> float:
    code = (
        "import numpy as np\n"
        "from arena import PAPER, VectorArena\n"
        "def rss():\n"
        "    return int(open('/proc/self/statm').read().split()[1]) * 4096\n"
        "base = rss()\n"
        f"env = VectorArena({num_arenas}, PAPER, seed=0); env.reset()\n"
        "rng = np.random.default_rng(0)\n"
        f"for _ in range({steps}):\n"
        "    env.step(rng.integers(0, env.action_nvec, (env.num_agents, 5)))\n"
        "print(rss() - base)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip()) / 2**20 / num_arenas


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=300, help="env steps per measurement")
    p.add_argument("--repeats", type=int, default=9, help="measurements per figure (best kept)")
    args = p.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    print(f"{'arenas':>6} {'game unit-steps/s':>18} {'game, public API':>16} {'new/old':>7} "
          f"{'bare physics':>13} {'pymunk API':>11} {'game/physics':>12} {'game/API':>9}")
    for n in (1, 32, 128):
        # Best of --repeats, all four interleaved: the machine is shared and noisy, and the
        # fastest run is the one least disturbed by others.
        game = before = bare = api = 0.0
        for r in range(args.repeats):
            game = max(game, game_speed(n, args.steps, seed=r))
            before = max(before, game_speed(n, args.steps, seed=r, public_api=True))
            bare = max(bare, bare_physics_speed(n, args.steps, seed=r))
            api = max(api, bare_physics_speed(n, args.steps, r, PublicPymunkWorld))
        print(f"{n:>6} {game:>18,.0f} {before:>16,.0f} {game / before:>7.2f} {bare:>13,.0f} "
              f"{api:>11,.0f} {game / bare:>12.1%} {game / api:>9.1%}")
    print(f"memory: {peak_memory_per_arena() * 1024:.0f} KiB per arena (128 arenas, 150 steps)")


if __name__ == "__main__":
    main()
