"""Command line: record arena episodes as rerun files.

    crlirl-replay record --episodes 3 --out runs/replays
    crlirl-replay record --policy irl/data/derk_policy_v2.pt --weights 0.8,0.2 --episodes 3

Without ``--policy`` the built-in bots play each other (``--bots heuristic,random``: home
heuristic, away random) in the default game. With ``--policy`` the checkpoint drives
``--units`` (unit 0 by default) on the weights ``--weights`` and the bots play the other
units, in the arena stored in the checkpoint; ``--preset`` plays another arena, which must
compute the sub-rewards the policy was trained on. The checkpoint is read (with
:mod:`selfplay.checkpoint`) only here and only with ``--policy``: the package itself depends
on ``arena`` only.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from arena import AGENT_NAMES, PRESETS, ArenaConfig
from arena.cli import prog_name
from arena.outputs import check_output_dir
from arena.protocol import check_simplex
from arena.trained import policy_config
from replays.recorder import record_episodes, recording_enabled
from selfplay.bots import BOTS


def _parse_weights(text: str | None, k: int) -> np.ndarray | None:
    if text is None:
        return None
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError as exc:
        raise SystemExit(f"--weights: expected comma-separated numbers, got {text!r}") from exc
    try:
        return check_simplex(np.array(values), k, "--weights")
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc


def _parse_units(text: str) -> list[int]:
    units = []
    for part in text.split(","):
        part = part.strip()
        if part in AGENT_NAMES:
            units.append(AGENT_NAMES.index(part))
        elif part.isdigit() and int(part) < len(AGENT_NAMES):
            units.append(int(part))
        else:
            raise SystemExit(f"--units: expected unit indices 0-5 or names {AGENT_NAMES}, "
                             f"got {part!r}")
    return units


def _bots(text: str, seed: int) -> tuple[Any, Any]:
    names = [n.strip() for n in text.split(",")]
    if len(names) == 1:
        names *= 2
    if len(names) != 2 or any(n not in BOTS for n in names):
        raise SystemExit(f"--bots: expected NAME or HOME,AWAY with names from {sorted(BOTS)}, "
                         f"got {text!r}")
    make = {"heuristic": lambda i: BOTS["heuristic"](),
            "random": lambda i: BOTS["random"](seed + 7919 * i)}
    return make[names[0]](0), make[names[1]](1)


def _load_policy(path: str) -> Any:
    from selfplay.checkpoint import ContextualPolicy

    try:
        return ContextualPolicy.load(path)
    except (OSError, ValueError) as exc:
        raise SystemExit(f"--policy: {exc}") from exc


def _arena(preset: str | None, policy: Any) -> ArenaConfig:
    """The arena to play: the preset (default: the default game), or the policy's own; a
    preset given with a policy must compute the sub-rewards the policy was trained on."""
    if policy is None:
        return PRESETS[preset or "default"]
    try:
        trained = policy_config(policy)
    except ValueError as exc:
        raise SystemExit(f"--policy: {exc}") from exc
    if preset is None:
        return trained
    config = PRESETS[preset]
    if config.subrewards != trained.subrewards:
        raise SystemExit(f"--preset {preset}: the arena computes sub-rewards "
                         f"{list(config.subrewards)}, the policy was trained on "
                         f"{list(trained.subrewards)} (leave --preset out to play the arena "
                         f"stored in the checkpoint)")
    return config


def _acting(policy: Any, path: str, seed: int) -> tuple[Any, dict]:
    """The checkpoint as a ``(obs, w, mask) -> actions`` callable with its own generator."""
    import torch

    generator = torch.Generator().manual_seed(seed)

    def act(obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        return policy.act(obs, w, mask, generator=generator)

    meta = {k: v for k, v in policy.metadata.items() if k != "evaluation"}
    return act, {"checkpoint": str(path), **meta}


class _DefaultsHelp(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default, except where it is None (the help says what None means)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None:
            return action.help
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog_name("replays", "crlirl-replay"),
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, title="commands",
                            metavar="COMMAND")
    rec = sub.add_parser(
        "record", help="play episodes and write one .rrd each (options below)",
        description="Play episodes and write one .rrd each. Open them with `rerun FILE.rrd` "
                    "(several files of one run open together with `rerun DIR/*.rrd`).",
        formatter_class=_DefaultsHelp)
    rec.add_argument("--policy", metavar="CKPT",
                     help="contextual policy checkpoint (selfplay.checkpoint) to drive --units; "
                          "without it the bots play every unit")
    rec.add_argument("--weights", metavar="W1,W2,...",
                     help="reward weights of every unit, one per sub-reward, summing to 1 "
                          "(the policy acts on them; uniform if omitted)")
    rec.add_argument("--units", default="0", metavar="U,...",
                     help="units the policy drives: indices 0-5 or names like home_0")
    rec.add_argument("--bots", default="heuristic,random", metavar="HOME[,AWAY]",
                     help=f"bots on the other units, one name for both teams or HOME,AWAY; "
                          f"names: {', '.join(sorted(BOTS))}")
    rec.add_argument("--episodes", type=int, default=3, help="episodes to record")
    rec.add_argument("--seed", type=int, default=0,
                     help="seed of the first episode; episode i uses seed + i")
    rec.add_argument("--preset", default=None, choices=sorted(PRESETS),
                     help="arena configuration (arena.PRESETS); default: the policy's own "
                          "arena with --policy, else the default game")
    rec.add_argument("--out", default="runs/replays", metavar="DIR",
                     help="directory of the .rrd files (created if needed)")
    rec.add_argument("--name", default="episode",
                     help="file name prefix: NAME_0000_seedS.rrd")
    ap.epilog = rec.format_help()
    return ap


def check_args(args: argparse.Namespace) -> None:
    """The checks that need no file, before anything is read or played: counts, the file
    name prefix and the output folder (:func:`arena.outputs.check_output_dir`)."""
    if args.episodes < 1:
        raise SystemExit(f"--episodes: expected a positive number, got {args.episodes}")
    if args.seed < 0:
        raise SystemExit(f"--seed: expected an integer >= 0, got {args.seed}")
    if not args.name or os.sep in args.name or args.name.startswith("."):
        raise SystemExit(f"--name: expected a plain file name prefix (no {os.sep!r}, not "
                         f"hidden), got {args.name!r}")
    try:
        check_output_dir(args.out)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def record(args: argparse.Namespace) -> list[Path]:
    check_args(args)
    policy = _load_policy(args.policy) if args.policy else None
    config = _arena(args.preset, policy)
    weights = _parse_weights(args.weights, len(config.subrewards))
    home_bot, away_bot = _bots(args.bots, args.seed)
    policies: list[Any] = [home_bot] * 3 + [away_bot] * 3
    metadata: dict[str, Any] = {"bots": args.bots, "preset": args.preset}
    if policy is not None:
        act, meta = _acting(policy, args.policy, args.seed)
        units = _parse_units(args.units)
        for u in units:
            policies[u] = act
        metadata.update(policy_units=[AGENT_NAMES[u] for u in units], policy=meta)
    if not recording_enabled():
        print("recording is off (RERUN=off): nothing written", file=sys.stderr)
        return []
    seeds = range(args.seed, args.seed + args.episodes)
    return record_episodes(policies, config, seeds, args.out, metadata=metadata,
                           weights=weights, pattern=f"{args.name}_{{episode:04d}}_seed{{seed}}.rrd")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        paths = record(args)
    except SystemExit as exc:
        if not isinstance(exc.code, str):
            raise
        # One line naming the fault, and exit code 2 (a bare SystemExit(message) exits 1).
        print(f"error: {exc.code}", file=sys.stderr)
        exc.code = 2
        raise
    for p in paths:
        print(p)
    if paths:
        print(f"\nview one:  rerun {paths[0]}\nview all:  rerun {Path(paths[0]).parent}/*.rrd")
    return 0


if __name__ == "__main__":
    sys.exit(main())
