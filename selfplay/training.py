"""Self-play training of a contextual policy for the battle arena (Algorithm 2, lines 1-4).

One policy pi(a | s, w) learns for every reward weighting w at once: each episode every
learner gets a random one-hot w (Dirichlet with alpha -> 0), and is rewarded w . phi.
:class:`TrainConfig` (in :mod:`selfplay.train_config`) defaults to the recommended recipe,
the shipped policy's: ``mode="shared"`` lets all six units learn one network. With
``mode="frozen"`` (the paper's) one unit per arena learns and the other five are a frozen
copy of the learner, refreshed every 20 updates (Section 4.2.2); ``"pool"`` plays a pool of
past snapshots.

:func:`train` writes to ``config.out``: ``config.json``; ``progress.csv`` and TensorBoard
scalars under ``tb/`` (episode sub-reward returns per context archetype, win rate against
the heuristic bot, PPO debug figures, steps per second); ``checkpoint.pt`` every
``checkpoint_every`` updates (atomic; ``resume`` continues from it, losing at most one
interval); ``policy.pt``, the policy with its preset, observation layout and sub-reward
names; and a final evaluation report (``eval.json``, ``eval.md``): damage and healing
against heuristic bots across w_dmg. ``python -m selfplay.train`` is its command line.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from arena import OBSERVATION_NAMES, ArenaConfig, VectorArena
from arena.atomic import atomic_write_text
from arena.trained import policy_config
from selfplay.checkpoint import (
    ContextualPolicy,
    load_trainer_state,
    save_policy,
    save_trainer_state,
)
from selfplay.context import archetype_returns, context_sampler
from selfplay.evaluate import W_GRID, contextual_checks, evaluate_contextual, format_table
from selfplay.evaluate import win_rate as heuristic_win_rate
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig, PPOTrainer
from selfplay.progress_log import Logger, csv_fields
from selfplay.schedule import SelfPlayConfig, SelfPlayOpponent, learner_rows
from selfplay.train_config import (
    PAPER_RECIPE,
    RECOMMENDED,
    RECOMMENDED_PPO,
    TrainConfig,
    check_arena_choice,
    chosen_arena,
    command_line,
    to_args,
)

__all__ = [
    "EVAL_SPAWN_KEY", "PAPER_RECIPE", "RECOMMENDED", "RECOMMENDED_PPO", "Run", "TrainConfig",
    "UpdateHook", "build", "check_arena_choice", "chosen_arena", "command_line", "eval_seed",
    "finish_run", "git_commit", "load_arena_policy", "policy_arena_config", "policy_metadata",
    "progress_row", "seeded_act", "start_run", "to_args", "train", "train_loop",
    "train_policy",
]


UpdateHook = Callable[[ContextualActorCritic, int], None]
"""Called as ``hook(policy, update)`` after every update (e.g. to record a replay)."""

def policy_metadata(arena_config: ArenaConfig, ppo: PPOConfig, **extra: Any) -> dict:
    """What is stored beside the weights, so the policy only ever meets arenas it knows."""
    return {
        "env": "DerkArena-v0",
        "preset": ppo.preset,
        "observation_names": list(OBSERVATION_NAMES),
        "subreward_names": list(arena_config.subrewards),
        "arena_config": arena_config.to_dict(),
        # What irl.response and irl.compat read: the env the policy plays, tagged by type.
        "env_config": {"env": "VectorArena", **arena_config.to_dict()},
        "ppo_config": dataclasses.asdict(ppo),
        **extra,
    }


def policy_arena_config(policy: ContextualPolicy) -> ArenaConfig:
    """The arena a policy was trained in, from its checkpoint (``arena_config``, with its
    ``subreward_names``); the paper's for a file that stores neither (such files predate
    both keys, and were all trained in it). :func:`arena.trained.policy_config` reads it."""
    config = policy_config(policy)
    if config is None:
        raise ValueError(f"policy: expected a checkpoint's policy with a metadata dict, got "
                         f"{type(policy).__name__}")
    return config


def load_arena_policy(path: str | os.PathLike, config: ArenaConfig | None = None
                      ) -> ContextualPolicy:
    """pi(a | s, w) from a checkpoint, checked against the arena it will play in (``config``;
    default: the arena stored in the checkpoint, which must still be one the arena knows)."""
    if config is None:
        policy = ContextualPolicy.load(path, expect={"observation_names": list(OBSERVATION_NAMES)})
        policy_arena_config(policy)
        return policy
    expect = {"observation_names": list(OBSERVATION_NAMES),
              "subreward_names": list(config.subrewards)}
    return ContextualPolicy.load(path, expect=expect)


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def build(args: TrainConfig) -> tuple:
    """The PPO and self-play configurations, arenas, policy, trainer and opponent of a run."""
    ppo = args.ppo_config()
    selfplay = SelfPlayConfig(mode=args.mode, refresh_every=args.refresh_every)
    env = VectorArena(ppo.num_arenas, args.arena_config(), seed=args.seed)
    policy = ContextualActorCritic(env.observation_size, len(env.subreward_names),
                                   env.action_nvec, hidden_sizes=ppo.hidden_sizes,
                                   seed=args.seed)
    sampler = context_sampler(args.context, len(env.subreward_names), seed=args.seed)
    rows = learner_rows(ppo.num_arenas, selfplay.mode)
    opponent = None
    if selfplay.mode != "shared":
        opponent = SelfPlayOpponent(policy, ppo.num_arenas, selfplay, seed=args.seed)
    trainer = PPOTrainer(env, policy, ppo, sampler, seed=args.seed, learner_rows=rows,
                         opponent=opponent)
    return ppo, selfplay, env, policy, trainer, opponent


@dataclass
class Run:
    """Everything one training run holds while it trains."""

    config: TrainConfig
    out: Path
    ppo: PPOConfig
    selfplay: SelfPlayConfig
    env: VectorArena
    policy: ContextualActorCritic
    trainer: PPOTrainer
    opponent: SelfPlayOpponent | None
    commit: str | None
    start: float = 0.0  # perf_counter at the start, shifted back by a resumed run's time

    def save_checkpoint(self) -> None:
        save_trainer_state(self.out / "checkpoint.pt", {
            "trainer": self.trainer.state_dict(),
            "opponent": self.opponent.state_dict() if self.opponent is not None else None,
            "elapsed": time.perf_counter() - self.start,
        })

    def env_steps(self) -> int:
        return self.trainer.update * self.ppo.rollout_steps * self.ppo.num_arenas


def start_run(args: TrainConfig) -> Run:
    """Build the run, resume it from its checkpoint if asked, and write ``config.json``."""
    args.check_output()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    ppo, selfplay, env, policy, trainer, opponent = build(args)
    # The code that trains, not whatever is checked out at the end.
    run = Run(args, out, ppo, selfplay, env, policy, trainer, opponent, git_commit())
    ckpt = out / "checkpoint.pt"
    elapsed_before = 0.0
    if args.resume and ckpt.exists():
        state = load_trainer_state(ckpt)
        trainer.load_state_dict(state["trainer"])
        if opponent is not None:
            opponent.load_state_dict(state["opponent"], policy)
        elapsed_before = float(state["elapsed"])
        print(f"resumed from {ckpt} at update {trainer.update}", file=sys.stderr)
    elif args.resume:
        print(f"--resume: no checkpoint in {out}, starting fresh", file=sys.stderr)
    run_config = {"args": dataclasses.asdict(args), "ppo": dataclasses.asdict(ppo),
                  "selfplay": dataclasses.asdict(selfplay),
                  "arena": run.env.config.to_dict()}
    atomic_write_text(out / "config.json", json.dumps(run_config, indent=2, default=str))
    run.start = time.perf_counter() - elapsed_before
    return run


def progress_row(run: Run, stats: dict[str, Any]) -> dict[str, Any]:
    """One line of progress.csv: counters, returns per context archetype, PPO figures."""
    trainer, opponent = run.trainer, run.opponent
    arch = archetype_returns(stats["episodes"], run.env.subreward_names)
    row = {
        "update": trainer.update, "global_step": trainer.global_step,
        "env_steps": run.env_steps(), "time_s": time.perf_counter() - run.start,
        "sps": stats["sps"], "episode_return": stats["episode_return_mean"],
        "episode_length": stats["episode_length_mean"],
        "opponent_refreshes": opponent.refreshes if opponent else 0,
    }  # fmt: skip
    for a in run.env.subreward_names:
        for k in run.env.subreward_names:
            if a in arch:
                row[f"{a}_archetype_r_{k}"] = arch[a][k]
    for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac",
              "explained_variance"):
        row[k] = stats[k]
    every = run.config.eval_every
    if every and trainer.update % every == 0:
        seed = eval_seed(run.config.seed, trainer.update)
        row["win_rate_vs_heuristic"] = heuristic_win_rate(
            seeded_act(run.policy, seed), episodes=16, seed=seed, config=run.env.config)
    return row


def eval_seed(seed: int, update: int | None = None) -> int:
    """The seed of an evaluation: of the check after ``update``, or of the final one (None).
    Its own stream, SeedSequence(seed, spawn_key=(EVAL_SPAWN_KEY, ...)), apart from every
    training arena's (SeedSequence(seed)'s children) and from how far training went, so two
    runs of one command, or a resumed run and an uninterrupted one, log the same figures."""
    key = (EVAL_SPAWN_KEY,) if update is None else (EVAL_SPAWN_KEY, int(update))
    return int(np.random.SeedSequence(seed, spawn_key=key).generate_state(1)[0])


def seeded_act(policy: ContextualActorCritic, seed: int) -> Callable[..., np.ndarray]:
    """``policy.act`` sampling from its own generator seeded by ``seed`` (not torch's global
    one, whose state no run controls)."""
    generator = torch.Generator().manual_seed(int(seed))

    def act(obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        return policy.act(obs, w, mask, generator=generator)

    return act


def train_loop(run: Run, on_update: UpdateHook | None = None) -> float:
    """PPO updates until the step budget, logging and checkpointing; returns the seconds."""
    trainer, opponent, args = run.trainer, run.opponent, run.config
    names = run.env.subreward_names
    logger = Logger(run.out, trainer.update, csv_fields(names), trainer.global_step)
    bar = tqdm(total=trainer.num_updates, initial=trainer.update, desc="self-play", unit="upd",
               disable=args.quiet)
    while trainer.update < trainer.num_updates:
        stats = trainer.train_update()
        refreshed = opponent.maybe_refresh(run.policy, trainer.update) if opponent else False
        row = progress_row(run, stats)
        logger.log(row)
        bar.update(1)
        # Each archetype's return of its own sub-reward, e.g. dmg=-20.1 heal=3.0.
        own = {a[:8]: f"{row.get(f'{a}_archetype_r_{a}', float('nan')):.1f}" for a in names}
        bar.set_postfix(**own, sps=f"{stats['sps']:.0f}", refreshed=int(refreshed))
        if trainer.update % args.checkpoint_every == 0 or trainer.update == trainer.num_updates:
            run.save_checkpoint()
        if on_update is not None:
            on_update(run.policy, trainer.update)
    bar.close()
    logger.close()
    return time.perf_counter() - run.start


EVAL_SPAWN_KEY = 2**30
"""Spawn key of the final evaluation's seed, apart from every training arena's."""


def finish_run(run: Run, train_time: float) -> dict:
    """Evaluate against heuristic bots, save ``policy.pt`` with its card and the report."""
    args, trainer = run.config, run.trainer
    arena = run.env.config
    # Arenas the training never saw: its arenas are SeedSequence(seed)'s children.
    final_seed = eval_seed(args.seed)
    rows = evaluate_contextual(seeded_act(run.policy, final_seed), W_GRID,
                               episodes=args.eval_episodes, seed=final_seed, config=arena)
    checks = contextual_checks(rows)
    meta = policy_metadata(arena, run.ppo, context=args.context, seed=args.seed,
                           evaluation_seed=final_seed,
                           mode=run.selfplay.mode,
                           global_step=trainer.global_step, updates=trainer.update,
                           train_time_s=round(train_time, 1), commit=run.commit,
                           command=command_line(args), evaluation=rows, checks=checks)
    save_policy(run.out / "policy.pt", run.policy, meta)
    report = {"train_time_s": train_time, "global_step": trainer.global_step,
              "env_steps": run.env_steps(), "mode": run.selfplay.mode, "evaluation": rows,
              "checks": checks}  # fmt: skip
    atomic_write_text(run.out / "eval.json", json.dumps(report, indent=2))
    table = format_table(rows)
    md = (f"# Contextual evaluation against heuristic bots\n\n{args.eval_episodes} episodes "
          f"per row, learner = home_0 with w = (w_dmg, 1 - w_dmg).\n\n```\n{table}\n```\n\n"
          f"checks: {json.dumps(checks)}\n\ntraining: {train_time / 60:.1f} min, "
          f"{trainer.global_step:,} learner steps, mode {run.selfplay.mode}\n")
    atomic_write_text(run.out / "eval.md", md)
    if not args.quiet:
        print(table)
        print(f"checks: {checks}")
        print(f"training took {train_time / 60:.1f} min; policy saved to "
              f"{run.out / 'policy.pt'}")
    return report


def train(args: TrainConfig, on_update: UpdateHook | None = None) -> dict:
    """Train, checkpoint, evaluate and save the policy; returns the evaluation report. Torch
    runs ``args.threads`` threads meanwhile, and the caller's count again after."""
    before = torch.get_num_threads()
    try:
        run = start_run(args)
        return finish_run(run, train_loop(run, on_update))
    finally:
        torch.set_num_threads(before)


def train_policy(out_dir: str | os.PathLike, seed: int = 0, **overrides: Any) -> Path:
    """Train the Derk contextual policy with the recommended settings (TrainConfig's
    defaults; ``overrides`` replace any of them, e.g. ``**PAPER_RECIPE``) into
    ``out_dir/policy_training``; returns the path of ``policy.pt``."""
    run = Path(out_dir) / "policy_training"
    train(TrainConfig(out=str(run), seed=seed, **overrides))
    return run / "policy.pt"
