"""Evidence that self-play trains a contextual policy, and how long it takes on this CPU.

    python benchmarks/bench_contextual.py [--out runs/bench_contextual] [--mode shared]
                                          [--total-steps N] [--seed 0]

Trains the recommended recipe from scratch with ``python -m selfplay.train`` (same code, same
defaults as the CLI, plus the options given here), then evaluates the policy against heuristic
bots over 64 episodes at w_dmg in {0, 0.25, 0.5, 0.75, 1} and prints the table, the issue's
checks (damage at w_dmg = 1 at least 3x that at 0, healing at 0 at least 3x that at 1, both
monotone) and the training wall time (target: 20 minutes; the paper: 11 hours on a P100).
With ``--policy`` it skips training and evaluates an existing checkpoint, in the arena stored
in it.
"""

from __future__ import annotations

import argparse
import json
import time

from selfplay.evaluate import W_GRID, contextual_checks, evaluate_contextual, format_table
from selfplay.train import load_arena_policy
from selfplay.train import main as train_main
from selfplay.training import policy_arena_config


def run() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/bench_contextual", help="run folder")
    p.add_argument("--policy", default=None, help="evaluate this checkpoint instead")
    p.add_argument("--episodes", type=int, default=64, help="episodes per w_dmg (default 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("train_args", nargs="*", help="extra arguments for selfplay.train (its "
                   "defaults are the recipe of the shipped policy and the docs' figures)")
    args = p.parse_args()
    path, train_time = args.policy, None
    if path is None:
        start = time.perf_counter()
        train_main(["--out", args.out, "--seed", str(args.seed), "--quiet",
                    "--eval-episodes", "2", *args.train_args])
        train_time = time.perf_counter() - start
        path = f"{args.out}/policy.pt"
    policy = load_arena_policy(path)
    rows = evaluate_contextual(policy, W_GRID, episodes=args.episodes, seed=args.seed + 1,
                               config=policy_arena_config(policy))
    print(format_table(rows))
    print(json.dumps(contextual_checks(rows)))
    if train_time is not None:
        print(f"training wall time: {train_time / 60:.1f} min (target 20 min; paper 11 h on a "
              "P100)")


if __name__ == "__main__":
    run()
