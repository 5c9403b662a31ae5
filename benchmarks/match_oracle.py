"""What limits the match model's accuracy: the same players inferred by an oracle that knows
every co-player's true w.

    python benchmarks/match_oracle.py --lineup random --seeds 0 1 2 3 4
    python benchmarks/match_oracle.py --lineup teams --seeds 0 1 2 3 4
    python benchmarks/match_oracle.py --population spread --lineup random --seeds 0 1 2

For each seed the players of ``--population`` (``irl.experiments.matches``' populations:
``derk``, the paper's two clusters, or ``spread``, uniform over [0, 1]) play 64 matches per
player in the lineup asked for, every unit the shipped policy at its player's
w (the players are the policy the IRL uses). They are inferred by ``irl.match_model.
infer_matches`` (its defaults) and by oracles whose co-players are the players' true weights:

* random lineups: one mean-field model whose co-players are drawn from the true population,
  at the match model's round-0 design (21 x 128) and at a shipped model's (41 x 256);
* fixed teams: the match model's five teammate slices with the opponents drawn from the true
  population, each player read against the mixture of slices their true teammates imply.

An oracle's error is what the matches themselves leave (the policy's information at this
many matches); the match model's excess over it is what not knowing the co-players costs.
Prints one JSON line per seed and the mean +- sd of rho, MAE, 90% coverage and width.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from irl.amortised import AmortisedEstimator, Posterior
from irl.compat import env_factory_from_config
from irl.experiments.matches import POPULATIONS, scores
from irl.match_model import (
    MatchConfig,
    infer_matches,
    mixed_model,
    teammate_mix,
    teammate_slices,
)
from irl.match_play import build_match_response
from irl.match_worlds import infer_per_player
from irl.matches import deal, play_matches
from irl.population import sample_weights
from irl.response.design import DesignConfig
from irl.shipped import DEFAULT_POLICY
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config


def known(w: np.ndarray) -> Posterior:
    """The true weights as a posterior of (almost) no spread: co-players drawn from it play
    at their true w."""
    n = len(w)
    return Posterior(mean=w, sd=np.full_like(w, 1e-4), lower=w, upper=w, wide=np.zeros(n, bool),
                     count=np.zeros(n), rationality=np.ones((n, 1)), level=0.9,
                     players=np.arange(n))  # fmt: skip


def run_seed(policy: ContextualPolicy, population: str, lineup: str, seed: int, matches: int
             ) -> dict:
    factory = env_factory_from_config({"env": "VectorArena",
                                       **policy_arena_config(policy).to_dict()})
    w, _ = sample_weights(POPULATIONS[population], 2, seed)
    ids = np.arange(len(w))
    demos = play_matches(policy, factory, deal(ids, matches, lineup, seed),
                         {int(u): w[u] for u in ids}, seed=seed)  # fmt: skip
    config = MatchConfig(seed=seed)
    out: dict = {"population": population, "seed": seed, "lineup": lineup}
    t0 = time.perf_counter()
    res = infer_matches(demos, policy, factory, config, progress=False)
    out["match_model"] = {**scores(res.posterior, w), "seconds": time.perf_counter() - t0}
    truth = known(w)
    if lineup == "random":
        for name, episodes, grid in (("oracle_21x128", 128, 21), ("oracle_41x256", 256, 41)):
            t0 = time.perf_counter()
            design = DesignConfig(episodes=episodes, grid=grid, max_slots=1024)
            model = build_match_response(policy, factory, design, truth, seed, False)
            post = AmortisedEstimator(model, config.amortised).infer_demos(demos)
            out[name] = {**scores(post, w), "seconds": time.perf_counter() - t0}
    else:
        t0 = time.perf_counter()
        slices = teammate_slices(policy, factory, config.design, truth, seed, False)
        share = teammate_mix(demos, truth, seed=seed)
        post = infer_per_player(demos, truth.players, share,
                                lambda s: mixed_model(slices, s), config.amortised,
                                slices[0].episodes)  # fmt: skip
        out["oracle_slices"] = {**scores(post, w), "seconds": time.perf_counter() - t0}
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--population", choices=tuple(POPULATIONS), default="derk")
    p.add_argument("--lineup", choices=("random", "teams"), default="random")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--matches", type=int, default=64, help="matches every player plays")
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = ContextualPolicy.load(DEFAULT_POLICY)
    rows = []
    for seed in args.seeds:
        rows.append(run_seed(policy, args.population, args.lineup, seed, args.matches))
        print(json.dumps(rows[-1]), flush=True)
    for model in [k for k in rows[0] if k not in ("population", "seed", "lineup")]:
        cells = []
        for metric in ("rho", "mae", "coverage", "width", "seconds"):
            v = np.array([r[model][metric] for r in rows])
            sd = v.std()  # as the experiments' tables (irl.experiments.tables)
            cells.append(f"{metric} {v.mean():.3f} +- {sd:.3f}")
        print(f"{model}: " + ", ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
