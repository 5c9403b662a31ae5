"""Train a contextual policy for the battle arena by self-play (Algorithm 2, lines 1-4).

    python -m selfplay.train --preset derk --out runs/derk

One policy pi(a | s, w) learns for every reward weighting w at once: each episode every unit
gets a random one-hot w (Dirichlet with alpha -> 0), and the learner is rewarded w . phi with
phi = (r_dmg, r_heal). By default one unit per arena learns and the other five are a frozen
copy of the learner, refreshed every 20 updates (Section 4.2.2); ``--mode pool`` plays a pool
of past snapshots, ``--mode shared`` lets all six units learn with one shared network.

Writes to --out: ``config.json``; ``progress.csv`` and TensorBoard scalars under ``tb/``
(episode sub-reward returns per context archetype, win rate against the heuristic bot, PPO
debug figures, steps per second); ``checkpoint.pt`` every --checkpoint-every updates (atomic;
``--resume`` continues from it, losing at most one interval); ``policy.pt``, the policy with
its preset, observation layout and sub-reward names; and a final evaluation report
(``eval.json``, ``eval.md``): damage and healing against heuristic bots across w_dmg.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from arena import OBSERVATION_NAMES, PAPER, ArenaConfig, VectorArena
from arena.atomic import atomic_write_text
from selfplay.checkpoint import (
    ContextualPolicy,
    load_trainer_state,
    save_policy,
    save_trainer_state,
)
from selfplay.context import ContextSampler, archetype_returns
from selfplay.evaluate import W_GRID, contextual_checks, evaluate_contextual, format_table
from selfplay.evaluate import win_rate as heuristic_win_rate
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PRESETS, PPOConfig, PPOTrainer
from selfplay.schedule import MODES, SelfPlayConfig, SelfPlayOpponent, learner_rows

# The settings the shipped policy and the README's figures come from (see the README).
RECOMMENDED = ["--mode", "shared", "--total-steps", "10000000", "--ppo",
               "episodes_per_update=1", "norm_adv_per_context=true"]

CSV_FIELDS = (
    "update", "global_step", "env_steps", "time_s", "sps", "episode_return", "episode_length",
    "dmg_archetype_r_dmg", "heal_archetype_r_heal", "dmg_archetype_r_heal",
    "heal_archetype_r_dmg", "win_rate_vs_heuristic", "policy_loss", "value_loss", "entropy",
    "approx_kl", "clipfrac", "explained_variance", "opponent_refreshes",
)


def policy_metadata(arena_config: ArenaConfig, ppo: PPOConfig, **extra: Any) -> dict:
    """What is stored beside the weights, so the policy only ever meets arenas it knows."""
    return {
        "env": "DerkArena-v0",
        "preset": ppo.preset,
        "observation_names": list(OBSERVATION_NAMES),
        "subreward_names": list(arena_config.subrewards),
        "arena_config": arena_config.to_dict(),
        "ppo_config": dataclasses.asdict(ppo),
        **extra,
    }


def load_arena_policy(path: str | os.PathLike, config: ArenaConfig = PAPER) -> ContextualPolicy:
    """pi(a | s, w) from a checkpoint, checked against the arena it will play in."""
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


class Logger:
    """progress.csv (appended on resume, without the rows after the checkpoint) + TensorBoard."""

    def __init__(self, out: Path, resume_update: int) -> None:
        self.path = out / "progress.csv"
        rows = []
        if resume_update and self.path.exists():
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["update"]) <= resume_update]
        text = io.StringIO()
        w = csv.DictWriter(text, CSV_FIELDS)
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(self.path, text.getvalue())
        self.file = self.path.open("a", newline="")
        self.writer = csv.DictWriter(self.file, CSV_FIELDS)
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out / "tb"))
        except ImportError:  # tensorboard is optional: the CSV has every figure
            self.tb = None

    def log(self, row: dict) -> None:
        self.writer.writerow({k: row.get(k, "") for k in CSV_FIELDS})
        self.file.flush()
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("update", "global_step") and isinstance(v, float | int) \
                        and math.isfinite(v):
                    self.tb.add_scalar(k, v, row["global_step"])

    def close(self) -> None:
        self.file.close()
        if self.tb is not None:
            self.tb.close()


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["num_epochs=10", "actor_lr=1e-3"]`` -> typed PPOConfig overrides (unknown keys fail)."""
    fields = {f.name: f for f in dataclasses.fields(PPOConfig)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise SystemExit(f"--ppo {item!r}: expected KEY=VALUE with KEY one of "
                             f"{sorted(fields)}")
        default = getattr(PPOConfig(), key)
        if isinstance(default, bool):
            out[key] = value.lower() in ("1", "true", "yes")
        elif isinstance(default, int):
            out[key] = int(value)
        elif isinstance(default, float) or default is None:
            out[key] = float(value)
        else:
            out[key] = value
    return out


def record_progress(policy: ContextualActorCritic, folder: Path, update: int, seed: int) -> None:
    """One rerun file: the learner (home_0) at w = (1, 0) beside w = (0, 1), heuristic bots."""
    from replays import play_episode, write_recording

    episodes = {
        name: play_episode({0: policy.act}, PAPER, seed=seed + update, weights=w,
                           info={"update": update, "w": list(w)})
        for name, w in (("attacker", (1.0, 0.0)), ("healer", (0.0, 1.0)))
    }
    write_recording(folder / f"update_{update:05d}.rrd", episodes, name=f"update {update}")


def build(args: argparse.Namespace) -> tuple:
    ppo = PRESETS[args.preset]
    changes = {"preset": args.preset}
    if args.total_steps is not None:
        changes["total_steps"] = args.total_steps
    if args.arenas is not None:
        changes["num_arenas"] = args.arenas
    if args.hidden is not None:
        changes["hidden_sizes"] = tuple(int(h) for h in args.hidden.split(","))
    changes.update(parse_overrides(args.ppo))
    ppo = dataclasses.replace(ppo, **changes)
    selfplay = SelfPlayConfig(mode=args.mode, refresh_every=args.refresh_every)
    env = VectorArena(ppo.num_arenas, PAPER, seed=args.seed)
    policy = ContextualActorCritic(env.observation_size, len(env.subreward_names),
                                   env.action_nvec, hidden_sizes=ppo.hidden_sizes,
                                   seed=args.seed)
    sampler = ContextSampler(len(env.subreward_names), alpha=0.0, seed=args.seed)
    rows = learner_rows(ppo.num_arenas, selfplay.mode)
    opponent = None
    if selfplay.mode != "shared":
        opponent = SelfPlayOpponent(policy, ppo.num_arenas, selfplay, seed=args.seed)
    trainer = PPOTrainer(env, policy, ppo, sampler, seed=args.seed, learner_rows=rows,
                         opponent=opponent)
    return ppo, selfplay, env, policy, trainer, opponent


def train(args: argparse.Namespace) -> dict:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    ppo, selfplay, env, policy, trainer, opponent = build(args)
    commit = git_commit()  # the code that trains, not whatever is checked out at the end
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
    run_config = {"args": vars(args), "ppo": dataclasses.asdict(ppo),
                  "selfplay": dataclasses.asdict(selfplay), "arena": PAPER.to_dict()}
    atomic_write_text(out / "config.json", json.dumps(run_config, indent=2, default=str))

    logger = Logger(out, trainer.update)
    names = env.subreward_names
    start = time.perf_counter() - elapsed_before
    bar = tqdm(total=trainer.num_updates, initial=trainer.update, desc="self-play", unit="upd",
               disable=args.quiet)

    def save(path: Path) -> None:
        save_trainer_state(path, {
            "trainer": trainer.state_dict(),
            "opponent": opponent.state_dict() if opponent is not None else None,
            "elapsed": time.perf_counter() - start,
        })

    while trainer.update < trainer.num_updates:
        stats = trainer.train_update()
        refreshed = opponent.maybe_refresh(policy, trainer.update) if opponent else False
        arch = archetype_returns(stats["episodes"], names)
        row = {
            "update": trainer.update, "global_step": trainer.global_step,
            "env_steps": trainer.update * ppo.rollout_steps * ppo.num_arenas,
            "time_s": time.perf_counter() - start, "sps": stats["sps"],
            "episode_return": stats["episode_return_mean"],
            "episode_length": stats["episode_length_mean"],
            "opponent_refreshes": opponent.refreshes if opponent else 0,
        }
        for a, k in (("dmg", "dmg"), ("heal", "heal"), ("dmg", "heal"), ("heal", "dmg")):
            if a in arch:
                row[f"{a}_archetype_r_{k}"] = arch[a][k]
        for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac",
                  "explained_variance"):
            row[k] = stats[k]
        if args.eval_every and trainer.update % args.eval_every == 0:
            row["win_rate_vs_heuristic"] = heuristic_win_rate(policy.act, episodes=16,
                                                              seed=trainer.update)
        logger.log(row)
        bar.update(1)
        bar.set_postfix(dmg=f"{row.get('dmg_archetype_r_dmg', float('nan')):.1f}",
                        heal=f"{row.get('heal_archetype_r_heal', float('nan')):.1f}",
                        sps=f"{stats['sps']:.0f}", refreshed=int(refreshed))
        if trainer.update % args.checkpoint_every == 0 or trainer.update == trainer.num_updates:
            save(ckpt)
        if args.record_every and trainer.update % args.record_every == 0:
            record_progress(policy, out / "replays", trainer.update, args.seed)
    bar.close()
    logger.close()
    train_time = time.perf_counter() - start

    rows = evaluate_contextual(policy.act, W_GRID, episodes=args.eval_episodes, seed=args.seed)
    checks = contextual_checks(rows)
    meta = policy_metadata(PAPER, ppo, seed=args.seed, mode=selfplay.mode,
                           global_step=trainer.global_step, updates=trainer.update,
                           train_time_s=round(train_time, 1), commit=commit,
                           command=" ".join(["python -m selfplay.train", *sys.argv[1:]]),
                           evaluation=rows, checks=checks)
    save_policy(out / "policy.pt", policy, meta)
    report = {"train_time_s": train_time, "global_step": trainer.global_step,
              "env_steps": trainer.update * ppo.rollout_steps * ppo.num_arenas,
              "mode": selfplay.mode, "evaluation": rows, "checks": checks}
    atomic_write_text(out / "eval.json", json.dumps(report, indent=2))
    table = format_table(rows)
    md = (f"# Contextual evaluation against heuristic bots\n\n{args.eval_episodes} episodes "
          f"per row, learner = home_0 with w = (w_dmg, 1 - w_dmg).\n\n```\n{table}\n```\n\n"
          f"checks: {json.dumps(checks)}\n\ntraining: {train_time / 60:.1f} min, "
          f"{trainer.global_step:,} learner steps, mode {selfplay.mode}\n")
    atomic_write_text(out / "eval.md", md)
    if not args.quiet:
        print(table)
        print(f"checks: {checks}")
        print(f"training took {train_time / 60:.1f} min; policy saved to {out / 'policy.pt'}")
    return report


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m selfplay.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="derk",
                   help="PPO hyperparameters of Table 1 (default derk)")
    p.add_argument("--out", required=True, help="run folder (created if missing)")
    p.add_argument("--total-steps", type=int, default=None,
                   help="learner transitions to train for (default: the preset's N_total)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything (default 0)")
    p.add_argument("--resume", action="store_true",
                   help="continue from --out/checkpoint.pt if it exists")
    p.add_argument("--mode", choices=MODES, default="frozen",
                   help="frozen copy (paper), pool of snapshots, or shared (all six learn)")
    p.add_argument("--refresh-every", type=int, default=20,
                   help="updates between copies of the learner into the bots (paper: 20)")
    p.add_argument("--arenas", type=int, default=None,
                   help="arenas stepped together (default: the preset's N_arenas)")
    p.add_argument("--hidden", default=None,
                   help="hidden layer widths, e.g. 128,128 (default: the preset's)")
    p.add_argument("--ppo", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override PPOConfig fields, e.g. --ppo episodes_per_update=1 "
                        "num_epochs=10 (see selfplay.ppo.PPOConfig)")
    p.add_argument("--checkpoint-every", type=int, default=5,
                   help="updates between atomic checkpoints (default 5)")
    p.add_argument("--eval-every", type=int, default=5,
                   help="updates between win-rate checks against heuristic bots (0: never)")
    p.add_argument("--eval-episodes", type=int, default=64,
                   help="episodes per w_dmg in the final evaluation (default 64)")
    p.add_argument("--record-every", type=int, default=0,
                   help="updates between rerun recordings of the learner into --out/replays "
                        "(default 0: off)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: more threads slow small MLPs on a busy box)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.checkpoint_every < 1:
        parser().error("--checkpoint-every must be >= 1")
    train(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
