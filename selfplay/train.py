"""Train a contextual policy for the battle arena by self-play (Algorithm 2, lines 1-4).

    python -m selfplay.train --preset derk --out runs/derk --mode shared \\
        --total-steps 10000000 --ppo episodes_per_update=1 norm_adv_per_context=true

``--arena PRESET`` and ``--subrewards a,b`` choose the sub-rewards phi the policy learns (e.g.
``--subrewards damage_to_units,hp_healed``), ``--context`` how w is drawn each episode.

Every option is a field of :class:`selfplay.training.TrainConfig`; see that module for what a
run writes. ``--record-every N`` records the learner every N updates into OUT/replays with
:mod:`replays` (this command line is the one place self-play meets the recorder).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from arena import PAPER, ArenaConfig
from arena.cli import add_dataclass_arguments, fields_help, from_namespace
from replays import play_episode, write_recording
from selfplay.bots import HeuristicBot
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig
from selfplay.training import RECOMMENDED, TrainConfig, load_arena_policy, to_args, train

__all__ = ["RECOMMENDED", "load_arena_policy", "main", "parser", "recommended_args"]


def recommended_args() -> list[str]:
    """The recommended settings as command-line arguments."""
    return to_args(TrainConfig(out="_", **RECOMMENDED))[2:]


def record_progress(policy: ContextualActorCritic, folder: Path, update: int, seed: int,
                    config: ArenaConfig = PAPER) -> None:
    """One rerun file: the learner (home_0) at each one-hot w (for the paper: the attacker
    at (1, 0) beside the healer at (0, 1)), heuristic bots on the other units."""
    names = config.subrewards
    episodes = {
        name: play_episode({0: policy.act}, config, seed=seed + update, weights=w,
                           info={"update": update, "w": w.tolist()}, others=HeuristicBot())
        for name, w in zip(names, np.eye(len(names)), strict=True)
    }
    write_recording(folder / f"update_{update:05d}.rrd", episodes, name=f"update {update}")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m selfplay.train", description=__doc__,
        epilog=fields_help(PPOConfig, "PPOConfig fields for --ppo KEY=VALUE (the derk preset "
                                      "overrides some defaults; see selfplay.ppo.PRESETS):"),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_arguments(p, TrainConfig, skip=("ppo",))
    p.add_argument("--ppo", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override PPOConfig fields, e.g. --ppo episodes_per_update=1 "
                        "num_epochs=10 (see selfplay.ppo.PPOConfig)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    try:
        config = from_namespace(TrainConfig, args, ppo=tuple(args.ppo))
    except ValueError as exc:
        p.error(str(exc))
    hook = None
    if config.record_every:
        def hook(policy: ContextualActorCritic, update: int) -> None:
            if update % config.record_every == 0:
                record_progress(policy, Path(config.out) / "replays", update, config.seed,
                                config.arena_config())
    train(config, on_update=hook)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
