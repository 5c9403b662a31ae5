"""Train a contextual policy for the battle arena by self-play (Algorithm 2, lines 1-4).

    crlirl-train --out runs/derk

trains the recommended recipe, the shipped policy's (irl/data/derk_policy_v2.pt): the default
game's sub-rewards damage_to_units,hp_healed, all six units learning one network (--mode
shared), 2,000,000 learner steps, the derk PPO preset with episodes_per_update=1 and
norm_adv_per_context=true. The paper's own set-up (Table 1's derk column, frozen self-play)
is

    crlirl-train --out runs/paper --arena paper --mode frozen --total-steps none --ppo

(--ppo alone drops the recipe's two PPO overrides; --ppo KEY=VALUE ... adds to them), and
the first shipped policy, irl/data/derk_policy.pt, is the recipe on the paper's pair:
``--arena paper --total-steps 10000000``.
``--arena PRESET`` and ``--subrewards a,b`` choose the sub-rewards phi the policy learns,
``--context`` how w is drawn each episode.

``--env mo-gymnasium:ENV_ID`` trains on an MO-Gymnasium environment instead, ``--env
momaland:NAME`` on a MOMAland parallel one (their options: ``--env
mo-gymnasium:deep-sea-treasure-v0 --help``; see :mod:`selfplay.mo_training`).

Every option is a field of :class:`selfplay.train_config.TrainConfig`; see
:mod:`selfplay.training` for what a run writes. ``--record-every N`` records the learner every
N updates into OUT/replays with :mod:`replays` (this command line is the one place self-play
meets the recorder).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from arena import DEFAULT, ArenaConfig
from arena.cli import add_dataclass_arguments, fields_help, from_namespace, prog_name
from replays import play_episode, write_recording
from selfplay import mo_training
from selfplay.bots import HeuristicBot
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig
from selfplay.train_config import RECOMMENDED_PPO, ppo_from_cli
from selfplay.training import RECOMMENDED, TrainConfig, load_arena_policy, to_args, train

__all__ = ["RECOMMENDED", "load_arena_policy", "main", "parser", "recommended_args"]


def recommended_args() -> list[str]:
    """The recommended settings as command-line arguments: none, they are the defaults."""
    return to_args(TrainConfig(out="_", **RECOMMENDED))[2:]


def record_progress(policy: ContextualActorCritic, folder: Path, update: int, seed: int,
                    config: ArenaConfig = DEFAULT) -> None:
    """One rerun file: the learner (home_0) at each one-hot w (for two sub-rewards: the
    attacker at (1, 0) beside the healer at (0, 1)), heuristic bots on the other units."""
    names = config.subrewards
    episodes = {
        name: play_episode({0: policy.act}, config, seed=seed + update, weights=w,
                           info={"update": update, "w": w.tolist()}, others=HeuristicBot())
        for name, w in zip(names, np.eye(len(names)), strict=True)
    }
    write_recording(folder / f"update_{update:05d}.rrd", episodes, name=f"update {update}")


PROG = ("selfplay.train", "crlirl-train")


def parser() -> argparse.ArgumentParser:
    defaults = TrainConfig(out="_").ppo_config()
    p = argparse.ArgumentParser(
        prog=prog_name(*PROG), description=__doc__,
        epilog=fields_help(PPOConfig, "PPOConfig fields for --ppo KEY=VALUE, with the values a "
                                      "run with the default options trains with (the derk "
                                      "preset, --total-steps, and the recipe's --ppo items; "
                                      "--preset nav5d starts from Table 1's navigation "
                                      "column instead):", values=defaults),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="derk", help="derk (the battle arena, the default), "
                   "mo-gymnasium:ENV_ID or momaland:NAME (then see --env mo-gymnasium:ENV_ID "
                   "--help)")
    add_dataclass_arguments(p, TrainConfig, skip=("ppo",))
    p.add_argument("--ppo", nargs="*", default=None, metavar="KEY=VALUE",
                   help="override PPOConfig fields, applied after the recipe's "
                        f"{' '.join(RECOMMENDED_PPO)} (a later KEY wins), e.g. --ppo "
                        "num_epochs=10; --ppo with no items: none, the plain preset")
    return p


def mo_parser() -> argparse.ArgumentParser:
    """The options of ``--env mo-gymnasium:ENV_ID`` and ``--env momaland:NAME`` (fields of
    MOTrainConfig)."""
    p = argparse.ArgumentParser(
        prog=f"{prog_name(*PROG)} --env mo-gymnasium:ENV_ID|momaland:NAME",
        description=mo_training.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=fields_help(PPOConfig, "PPOConfig fields for --ppo KEY=VALUE, with the nav5d "
                                      "preset's values (an env with Box actions starts from "
                                      "the continuous preset instead; --total-steps, "
                                      "--num-envs and the env's time limit set total_steps, "
                                      "num_arenas and episode_length):"))
    p.add_argument("--env", required=True, help="mo-gymnasium:ENV_ID, e.g. "
                   "mo-gymnasium:deep-sea-treasure-v0 or mo-gymnasium:mo-mountaincar-v0, or "
                   "momaland:NAME, e.g. momaland:catch_v0")
    add_dataclass_arguments(p, mo_training.MOTrainConfig, skip=("env_id", "ppo", "env_kwargs"))
    p.add_argument("--ppo", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override PPOConfig fields, e.g. --ppo num_epochs=10 gamma=0.99")
    p.add_argument("--env-kwargs", default="{}", metavar="JSON", help="keyword arguments of "
                   "the env's constructor as a JSON object, e.g. '{\"float_state\": true}'")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def mo_main(argv: list[str]) -> int:
    p = mo_parser()
    args = p.parse_args(argv)
    env_id = args.env.removeprefix(mo_training.ENV_PREFIX)
    try:
        kwargs = json.loads(args.env_kwargs)
        if not isinstance(kwargs, dict):
            raise ValueError(f"--env-kwargs: expected a JSON object, got {args.env_kwargs!r}")
        config = from_namespace(mo_training.MOTrainConfig, args, env_id=env_id,
                                ppo=tuple(args.ppo), env_kwargs=kwargs)
    except (ValueError, json.JSONDecodeError) as exc:
        p.error(str(exc))
    try:
        probe = mo_training.make_env(config, 1)  # an unknown id fails here, before training
    except Exception as exc:  # gymnasium raises several types for a bad id or kwargs
        # Our own refusals say what was wrong; anything else is the env's failure, named
        # with its type (a bare KeyError prints as "'edges'").
        said = str(exc) if isinstance(exc, ValueError | ImportError) else (
            f"building the env raised {type(exc).__name__}: {exc}")
        if isinstance(exc, ModuleNotFoundError) and exc.name:  # highway-env, super mario
            said += (f" (this env needs a package its library does not install: pip install "
                     f"{exc.name.split('.')[0].replace('_', '-')}, or the name its docs give)")
        p.error(f"--env {args.env}: {said}")
    try:
        mo_training.check_training(config, probe)  # --ppo and the network, before the folder
    except ValueError as exc:
        p.error(str(exc))
    finally:
        probe.close()
    pol = mo_training.train_mo_policy(config, progress=not args.no_progress)
    print(f"wrote {Path(config.out) / 'policy.pt'} ({pol.metadata['seconds']:.0f} s); mean "
          "returns by w (sampling):")
    for row in pol.metadata["evaluation"]:
        print("  w = " + ", ".join(f"{x:.2f}" for x in row["w"]) + ": " + ", ".join(
            f"{n} {row[n]:.2f}" for n in pol.metadata["subreward_names"]))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    env = argparse.ArgumentParser(add_help=False)
    env.add_argument("--env", default="derk")
    known, _ = env.parse_known_args(argv)
    if known.env.startswith((mo_training.ENV_PREFIX, mo_training.MOMALAND_PREFIX)):
        return mo_main(argv)
    if known.env != "derk":
        parser().error(f"--env: expected derk, {mo_training.ENV_PREFIX}ENV_ID or "
                       f"{mo_training.MOMALAND_PREFIX}NAME, got {known.env!r}")
    p = parser()
    args = p.parse_args(argv)
    try:
        config = from_namespace(TrainConfig, args, ppo=ppo_from_cli(args.ppo))
        config.check_output()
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
