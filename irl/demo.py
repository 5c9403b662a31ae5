"""The toolkit's main job on its built-in default: a population's reward weights, inferred.

    python -m irl.demo [--out runs/demo]

1. load the contextual policy shipped with the package (``irl/data/derk_policy.pt``, trained
   by ``python -m selfplay.train``; ``--retrain`` trains a fresh one instead);
2. simulate a population of players with known weights: the paper's two sub-populations
   (w_dmg ~ Beta(127.2, 31.8), attackers, and Beta(9.6, 17.8), healers), each player's
   episodes played by the contextual policy on unit home_0 against heuristic bots;
3. infer every player's w = (w_dmg, w_heal) with population IRL (Table 2's Derk preset,
   all players solved side by side in one batched rollout);
4. print true and recovered weights, Pearson rho, MAE and the time per player; write the
   Figure 3 plots, convergence plots and results CSV/JSON; and record one attacker-leaning
   and one healer-leaning player's episode next to an episode of the policy at the
   recovered weights, as rerun recordings to open with ``rerun FILE.rrd``.

The defaults are sized to finish in a few minutes on a 2-core laptop CPU; ``--full`` runs
the paper's sizes (45 players, 128 episodes each, N_sim = 32).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from arena import PAPER, VectorArena
from arena.atomic import atomic_write_text
from irl.compat import check_match
from irl.gradient import IRLConfig
from irl.population import DERK_POPULATION
from irl.recovery import run_experiment
from irl.shipped import SHIPPED_POLICY
from replays import play_episode, write_recording
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import train_policy


def load_or_train(args: argparse.Namespace, out: Path) -> tuple[ContextualPolicy, str]:
    if args.policy:
        return ContextualPolicy.load(args.policy), args.policy
    if args.retrain or not SHIPPED_POLICY.exists():
        why = "--retrain" if args.retrain else f"no shipped policy at {SHIPPED_POLICY}"
        print(f"training a contextual policy ({why}); this takes about 20-30 minutes on a "
              "2-core CPU", file=sys.stderr)
        path = train_policy(out, seed=args.seed)
        return ContextualPolicy.load(path), str(path)
    return ContextualPolicy.load(SHIPPED_POLICY), str(SHIPPED_POLICY)


def record_pairs(policy: ContextualPolicy, pop, weights: np.ndarray, out: Path,
                 seed: int) -> list[Path]:
    """One rerun file per chosen player: their episode beside the inferred policy's."""
    bot = HeuristicBot()
    paths = []
    true_d = pop.weights[:, 0]
    for tag, j in (("attacker", int(np.argmax(true_d))), ("healer", int(np.argmin(true_d)))):
        w_true, w_hat = pop.weights[j], weights[j]
        info = {"user": int(pop.user_ids[j]), "w_true": w_true.tolist(),
                "w_recovered": w_hat.tolist()}
        expert = play_episode({0: policy}, PAPER, seed=seed + j, weights=w_true, others=bot,
                              info={**info, "role": "player"})
        inferred = play_episode({0: policy}, PAPER, seed=seed + j, weights=w_hat, others=bot,
                                info={**info, "role": "policy at recovered w"})
        path = write_recording(out / f"replay_{tag}_user{pop.user_ids[j]}.rrd",
                               {"player": expert, "inferred": inferred},
                               name=f"{tag} user {pop.user_ids[j]}")
        if path is not None:
            paths.append(path)
    return paths


def print_table(pop, weights: np.ndarray, summary: dict) -> None:
    order = np.argsort(pop.weights[:, 0])
    print(f"\n{'player':>6} {'group':>9} {'true w_dmg':>10} {'recovered':>9} {'error':>6}")
    for j in order:
        t, r = pop.weights[j, 0], weights[j, 0]
        print(f"{pop.user_ids[j]:>6} {pop.labels[j]:>9} {t:>10.3f} {r:>9.3f} {r - t:>+6.3f}")
    print(f"\nPearson rho(w_dmg) = {summary['rho_w_dmg']:.3f}   (paper: 0.90)")
    print(f"MAE(w_dmg)         = {summary['mae_w_dmg']:.3f}   (paper: 0.08)")
    print(f"IRL time per player = {summary['seconds_per_user']:.1f} s on this CPU "
          f"({summary['env_steps_per_user']:,.0f} env steps each; paper: ~11 min on a P100)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m irl.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--policy", default=None, help="use this checkpoint, not the shipped one")
    p.add_argument("--retrain", action="store_true",
                   help="train a fresh contextual policy first (20-30 min on 2 cores)")
    p.add_argument("--users-scale", type=float, default=1.0,
                   help="scale both sub-populations (default 1.0: 20 + 25 players)")
    p.add_argument("--episodes", type=int, default=64,
                   help="recorded episodes per player (default 64; paper 128)")
    p.add_argument("--n-sim", type=int, default=16,
                   help="episodes simulated per player per IRL iteration (default 16; paper 32)")
    p.add_argument("--iterations", type=int, default=None,
                   help="IRL iterations (default: Table 2's 40)")
    p.add_argument("--full", action="store_true",
                   help="the paper's sizes: 128 episodes per player, N_sim = 32")
    p.add_argument("--seed", type=int, default=0, help="seed of the population and the IRL")
    p.add_argument("--no-replays", action="store_true", help="skip the rerun recordings")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    args = p.parse_args(argv)
    if args.full:
        args.episodes, args.n_sim = 128, 32
    if min(args.episodes, args.n_sim) < 1 or args.users_scale <= 0:
        p.error("--episodes and --n-sim must be >= 1 and --users-scale > 0")
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    try:
        policy, policy_path = load_or_train(args, out)
        check_match(policy, lambda n: VectorArena(n, PAPER))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    config = replace(IRLConfig.derk(), n_sim=args.n_sim, n_w=min(32, args.n_sim))
    if args.iterations is not None:
        config = replace(config, iterations=args.iterations)
    subpops = [sp.scaled(args.users_scale) for sp in DERK_POPULATION]
    print(f"policy: {policy_path}\nplayers: "
          + ", ".join(f"{sp.size} {sp.name}" for sp in subpops)
          + f"; {args.episodes} episodes each; IRL: {config.iterations} iterations x "
          f"{config.n_sim} simulated episodes per player")
    summary, pop, result = run_experiment(
        policy, out, PAPER, subpops, episodes=args.episodes, config=config, seed=args.seed,
        progress=not args.no_progress, policy_path=policy_path)
    weights = result.weights
    print_table(pop, weights, summary)
    replays = [] if args.no_replays else record_pairs(policy, pop, weights, out, args.seed)
    total = time.perf_counter() - start
    print(f"\nwrote to {out}/: recovered_weights.csv, recovered_weights.json, summary.json, "
          "population_histograms.png, cross_plot.png, convergence_user_*.png")
    for path in replays:
        print(f"replay: {path}   view with: rerun {path}")
    print(f"total time: {total / 60:.1f} min")
    atomic_write_text(out / "demo.json", json.dumps({"total_seconds": total, **{
        k: summary[k] for k in ("rho_w_dmg", "mae_w_dmg", "seconds_per_user", "users")}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
