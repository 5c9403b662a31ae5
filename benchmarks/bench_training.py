"""Agent steps per second of contextual PPO with v2's recipe, before and after the arena's
direct chipmunk calls, side by side in one process.

    python benchmarks/bench_training.py [--steps 150000] [--repeats 2]

Trains ``crlirl-train``'s recommended recipe (``TrainConfig()``'s defaults) for ``--steps``
learner steps into a temporary folder, alternately with the arena's physics
(:mod:`arena.physics`) and with the same physics stepped through pymunk's public API
(``bench_arena.PublicAPIPhysics``, the engine's loop before), and prints the best agent
steps/s of each and their ratio. Only the physics differs: the runs are bit-identical.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from bench_arena import PublicAPIPhysics  # noqa: E402

import arena.core as core  # noqa: E402
from arena.physics import PhysicsWorld  # noqa: E402
from selfplay.train import main as train_main  # noqa: E402


def steps_per_second(steps: int, public_api: bool) -> tuple[float, str]:
    core.PhysicsWorld = PublicAPIPhysics if public_api else PhysicsWorld  # type: ignore[misc]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            train_main(["--out", tmp, "--total-steps", str(steps), "--quiet",
                        "--eval-every", "0"])
            wall = time.perf_counter() - start
            with open(Path(tmp) / "progress.csv") as f:
                rows = list(csv.DictReader(f))
            return int(rows[-1]["global_step"]) / wall, rows[-1]["episode_return"]
    finally:
        core.PhysicsWorld = PhysicsWorld  # type: ignore[misc]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=150_000, help="learner steps per run")
    p.add_argument("--repeats", type=int, default=2, help="runs of each (best kept)")
    args = p.parse_args()
    best = {"public API physics": 0.0, "direct physics": 0.0}
    last = {}
    for _ in range(args.repeats):
        for name in best:
            sps, ret = steps_per_second(args.steps, name == "public API physics")
            best[name] = max(best[name], sps)
            last[name] = ret
    for name, sps in best.items():
        print(f"{name:>20}: {sps:,.0f} agent steps/s (wall, set-up included); last "
              f"episode return {last[name]}")
    print(f"ratio direct / public API: {best['direct physics'] / best['public API physics']:.2f}")


if __name__ == "__main__":
    main()
