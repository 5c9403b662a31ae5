"""Agent steps per second of RLlib's PPO against our trainer, side by side, on one recipe.

    python benchmarks/bench_rllib.py --repeats 2
    python benchmarks/bench_rllib.py --address auto --runners 1 2 4 --skip-ours

Alternates, ``--repeats`` times, our trainer (``python -m selfplay.train``, the recommended
recipe, ``--threads`` torch threads) and RLlib (``python -m selfplay.rllib_train``) on each
route in ``--apis`` (``vector``: every unit a row of one Gymnasium vector env;
``multi_agent``: PettingZoo through the multi-agent runner) with our recipe's batch: 32
arenas per update (4,800 env steps, 28,800 agent steps), minibatches of 4,096, 20 epochs.
Each run trains for about ``--steps`` agent steps in a temporary folder; agent steps/s comes
from its own progress.csv (the training loop's clock: set-up, Ray's start and the final
evaluation left out, as they do not grow with the run). Printed: the best of each side and
each RLlib run's ratio to ours. Every run has the whole machine: our trainer its torch
threads on every core, RLlib its env runners (0: sampling in the driver) and the driver's
learner, one after the other.

With ``--address`` the RLlib runs join that Ray cluster (for a local 2-node Ray:
``ray start --head --num-cpus 2`` and ``ray start --address 127.0.0.1:6379 --num-cpus 2``)
and every ``--runners`` count is measured: the scaling with env runners.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRAIN_BATCH = 4800  # env steps per update: our recipe's 32 arenas x 150 steps


def _last_row(folder: str) -> dict:
    with open(Path(folder) / "progress.csv") as f:
        return list(csv.DictReader(f))[-1]


def ours(steps: int, threads: int) -> float:
    """Agent steps/s of our trainer (learner rows x steps, progress.csv's clock)."""
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "selfplay.train", "--out", tmp, "--total-steps",
                        str(steps), "--quiet", "--eval-every", "0", "--threads",
                        str(threads)], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)  # fmt: skip
        row = _last_row(tmp)
        return int(row["global_step"]) / float(row["time_s"])


def rllib(steps: int, api: str, runners: int, address: str | None) -> tuple[float, str]:
    """Agent steps/s of an RLlib run (agent steps over the iterations' clock) and its last
    mean episode return."""
    iterations = max(2, math.ceil(steps / (6 * TRAIN_BATCH)))
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "selfplay.rllib_train", "--out", tmp, "--api", api,
               "--env-runners", str(runners), "--envs-per-runner", str(32 // max(1, runners)),
               "--iterations", str(iterations), "--train-batch", str(TRAIN_BATCH),
               "--minibatch", "4096", "--epochs", "20", "--eval-episodes", "0", "--quiet"]
        if address:
            cmd += ["--address", address]
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)  # fmt: skip
        row = _last_row(tmp)
        return float(row["agent_steps"]) / float(row["time_s"]), row["episode_return_mean"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=150_000, help="agent steps per run")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=2, help="our trainer's torch threads")
    p.add_argument("--apis", nargs="+", default=["vector", "multi_agent"],
                   choices=("vector", "multi_agent"))
    p.add_argument("--runners", type=int, nargs="+", default=[1],
                   help="RLlib env runners (0: sample in the driver)")
    p.add_argument("--address", default=None, help="Ray cluster for the RLlib runs")
    p.add_argument("--skip-ours", action="store_true", help="RLlib runs only")
    args = p.parse_args()
    best: dict[str, float] = {}
    for r in range(args.repeats):
        if not args.skip_ours:
            v = ours(args.steps, args.threads)
            key = f"ours ({args.threads} threads)"
            best[key] = max(best.get(key, 0.0), v)
            print(f"repeat {r}: {key}: {v:,.0f} agent steps/s", flush=True)
        for api in args.apis:
            for n in args.runners:
                v, ret = rllib(args.steps, api, n, args.address)
                key = f"rllib {api}, {n} env runners"
                best[key] = max(best.get(key, 0.0), v)
                print(f"repeat {r}: {key}: {v:,.0f} agent steps/s (last return {ret})",
                      flush=True)
    base = next((k for k in best if k.startswith("ours")), None)
    print(f"\nEvery run had the whole machine ({os.cpu_count()} CPUs): ratios are per "
          "machine, and so per core.")
    print("| trainer | agent steps/s (best) | vs ours |")
    print("|---|---:|---:|")
    for key, v in best.items():
        ratio = "" if base is None else f"{v / best[base]:.2f}"
        print(f"| {key} | {v:,.0f} | {ratio} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
