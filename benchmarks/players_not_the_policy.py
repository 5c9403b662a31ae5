"""IRL on players who are not the policy it simulates: an independently trained policy.

    python benchmarks/players_not_the_policy.py --players runs/indep_seed2/policy.pt \\
        [--ensemble runs/indep_seed1/policy.response.npz] [--policy irl/data/derk_policy_v2.pt]
        [--seeds 0 1 2] [--episodes 64]

Every simulated population elsewhere is played by the very policy the IRL uses (the best
case: the model is exactly right). Here the paper's Derk population is played by another
contextual policy, trained by the same command with another seed, and inferred with the
shipped policy's response models (amortised IRL, the sampling and greedy levels shipped
beside it); the matched case (players = the inferring policy) is measured on the same seeds
beside it. With ``--ensemble`` (response models of further independently trained policies,
never the players' own), each case is inferred again with the policy ensemble's spread
added to every player's covariance (``AmortisedEstimator(..., ensemble=...)``). Prints and
writes rho and MAE of w_dmg, 90% coverage and interval width per seed and their mean and sd.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from arena import VectorArena
from arena.atomic import atomic_write_text
from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.metrics import interval_scores
from irl.population import DERK_POPULATION, simulate_population
from irl.response import load_response
from irl.shipped import SHIPPED_POLICY_V2, response_files
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config


def score(est: AmortisedEstimator, weights: np.ndarray, returns: np.ndarray) -> dict:
    post = est(returns)
    return interval_scores(weights[:, 0], post.mean[:, 0], post.lower[:, 0], post.upper[:, 0])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--players", required=True, help="checkpoint of the policy that plays")
    p.add_argument("--policy", default=str(SHIPPED_POLICY_V2), help="the policy IRL uses "
                   "(its response models must lie beside it)")
    p.add_argument("--ensemble", nargs="*", default=[], help="response models of other "
                   "independently trained policies (not the players')")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--episodes", type=int, default=64, help="episodes per player")
    p.add_argument("--out", default="runs/players_not_the_policy.json")
    args = p.parse_args()
    torch.set_num_threads(1)
    inferring = ContextualPolicy.load(args.policy)
    players = ContextualPolicy.load(args.players)
    arena = policy_arena_config(inferring)
    if policy_arena_config(players) != arena:
        raise SystemExit("the two policies were trained in different arenas")
    models = [load_response(f, inferring) for f in response_files(args.policy)]
    if not models:
        raise SystemExit(f"no response models beside {args.policy}")
    estimators = {"": AmortisedEstimator(models, AmortisedConfig())}
    if args.ensemble:
        others = [load_response(f) for f in args.ensemble]
        estimators[" + ensemble"] = AmortisedEstimator(models, AmortisedConfig(),
                                                       ensemble=others)

    def factory(n: int) -> VectorArena:
        return VectorArena(n, arena)

    result: dict = {"policy": args.policy, "players": args.players,
                    "episodes": args.episodes, "rows": {}}
    for who_name, who in (("matched", inferring), ("independent", players)):
        pops = [simulate_population(who, factory, len(arena.subrewards), DERK_POPULATION,
                                    episodes=args.episodes, seed=seed, bot=HeuristicBot(),
                                    lean=True) for seed in args.seeds]  # fmt: skip
        for suffix, est in estimators.items():
            case = who_name + suffix
            rows = [{"seed": seed, **score(est, pop.weights, pop.returns)}
                    for seed, pop in zip(args.seeds, pops, strict=True)]
            agg = {k: (float(np.mean([r[k] for r in rows])),
                       float(np.std([r[k] for r in rows], ddof=1)) if len(rows) > 1 else 0.0)
                   for k in ("rho", "mae", "coverage", "width")}  # fmt: skip
            result["rows"][case] = {"seeds": rows, "mean_sd": agg}
            print(f"{case}: " + "  ".join(f"{k} {m:.3f} +- {s:.3f}"
                                          for k, (m, s) in agg.items()), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
