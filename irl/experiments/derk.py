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
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from arena.cli import (
    dataclass_parser,
    fields_help,
    option,
    parse_dataclass,
    parse_overrides,
    positive_int,
    positive_number,
)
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

PROG = ("irl.experiments.derk", "crlirl-derk")


@dataclass(frozen=True)
class DerkOptions:
    """One run of ``python -m irl.experiments.derk``."""

    out: str
    """Output directory (created)."""
    policy: str | None = None
    """Contextual policy checkpoint (default: the one shipped in irl/data, or a freshly
    trained one with --retrain)."""
    retrain: bool = False
    """Train the contextual policy with python -m selfplay.train first (5-10 min on 2 cores)."""
    arena: str | None = field(default=None, metadata=option(choices=tuple(sorted(ARENA_PRESETS))))
    """Arena preset to play (default: the arena stored in the policy's checkpoint, e.g. its
    sub-rewards)."""
    users_scale: float = 1.0
    """Multiply both sub-population sizes (20 and 25) by this, e.g. 0.2 -> 4 + 5 users."""
    episodes: int = 128
    """Expert episodes per user (the paper: 128)."""
    irl: tuple[str, ...] = field(default=(), metadata=option(nargs="*", metavar="KEY=VALUE"))
    """IRLConfig fields to override after Table 2's Derk column, e.g. --irl average_last=10."""
    iterations: int | None = None
    """IRL iterations (default: Table 2's 40); shorthand for --irl iterations=N."""
    n_sim: int | None = None
    """Episodes simulated per user per iteration (default: Table 2's 32; N_w follows it
    down); shorthand for --irl n_sim=N n_w=min(32, N)."""
    seed: int = 0
    """Seed of the population and the IRL."""
    bot: str = field(default="heuristic", metadata=option(choices=tuple(sorted(BOTS))))
    """Policy of the five other units (the paper: heuristic)."""
    shard_size: int | None = None
    """Users per batched rollout."""
    save_demos: bool = False
    """Also write the population's full episodes to OUT/demos.npz (about 6 MB per user at
    128 episodes)."""
    threads: int = 1
    """Torch CPU threads (1: the policy's batches are small, and more threads mostly wait on
    each other, many times slower on a busy machine)."""
    workers: int = 0
    """Processes solving round-robin shards of the users side by side (0: one per usable
    CPU); every user's result is the same with any count."""
    no_progress: bool = False
    """Hide progress bars."""

    def __post_init__(self) -> None:
        positive_int("DerkOptions", "episodes", self.episodes)
        positive_int("DerkOptions", "threads", self.threads)
        if self.workers < 0:
            raise ValueError(f"DerkOptions.workers must be >= 0, got {self.workers}")
        if self.shard_size is not None:
            positive_int("DerkOptions", "shard_size", self.shard_size)
        positive_number("DerkOptions", "users_scale", self.users_scale)
        self.irl_config()  # a bad --irl item fails here, before any work

    def irl_config(self) -> IRLConfig:
        """Table 2's Derk column with this run's changes."""
        config = IRLConfig.derk()
        if self.iterations is not None:
            config = replace(config, iterations=self.iterations)
        if self.n_sim is not None:
            config = replace(config, n_sim=self.n_sim, n_w=min(config.n_w, self.n_sim))
        try:
            return replace(config, **parse_overrides(IRLConfig, self.irl, option="--irl"))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--irl: {exc}") from None


def build_parser() -> argparse.ArgumentParser:
    return dataclass_parser(DerkOptions, PROG, __doc__, epilog=fields_help(
        IRLConfig, "IRLConfig fields for --irl KEY=VALUE (Table 2's Derk column):",
        values=IRLConfig.derk()))  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_dataclass(build_parser(), DerkOptions, argv, folders=("out",))
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    policy_path = args.policy
    if policy_path is None:
        if args.retrain or not DEFAULT_POLICY.exists():
            policy_path = str(train_policy(out, seed=args.seed))
        else:
            policy_path = str(DEFAULT_POLICY)
    try:
        policy = ContextualPolicy.load(policy_path)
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
    summary, _, _ = run_experiment(
        policy, out, arena_cfg, subpops, episodes=args.episodes, config=args.irl_config(),
        seed=args.seed, bot_name=args.bot, shard_size=args.shard_size,
        progress=not args.no_progress, save_all_demos=args.save_demos, policy_path=policy_path,
        workers=args.workers)
    print(f"{'users':>24}: {summary['users']} "
          f"({', '.join(f'{sp.name} {sp.size}' for sp in subpops)})")
    for key in ("rho_w_dmg", "mae_w_dmg", "seconds_per_user", "env_steps_per_user",
                "learner_steps_per_user", "population_seconds", "peak_memory_mb"):
        print(f"{key:>24}: {summary[key]:.4g}")
    print(f"results in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
