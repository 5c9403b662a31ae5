"""How well a contextual policy lets IRL recover players' weights: floor and accuracy.

    python benchmarks/validate_policy.py --policy P --out runs/val_P [--seeds 100]
        [--populations derk spread greedy] [--episodes 128] [--grid 41] [--design-episodes 256]
        [--response FILE [FILE]] [--gradient-seeds 0 1 2]

For one policy: its response models (irl.response: sampling, and with ``greedy`` in the
populations also acting greedily) on a design of w against heuristic bots, the
identifiability diagnostic of the sampling one (irl.diagnose: the mean standard-error floor
for 128 episodes over w_0 in [0, 1]), then for every population and seed asked for, players
simulated with known w and inferred by the amortised estimator (irl.amortised, both models
when there are two): Pearson rho and MAE of w_0, 90% coverage and mean interval width.

Populations: ``derk`` the paper's two sub-populations at its size (45 players), ``spread``
40 players with w_0 ~ Beta(1, 1), ``greedy`` the paper's population acting greedily (the
policy's most likely action), ``random25`` the paper's population taking a uniformly random
valid action 25% of the time, ``random15`` 15% of the time, ``mixed`` the ``derk`` and
``random25`` players of a seed together (a population of two kinds). With response models at two
or more rates of random actions (``--response`` with ``irl.response --epsilon`` models)
every player's rate is inferred too, and its median, the coverage of the true rate by the
90% intervals and the mean probability of the greedy level are printed. Seeds: 100 and
101 are validation seeds (choose variants there); 0-4 are the reported ones. Every
population file and response model is cached in ``--out``, so a rerun only computes what
is missing. Writes
``validation_<populations>_<seeds>.json``. ``--response`` uses the given response models
(e.g. the shipped ones: sampling first, then greedy) instead of building them;
``--gradient-seeds`` also runs gradient IRL (Algorithm 2, Table 2's Derk settings) on the
very same players' episodes of those seeds, for a side-by-side comparison.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from arena import VectorArena
from arena.atomic import atomic_write, atomic_write_text
from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.diagnose import diagnose_returns
from irl.gradient import IRLConfig, solve_population
from irl.metrics import interval_scores
from irl.population import DERK_POPULATION, SubPopulation, simulate_population
from irl.response import DesignConfig, ResponseModel, build_response, load_response
from irl.response.rationality import RandomActing
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config

SPREAD = (SubPopulation("spread", 40, "beta", (1.0, 1.0)),)
# name: (sub-populations, acting greedily, rate of uniformly random actions)
POPULATIONS = {"derk": (DERK_POPULATION, False, 0.0), "spread": (SPREAD, False, 0.0),
               "greedy": (DERK_POPULATION, True, 0.0),
               "random25": (DERK_POPULATION, False, 0.25),
               "random15": (DERK_POPULATION, False, 0.15)}


def response(policy: ContextualPolicy, factory, path: Path, grid: int, episodes: int,
             greedy: bool) -> tuple[ResponseModel, float]:
    if path.exists():
        return load_response(path, policy), 0.0
    t0 = time.perf_counter()
    model = build_response(policy, factory, DesignConfig(episodes=episodes, grid=grid,
                                                         deterministic=greedy),
                           bot=HeuristicBot(), progress=False)
    model.save(path)
    return model, time.perf_counter() - t0


MIXED = ("derk", "random25")
"""The ``mixed`` population: these two of one seed together (the policy's players first)."""


def population(policy: ContextualPolicy, factory, k: int, name: str, seed: int,
               episodes: int, cache: Path) -> tuple[np.ndarray, np.ndarray]:
    if name == "mixed":
        parts = [population(policy, factory, k, n, seed, episodes, cache) for n in MIXED]
        return tuple(np.concatenate(x) for x in zip(*parts, strict=True))  # type: ignore
    path = cache / f"{name}_{episodes}_seed{seed}.npz"
    if not path.exists():
        subpops, greedy, eps = POPULATIONS[name]
        # Random-acting players: their own seeded generator per population.
        player = RandomActing(policy, eps, seed=1000 + seed) if eps else policy
        pop = simulate_population(player, factory, k, subpops, episodes=episodes, seed=seed,
                                  bot=HeuristicBot(), lean=True, deterministic=greedy)
        atomic_write(path, lambda f, p=pop: np.savez(f, weights=p.weights, returns=p.returns))
    with np.load(path, allow_pickle=False) as z:
        return z["weights"], z["returns"]


def score(est: AmortisedEstimator, weights: np.ndarray, returns: np.ndarray,
          rate: float | None, population_prior: bool = False) -> dict:
    """rho, MAE, coverage and width of w_0; with a rate axis, how well each player's rate
    of random actions is recovered (``rate``: the truth, None for greedy players)."""
    stats = est.stats(returns)
    post = est.infer(stats, est.fit_level_prior(stats) if population_prior else None)
    out = interval_scores(weights[:, 0], post.mean[:, 0], post.lower[:, 0], post.upper[:, 0])
    eps = post.epsilon()
    if eps is not None:
        out |= {"eps_median": float(np.median(eps[0])), "p_greedy": float(eps[3].mean())}
        if rate is not None:
            out["eps_coverage"] = float(np.mean((eps[1] <= rate) & (rate <= eps[2])))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True)
    p.add_argument("--out", required=True, help="cache and result folder")
    p.add_argument("--seeds", type=int, nargs="+", default=[100])
    p.add_argument("--populations", nargs="+", default=["derk"],
                   choices=[*POPULATIONS, "mixed"])
    p.add_argument("--episodes", type=int, default=128, help="episodes per player")
    p.add_argument("--grid", type=int, default=21, help="design points of the response")
    p.add_argument("--design-episodes", type=int, default=256)
    p.add_argument("--response", nargs="+", help="response model files to use (sampling, "
                   "then greedy) instead of building them")
    p.add_argument("--epsilon-step", type=float, default=AmortisedConfig().epsilon_step,
                   help="grid of the continuous rate axis between --response models at "
                   "several rates of random actions (0: only the simulated rates)")
    p.add_argument("--epsilon-prior", choices=("spike", "uniform"),
                   default=AmortisedConfig().epsilon_prior, help="prior over the rate axis")
    p.add_argument("--population-prior", action="store_true", help="fit the prior over the "
                   "levels to each population (AmortisedEstimator.fit_level_prior)")
    p.add_argument("--gradient-seeds", type=int, nargs="*", default=[],
                   help="seeds on which gradient IRL runs on the same players too")
    args = p.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    policy = ContextualPolicy.load(args.policy)
    arena = policy_arena_config(policy)
    k = len(arena.subrewards)

    def factory(n: int) -> VectorArena:
        return VectorArena(n, arena)

    tag = f"{args.grid}x{args.design_episodes}"
    if args.response:
        models = [load_response(f, policy) for f in args.response]
        sampled, t_s, t_g, tag = models[0], 0.0, 0.0, ",".join(args.response)
    else:
        sampled, t_s = response(policy, factory, out / f"response_{tag}.npz", args.grid,
                                args.design_episodes, greedy=False)
        models, t_g = [sampled], 0.0
    if "greedy" in args.populations and not args.response:
        greedy, t_g = response(policy, factory, out / f"response_greedy_{tag}.npz", args.grid,
                               args.design_episodes, greedy=True)
        models.append(greedy)
    d = diagnose_returns(sampled.design, sampled.returns, sampled.subreward_names, 128)
    result: dict = {"policy": args.policy, "subrewards": list(arena.subrewards),
                    "response": tag, "response_seconds": [t_s, t_g],
                    "diagnostic": d.summary(), "floor": d.floor.tolist(), "populations": {}}
    print(f"{args.policy}: mean standard-error floor (128 episodes) "
          f"{d.summary()['mean_floor']:.4f}, max {d.summary()['max_floor']:.3f}", flush=True)
    est = AmortisedEstimator(models, AmortisedConfig(epsilon_step=args.epsilon_step,
                                                     epsilon_prior=args.epsilon_prior))
    for name in args.populations:
        rows = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            w, r = population(policy, factory, k, name, seed, args.episodes, out)
            _, greedy, rate = POPULATIONS.get(name, ((), False, None))
            row = {"seed": seed, **score(est, w, r, None if greedy else rate,
                                         args.population_prior),
                   "seconds": time.perf_counter() - t0}
            if seed in args.gradient_seeds:
                res = solve_population({u: r[u] for u in range(len(r))}, policy, factory,
                                       IRLConfig.derk(), seed=seed, bot=HeuristicBot(),
                                       progress=False)  # fmt: skip
                g = interval_scores(w[:, 0], res.weights[:, 0], res.weights[:, 0],
                                    res.weights[:, 0])  # fmt: skip
                row |= {"gradient_rho": g["rho"], "gradient_mae": g["mae"],
                        "gradient_seconds": res.seconds}
            rows.append(row)
            print(f"  {name} seed {seed}: rho {row['rho']:.4f} MAE {row['mae']:.4f} "
                  f"coverage {row['coverage']:.2f} width {row['width']:.3f} "
                  + (f"rate {row['eps_median']:.3f} ("
                     + (f"covered {row['eps_coverage']:.2f}, " if "eps_coverage" in row else "")
                     + f"p greedy {row['p_greedy']:.2f}) " if "eps_median" in row else "")
                  +
                  f"({row['seconds']:.0f} s)" + (f"; gradient IRL rho {row['gradient_rho']:.4f}"
                  f" MAE {row['gradient_mae']:.4f} ({row['gradient_seconds']:.0f} s)"
                  if "gradient_rho" in row else ""), flush=True)  # fmt: skip
        agg = {key: (float(np.mean([x[key] for x in rows if key in x])),
                     float(np.std([x[key] for x in rows if key in x], ddof=1))
                     if sum(key in x for x in rows) > 1 else 0.0)
               for key in ("rho", "mae", "coverage", "width", "gradient_rho", "gradient_mae",
                           "eps_median", "eps_coverage", "p_greedy")
               if any(key in x for x in rows)}  # fmt: skip
        result["populations"][name] = {"seeds": rows, "mean_sd": agg}
        print(f"  {name}: " + "  ".join(f"{key} {m:.4f} +- {s:.4f}"
                                         for key, (m, s) in agg.items()), flush=True)
    stem = "_".join(args.populations) + "_" + "_".join(map(str, args.seeds)) + (
        f"_{len(models)}models_step{args.epsilon_step:g}_{args.epsilon_prior}"
        + ("_population" if args.population_prior else ""))
    atomic_write_text(out / f"validation_{stem}.json", json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
