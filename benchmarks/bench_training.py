"""Agent steps per second of contextual PPO, this checkout against an older commit, or the
arena's physics against pymunk's public API, side by side in interleaved runs.

    python benchmarks/bench_training.py [--against REF] [--steps 150000] [--repeats 2]
        [--threads 1 2] [-- TRAIN-ARGS ...]

``--against REF`` (e.g. ``dbdbcd1``, the trainer before the learner's one-pass scoring)
checks REF out into a temporary git worktree and alternates ``python -m selfplay.train``
runs there and here, with the same arguments (``crlirl-train``'s recommended recipe unless
TRAIN-ARGS change it) and every ``--threads`` count asked for. Each run trains ``--steps``
learner steps into a temporary folder; the best agent steps/s of each side's training loop
(progress.csv's clock: set-up and the final evaluation report left out, as they do not grow
with the run) and their ratios to REF at one thread are printed, with the last episode
return of each run (the sides differ in float rounding and, since the one-pass learner, in
the stream of action noise).

Without ``--against``, the recipe is trained in this process alternately with the arena's
physics (:mod:`arena.physics`) and with the same physics built and stepped through pymunk's
public API (:class:`arena.physics_reference.PublicPymunkWorld`, the engine's loop before);
only the physics differs, and those runs are bit-identical.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
from pathlib import Path

import arena.core as core
from arena.physics import PhysicsWorld
from arena.physics_reference import PublicPymunkWorld
from selfplay.train import main as train_main

sys.path.insert(0, str(Path(__file__).parent))
from reference_checkout import ROOT, env_for, reference_checkout  # noqa: E402


def _read_progress(folder: str) -> tuple[float, str]:
    """Agent steps/s of the training loop (progress.csv's clock, which leaves out the set-up
    and the final evaluation report) and the last episode return."""
    with open(Path(folder) / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    return int(rows[-1]["global_step"]) / float(rows[-1]["time_s"]), rows[-1]["episode_return"]


def train_command(steps: int, threads: int, extra: list[str], out: str) -> list[str]:
    return [sys.executable, "-m", "selfplay.train", "--out", out, "--total-steps", str(steps),
            "--quiet", "--eval-every", "0", "--threads", str(threads), *extra]


def run_in(checkout: Path, steps: int, threads: int, extra: list[str]) -> tuple[float, str]:
    """Train in a subprocess whose imports come from ``checkout`` (its folder is first on
    sys.path for ``python -m``); returns agent steps/s and the last episode return."""
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(train_command(steps, threads, extra, tmp), cwd=checkout,
                       env=env_for(checkout), check=True, stdout=subprocess.DEVNULL)
        return _read_progress(tmp)


def against(ref: str, steps: int, repeats: int, threads: list[int], extra: list[str]) -> None:
    with reference_checkout(ref) as old:
        sides = {f"{ref} (reference)": old, "this checkout": ROOT}
        best = {(s, t): 0.0 for s in sides for t in threads}
        last: dict[tuple[str, int], str] = {}
        for _ in range(repeats):
            for t in threads:
                for side, checkout in sides.items():
                    sps, ret = run_in(checkout, steps, t, extra)
                    best[side, t] = max(best[side, t], sps)
                    last[side, t] = ret
    ref_side = f"{ref} (reference)"
    for (side, t), sps in best.items():
        print(f"{side:>24}, {t} thread(s): {sps:,.0f} agent steps/s "
              f"({sps / best[ref_side, threads[0]]:.2f}x {ref} at {threads[0]} thread(s)); "
              f"last episode return {last[side, t]}")


def physics(steps: int, repeats: int) -> None:
    def steps_per_second(public_api: bool) -> tuple[float, str]:
        core.PhysicsWorld = PublicPymunkWorld if public_api else PhysicsWorld  # type: ignore[misc]
        try:
            with tempfile.TemporaryDirectory() as tmp:
                train_main(train_command(steps, 1, [], tmp)[3:])
                return _read_progress(tmp)
        finally:
            core.PhysicsWorld = PhysicsWorld  # type: ignore[misc]

    best = {"public API physics": 0.0, "direct physics": 0.0}
    last = {}
    for _ in range(repeats):
        for name in best:
            sps, ret = steps_per_second(name == "public API physics")
            best[name] = max(best[name], sps)
            last[name] = ret
    for name, sps in best.items():
        print(f"{name:>20}: {sps:,.0f} agent steps/s (training loop); last "
              f"episode return {last[name]}")
    print(f"ratio direct / public API: {best['direct physics'] / best['public API physics']:.2f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", metavar="REF", help="git commit or branch to compare with")
    p.add_argument("--steps", type=int, default=150_000, help="learner steps per run")
    p.add_argument("--repeats", type=int, default=2, help="runs of each (best kept)")
    p.add_argument("--threads", type=int, nargs="+", default=[1],
                   help="torch thread counts to run each side at (with --against)")
    p.add_argument("train_args", nargs="*", help="after --: more selfplay.train arguments")
    args = p.parse_args()
    if args.against is None:
        if args.train_args or args.threads != [1]:
            p.error("--threads and TRAIN-ARGS need --against")
        physics(args.steps, args.repeats)
    else:
        against(args.against, args.steps, args.repeats, args.threads, args.train_args)


if __name__ == "__main__":
    main()
