"""Record simulated players as a demonstrations file.

    python -m irl.record --policy P --weights 0.8,0.2 0.3,0.7 --episodes 64 --out players.npz
        [--units home_0 home_1] [--bot heuristic | --co-policy Q] [--seed 0]
        [--user-ids 7 9] [--user-names alice bob]
    python -m irl.record recover players.npz

Each player plays the contextual policy P at its own w on the recorded units of the game P
was trained in, the other units are played by the bot (or the co-policy Q); the file's
lineup says so. Finished matches stream to ``OUT.parts/`` and are merged into OUT at the
end; ``recover OUT`` merges what a run that was killed left there. Every input is checked
before anything is played (exit 2 with the reason).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from arena.cli import dataclass_parser, parse_dataclass, prog_name
from irl.compat import check_match, env_factory_from_config, policy_env_config
from irl.demos import load_demos
from irl.record.batched import record_policy
from irl.record.options import RecordOptions
from irl.record.stream import recover
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy

PROG = ("irl.record", "crlirl-record")


def build_parser() -> argparse.ArgumentParser:
    return dataclass_parser(RecordOptions, PROG, __doc__)


def parse_options(argv: Sequence[str] | None = None) -> RecordOptions:
    """The options of a command line; a bad value exits 2 naming the option."""
    return parse_dataclass(build_parser(), RecordOptions, argv)


def _load(path: str, what: str) -> ContextualPolicy:
    policy = ContextualPolicy.load(path)
    if policy_env_config(policy) is None:
        raise ValueError(f"{what} {path}: its checkpoint does not name the game it was "
                         "trained in (env_config or arena_config)")
    return policy


def run(opts: RecordOptions) -> Path:
    """Check everything, then play and record; returns the file written."""
    policy = _load(opts.policy, "--policy")
    env_config = policy_env_config(policy)
    factory = env_factory_from_config(env_config)
    check_match(policy, factory)
    probe = factory(1)
    k = len(probe.subreward_names)
    weights = np.array(opts.weight_vectors())
    if weights.shape[1] != k:
        raise ValueError(f"--weights: {weights.shape[1]} values per player, the policy's game "
                         f"has {k} sub-rewards {list(probe.subreward_names)}")
    co_w = opts.co_weight_vector()
    if co_w is not None and len(co_w) != k:
        raise ValueError(f"--co-weights: {len(co_w)} values, the game has {k} sub-rewards")
    others = None
    if opts.co_policy is not None:
        others = _load(opts.co_policy, "--co-policy")
        try:
            check_match(others, factory)
        except ValueError as exc:
            raise ValueError(f"--co-policy {opts.co_policy} plays another game than --policy "
                             f"{opts.policy}: {exc}") from None
        co_w = co_w or tuple(np.full(k, 1.0 / k))
    elif env_config.get("env", "VectorArena") == "VectorArena":
        others = BOTS[opts.bot]()
    meta = {"policy": opts.policy, "co_policy": opts.co_policy, "seed": opts.seed,
            "deterministic": opts.deterministic, "command": "irl.record"}
    return record_policy(factory, opts.out, policy, weights, opts.episodes,
                         units=list(opts.units) or None, others=others, other_weights=co_w,
                         user_ids=list(opts.user_ids) or None,
                         user_names=list(opts.user_names) or None, seed=opts.seed,
                         deterministic=opts.deterministic, max_slots=opts.max_slots,
                         progress=not opts.no_progress, metadata=meta)  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["recover"]:
        p = argparse.ArgumentParser(prog=f"{prog_name(*PROG)} recover",
                                    description="Merge the parts a killed recording left in "
                                                "OUT.parts/ into OUT.")
        p.add_argument("out", help="the demonstrations file the recording was writing")
        out = p.parse_args(argv[1:]).out
        try:
            path = recover(out)
        except (ValueError, FileNotFoundError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"recovered {load_demos(path).num_episodes} episodes into {path}")
        return 0
    opts = parse_options(argv)
    torch.set_num_threads(opts.threads)
    try:
        path = run(opts)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    d = load_demos(path)
    print(f"wrote {d.num_episodes} episodes of {len(d.user_ids())} players "
          f"({len(np.unique(d.matches))} matches) to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
