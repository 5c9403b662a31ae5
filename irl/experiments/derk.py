"""Section 4.2 end to end: population IRL for the Derk-style arena.

    python -m irl.experiments.derk --out runs/derk --policy derk_policy.pt
    python -m irl.experiments.derk --out runs/small --policy derk_policy.pt \\
        --users-scale 0.2 --episodes 32          # a couple of minutes on a laptop

1. load the contextual policy pi(a | s, w) (trained by ``python -m selfplay.train``; see
   :func:`selfplay.training.train_policy`);
2. simulate the population of Section 4.2.3: 20 users with w_dmg ~ Beta(127.2, 31.8) and 25
   with w_dmg ~ Beta(9.6, 17.8), 128 episodes each, the learner on unit home_0 and the
   other five units driven by the bot (the paper's heuristic bot by default);
3. recover every user's w with the Derk preset of Table 2 (I = 40, lr 0.1, N_sim 32, N_w 32,
   N_expert 32, U_IRL 1, no clamp);
4. report Pearson rho and MAE of w_dmg (paper: 0.9 and 0.08), time and env steps per user
   and peak memory, and write Figure 3's histograms and cross-plot, convergence plots and
   the recovered weights (CSV/JSON) to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import torch

from arena.config import PRESETS as ARENA_PRESETS
from arena.core import VectorArena
from irl.compat import check_match
from irl.gradient import IRLConfig
from irl.population import DERK_POPULATION
from irl.recovery import run_experiment
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config, train_policy


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m irl.experiments.derk", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument("--policy", help="contextual policy checkpoint (default: the one shipped "
                   "in irl/data, or a freshly trained one with --retrain)")
    p.add_argument("--retrain", action="store_true", help="train the contextual policy with "
                   "python -m selfplay.train first (5-10 min on 2 cores)")
    p.add_argument("--arena", choices=sorted(ARENA_PRESETS), default=None,
                   help="arena preset to play (default: the arena stored in the policy's "
                        "checkpoint, e.g. its sub-rewards)")
    p.add_argument("--users-scale", type=float, default=1.0, help="multiply both "
                   "sub-population sizes (20 and 25) by this, e.g. 0.2 -> 4 + 5 users")
    p.add_argument("--episodes", type=int, default=128, help="expert episodes per user "
                   "(paper: 128)")
    p.add_argument("--iterations", type=int, help="IRL iterations (default: Table 2's 40)")
    p.add_argument("--n-sim", type=int, help="episodes simulated per user per iteration "
                   "(default: Table 2's 32)")
    p.add_argument("--seed", type=int, default=0, help="seed of the population and the IRL")
    p.add_argument("--bot", choices=sorted(BOTS), default="heuristic",
                   help="policy of the five other units (paper: heuristic)")
    p.add_argument("--shard-size", type=int, help="users per batched rollout")
    p.add_argument("--save-demos", action="store_true", help="also write the population's "
                   "full episodes to OUT/demos.npz (about 6 MB per user at 128 episodes)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: "
                   "the policy's batches are small, and more threads mostly wait on each "
                   "other, many times slower on a busy machine)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    out = Path(args.out)
    if args.policy is None:
        if args.retrain or not DEFAULT_POLICY.exists():
            args.policy = str(train_policy(out, seed=args.seed))
        else:
            args.policy = str(DEFAULT_POLICY)
    try:
        policy = ContextualPolicy.load(args.policy)
        arena_cfg = policy_arena_config(policy) if args.arena is None else \
            ARENA_PRESETS[args.arena]
        check_match(policy, lambda n: VectorArena(n, arena_cfg))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    names = tuple(arena_cfg.subrewards)
    if len(names) != 2:
        # The population's Beta draws are of w_0 (the paper's w_dmg), with w_1 = 1 - w_0.
        print(f"error: the Derk population weighs two sub-rewards, arena has {names}",
              file=sys.stderr)
        return 2

    subpops = [sp.scaled(args.users_scale) for sp in DERK_POPULATION]
    config = IRLConfig.derk()
    if args.iterations is not None:
        config = replace(config, iterations=args.iterations)
    if args.n_sim is not None:
        config = replace(config, n_sim=args.n_sim, n_w=min(config.n_w, args.n_sim))
    summary, _, _ = run_experiment(
        policy, out, arena_cfg, subpops, episodes=args.episodes, config=config, seed=args.seed,
        bot_name=args.bot, shard_size=args.shard_size, progress=not args.no_progress,
        save_all_demos=args.save_demos, policy_path=args.policy)
    print(f"{'users':>24}: {summary['users']} "
          f"({', '.join(f'{sp.name} {sp.size}' for sp in subpops)})")
    for key in ("rho_w_dmg", "mae_w_dmg", "seconds_per_user", "env_steps_per_user",
                "learner_steps_per_user", "population_seconds", "peak_memory_mb"):
        print(f"{key:>24}: {summary[key]:.4g}")
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
