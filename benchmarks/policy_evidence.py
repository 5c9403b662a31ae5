"""Can a population's own returns say how far its players are from the policy?

    python benchmarks/policy_evidence.py --players runs/indep/s3/policy.pt --seeds 100 101

The ensemble's spread (``irl.infer --ensemble``) widens every interval by the same amount,
which over-covers the policy's own players and under-covers players of a further policy.
An empirical-Bayes scale would let the data choose: the spread times ``tau``, with ``tau``
the value under which the whole population's returns are most likely (each player's
Gaussian likelihood of their mean features, log-determinant included, integrated over w on
the support). If players of another policy were visibly off the policy's returns, their
``tau`` would come out larger than that of the policy's own players.

For every seed the main job's population (the paper's two clusters, 128 episodes each
against heuristic bots) is played by the default policy and by ``--players``; for every
``tau`` this prints the population's log evidence and the scores of w_dmg (rho, MAE, 90%
coverage, width), and marks the ``tau`` the evidence picks.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.special import logsumexp

from arena import VectorArena
from irl.amortised import AmortisedConfig, AmortisedEstimator, PlayerStats
from irl.ensemble import default_own_models, member_files
from irl.metrics import interval_scores
from irl.population import DERK_POPULATION, record_population, sample_weights
from irl.response import load_response
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config


def log_evidence(est: AmortisedEstimator, stats: PlayerStats) -> float:
    """The population's log marginal likelihood under ``est``: every player's Gaussian
    density of their mean features (its normaliser included, so models of different error
    compare), averaged over the support under the levels' prior, summed over players."""
    t = est.tables
    raw, logdet = est.log_density_parts(stats)
    per_level = len(t.w) // t.levels
    log_prior = np.repeat(t.log_prior, per_level) - np.log(per_level)
    return float(logsumexp(raw - 0.5 * logdet + log_prior[None], axis=1).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--players", required=True, help="checkpoint of another policy")
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101])
    parser.add_argument("--episodes", type=int, default=128)
    parser.add_argument("--taus", type=float, nargs="+",
                        default=[0, 0.1, 0.25, 0.5, 1, 2, 4])
    args = parser.parse_args()
    torch.set_num_threads(1)
    own = default_own_models()
    members = [load_response(p) for p in member_files().values()]
    spread = AmortisedEstimator(own, AmortisedConfig(), members).policy_spread
    ests = {tau: AmortisedEstimator(own, AmortisedConfig(), extra_error=tau * spread)
            for tau in args.taus}
    policies = {"own": ContextualPolicy.load(DEFAULT_POLICY),
                "players": ContextualPolicy.load(args.players)}
    print("| seed | players | tau | log evidence | rho | MAE | 90% coverage | width |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for seed in args.seeds:
        w, _ = sample_weights(DERK_POPULATION, 2, seed)
        for who, policy in policies.items():
            config = policy_arena_config(policy)
            pop = record_population(policy, lambda n, c=config: VectorArena(n, c), w,
                                    args.episodes, seed=seed, bot=HeuristicBot(), lean=True)
            rows = []
            for tau, est in ests.items():
                stats = est.stats(list(pop.returns))
                post = est.infer(stats)
                rows.append((tau, log_evidence(est, stats), interval_scores(
                    w[:, 0], post.mean[:, 0], post.lower[:, 0], post.upper[:, 0])))
            best = max(rows, key=lambda r: r[1])[0]
            for tau, ev, s in rows:
                mark = " (picked)" if tau == best else ""
                print(f"| {seed} | {who} | {tau:g}{mark} | {ev:.1f} | {s['rho']:.3f} | "
                      f"{s['mae']:.3f} | {s['coverage']:.2f} | {s['width']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
