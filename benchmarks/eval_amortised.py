"""Accuracy and calibration of amortised IRL on simulated populations with known w.

    python benchmarks/eval_amortised.py simulate --cache runs/amortised_pops
    python benchmarks/eval_amortised.py evaluate --cache runs/amortised_pops
        --response runs/shipped.response.npz

``simulate`` records the populations once with the shipped policy (returns only), one file
per (population, seed): the paper's Derk population at 128 episodes per player (its first 64
episodes are the 64-episode population: episode k of user u is seeded by (seed, u, 3, k)
alone), a population spread over [0, 1] (40 players, w_dmg ~ Beta(1, 1)), the paper's
population acting greedily and the paper's population taking a uniformly random action 25%
of the time (:class:`irl.response.rationality.RandomActing`), each at seeds 0, 1, 2 (reported) and
100 (validation: any tuning is chosen there, never on a reported seed), and two larger
validation populations (seed 101: 160 players with w_dmg ~ Beta(1, 1), as the policy and
acting greedily). ``evaluate`` infers every player with :mod:`irl.amortised` and prints rho,
MAE, 90% coverage and the mean interval width of w_dmg, as mean +- sd over the seeds asked
for.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from arena import PAPER, VectorArena
from arena.atomic import atomic_write
from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.metrics import interval_scores
from irl.population import DERK_POPULATION, SubPopulation, simulate_population
from irl.response import load_response
from irl.response.rationality import RandomActing
from irl.shipped import PAPER_PAIR_POLICY
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy

SPREAD = (SubPopulation("spread", 40, "beta", (1.0, 1.0)),)
VALIDATION = (SubPopulation("val", 160, "beta", (1.0, 1.0)),)
# name: (sub-populations, episodes simulated, episodes used, greedy players, random rate)
POPULATIONS = {
    "derk64": (DERK_POPULATION, 128, 64, False, 0.0),
    "derk128": (DERK_POPULATION, 128, 128, False, 0.0),
    "spread64": (SPREAD, 64, 64, False, 0.0),
    "greedy64": (DERK_POPULATION, 64, 64, True, 0.0),
    "random64": (DERK_POPULATION, 64, 64, False, 0.25),
    # validation only (seed 101): 160 players spread over [0, 1], as the policy and greedy
    "val64": (VALIDATION, 64, 64, False, 0.0),
    "valgreedy64": (VALIDATION, 64, 64, True, 0.0),
}
REPORTED_SEEDS = (0, 1, 2)
VALIDATION_SEED = 100
LARGE_VALIDATION_SEED = 101


def cache_file(cache: Path, name: str, seed: int) -> Path:
    subpops, sim_eps, _, greedy, eps = POPULATIONS[name]
    stem = (f"{subpops[0].name}_{sim_eps}{'_greedy' if greedy else ''}"
            f"{f'_random{eps:g}' if eps else ''}_seed{seed}")
    return cache / f"{stem}.npz"


def simulate(cache: Path, seeds: list[int]) -> None:
    policy = ContextualPolicy.load(PAPER_PAIR_POLICY)
    for name, (subpops, sim_eps, _, greedy, eps) in POPULATIONS.items():
        for seed in seeds:
            path = cache_file(cache, name, seed)
            if path.exists() or (subpops is VALIDATION) != (seed == LARGE_VALIDATION_SEED):
                continue
            # Players acting randomly at rate eps: their own seeded generator per population.
            player = RandomActing(policy, eps, seed=1000 + seed) if eps else policy
            pop = simulate_population(player, lambda n: VectorArena(n, PAPER), 2, subpops,
                                      episodes=sim_eps, seed=seed, bot=HeuristicBot(),
                                      lean=True, deterministic=greedy)  # fmt: skip
            atomic_write(path, lambda f, p=pop: np.savez(f, weights=p.weights,
                                                         returns=p.returns))  # fmt: skip
            print(f"simulated {path.name}", flush=True)


def evaluate_one(est: AmortisedEstimator, cache: Path, name: str, seed: int) -> dict:
    use_eps = POPULATIONS[name][2]
    with np.load(cache_file(cache, name, seed), allow_pickle=False) as z:
        w_true, returns = z["weights"], z["returns"][:, :use_eps]
    post = est(returns)
    scores = interval_scores(w_true[:, 0], post.mean[:, 0], post.lower[:, 0], post.upper[:, 0])
    return {**scores, "wide": float(np.mean(post.wide)),
            **{f"p_{lv}": float(post.rationality[:, i].mean())
               for i, lv in enumerate(post.levels) if len(post.levels) > 1}}


def evaluate(cache: Path, responses: list[Path], seeds: list[int], config: AmortisedConfig
             ) -> dict:
    est = AmortisedEstimator([load_response(r) for r in responses], config)
    print(f"levels {est.levels}, smoother {est.smoothed.smoother} (degree "
          f"{est.smoothed.degree}), {len(est.features.names)} features")
    table = {}
    for name in POPULATIONS:
        rows = [evaluate_one(est, cache, name, s) for s in seeds
                if cache_file(cache, name, s).exists()
                and (POPULATIONS[name][0] is VALIDATION) == (s == LARGE_VALIDATION_SEED)]
        if not rows:
            continue
        table[name] = {k: (float(np.mean([r[k] for r in rows])),
                           float(np.std([r[k] for r in rows], ddof=1)) if len(rows) > 1
                           else float("nan")) for k in rows[0]}  # fmt: skip
        cells = "  ".join(f"{k} {m:.3f} +- {s:.3f}" for k, (m, s) in table[name].items())
        print(f"{name:>9} ({len(rows)} seeds)  {cells}")
    return table


def calibration(cache: Path, responses: list[Path], seeds: list[int], config: AmortisedConfig,
                out: Path) -> None:
    """Observed coverage at several credible levels, per population, as a plot."""
    from dataclasses import replace

    from irl.plots import plot_calibration

    models = [load_response(r) for r in responses]
    levels = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
    for name in ("derk64", "spread64", "greedy64"):
        cover = []
        for lv in levels:
            est = AmortisedEstimator(models, replace(config, level=lv))
            cover.append(float(np.mean([evaluate_one(est, cache, name, s)["coverage"]
                                        for s in seeds])))  # fmt: skip
        plot_calibration(out / f"calibration_{name}.png", levels, cover, label=name)
        print(f"calibration {name}: " + ", ".join(f"{lv:.2f}->{c:.2f}"
                                                  for lv, c in zip(levels, cover, strict=True)))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=("simulate", "evaluate"))
    p.add_argument("--cache", default="runs/amortised_pops", help="population files")
    p.add_argument("--response", nargs="+", help="response model file(s) (evaluate; one per "
                   "rationality level)")
    p.add_argument("--seeds", type=int, nargs="*", help="default: 0 1 2 (evaluate), "
                   "0 1 2 100 (simulate)")
    p.add_argument("--validation", action="store_true", help="evaluate on the validation "
                   "seeds only (100, and 101 for the 160-player populations)")
    p.add_argument("--config", default="{}", help="JSON overrides of AmortisedConfig")
    p.add_argument("--calibration", help="folder for calibration plots (coverage at levels "
                   "0.5-0.95) of derk64, spread64 and greedy64")
    args = p.parse_args()
    torch.set_num_threads(1)
    cache = Path(args.cache)
    if args.mode == "simulate":
        simulate(cache, args.seeds or [*REPORTED_SEEDS, VALIDATION_SEED,
                                       LARGE_VALIDATION_SEED])
        return 0
    seeds = [VALIDATION_SEED, LARGE_VALIDATION_SEED] if args.validation else (
        args.seeds or list(REPORTED_SEEDS))
    config = AmortisedConfig(**json.loads(args.config))
    evaluate(cache, [Path(r) for r in args.response], seeds, config)
    if args.calibration:
        calibration(cache, [Path(r) for r in args.response], seeds, config,
                    Path(args.calibration))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
