"""Simulate a contextual policy's response model and write it to a file.

    python -m irl.response --policy policy.pt --out policy.response.npz

(the shipped Derk policy, 41 points x 512 episodes: 3.6 min on a shared 2-core CPU). The
policy plays ``--episodes`` episodes at each point of a design of weight vectors
(:mod:`irl.response.simulate`); the file format is :mod:`irl.response.model`'s.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from irl.compat import check_match, env_factory_from_config
from irl.response.design import DesignConfig
from irl.response.simulate import build_response, default_env_config, simulate_points
from selfplay.checkpoint import ContextualPolicy


def build_parser() -> argparse.ArgumentParser:
    d = DesignConfig()
    p = argparse.ArgumentParser(prog="python -m irl.response", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="contextual policy checkpoint")
    p.add_argument("--out", required=True, help="response model file to write (.npz)")
    p.add_argument("--episodes", type=int, default=d.episodes,
                   help=f"episodes per design point (default {d.episodes})")
    p.add_argument("--grid", type=int, default=d.grid, help="design points per axis: grid "
                   f"points of w_0 for K = 2, lattice divisions + 1 beyond (default {d.grid})")
    p.add_argument("--degree", type=int, default=d.degree,
                   help=f"polynomial degree of m(w) and S(w) (default {d.degree})")
    p.add_argument("--seed", type=int, default=d.seed, help="root seed (default 0)")
    p.add_argument("--learner-unit", type=int, default=0, help="arena unit the policy plays")
    p.add_argument("--bot", default="heuristic", help="policy of the other units (arena only)")
    p.add_argument("--deterministic", action="store_true", help="the policy acts greedily "
                   "(its most likely action): a response model of greedy players, to infer "
                   "jointly with the sampling one (irl.amortised, rationality levels)")
    p.add_argument("--epsilon", type=float, default=0.0, help="the policy takes a uniformly "
                   "random valid action at this rate: a response model of noisier players")
    p.add_argument("--env-config", help="JSON env configuration (default: the checkpoint's "
                   "env_config, else the paper's Derk arena)")
    p.add_argument("--max-slots", type=int, default=d.max_slots,
                   help="episodes per batched rollout (memory)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS", help="simulate "
                   "the design points as Ray tasks (pip install 'crlirl[ray]'), the same "
                   "numbers for --epsilon 0; ADDRESS is a cluster (auto, HOST:6379), none "
                   "starts a local Ray (irl.distributed)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    from selfplay.bots import BOTS

    args = build_parser().parse_args(argv)
    torch.set_num_threads(1)  # small batches: one thread is faster on a shared CPU
    try:
        policy = ContextualPolicy.load(args.policy)
        env_cfg = json.loads(args.env_config) if args.env_config else default_env_config(policy)
        factory = env_factory_from_config(env_cfg)
        check_match(policy, factory)
        config = DesignConfig(args.episodes, args.grid, args.degree, args.seed,
                              args.learner_unit, args.max_slots, args.deterministic,
                              args.epsilon)  # fmt: skip
        if args.bot not in BOTS:
            raise ValueError(f"unknown bot {args.bot!r} (one of {sorted(BOTS)})")
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    is_arena = env_cfg.get("env", "VectorArena") == "VectorArena"
    simulate = None
    if args.ray:
        from irl.distributed import RaySimulator

        simulate = RaySimulator(simulate_points, args.ray)
    model = build_response(policy, factory, config, BOTS[args.bot]() if is_arena else None,
                           progress=not args.no_progress, simulate=simulate)  # fmt: skip
    model.save(args.out)
    print(f"{len(model.design)} design points x {model.episodes} episodes in "
          f"{model.info['seconds']:.1f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
