"""How the action test (irl.policy_fit) sees the policy's own players and another policy's.

    python benchmarks/action_test.py --players runs/indep/s4/policy.pt [--seed 100]
        [--episodes 16 64]

The paper's population (45 players, against heuristic bots) is played by the default policy
and by ``--players``; every player is tested against the default policy at their true w
moved by 0, 0.1 and 0.2 (an estimate that far off), with and without the search for the
likeliest w nearby. Prints the test statistic z (mean +- sd over players), the share the
test flags (p < 0.001), how far the w it tested at lies from the truth, and seconds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from arena import VectorArena
from irl.policy_fit import policy_fit
from irl.population import DERK_POPULATION, record_population, sample_weights
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--players", required=True, help="checkpoint of another policy")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--episodes", type=int, nargs="+", default=[16, 64])
    args = parser.parse_args()
    torch.set_num_threads(1)
    w, _ = sample_weights(DERK_POPULATION, 2, args.seed)
    own = ContextualPolicy.load(DEFAULT_POLICY)
    config = policy_arena_config(own)
    print("| players | episodes | w off by | search | z | flagged | tested w off by | s |")
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for who, path in (("own", DEFAULT_POLICY), ("players", args.players)):
        policy = ContextualPolicy.load(path)
        for episodes in args.episodes:
            pop = record_population(policy, lambda n: VectorArena(n, config), w, episodes,
                                    seed=args.seed, bot=HeuristicBot())
            for shift in (0.0, 0.1, 0.2):
                moved = np.clip(w + [shift, -shift], 0.0, 1.0)
                for search in (False, True):
                    t0 = time.perf_counter()
                    fit = policy_fit(own, pop.trajectories, pop.user_ids, moved,
                                     ("sampled", "greedy"), profile=search)
                    off = np.abs(fit.weights[:, 0] - w[:, 0]).mean()
                    print(f"| {who} | {episodes} | {shift:g} | {'yes' if search else 'no'} | "
                          f"{fit.z.mean():.2f} +- {fit.z.std():.2f} | {fit.unlike.mean():.2f} | "
                          f"{off:.3f} | {time.perf_counter() - t0:.1f} |", flush=True)


if __name__ == "__main__":
    main()
