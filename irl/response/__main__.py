"""Simulate a contextual policy's response model and write it to a file.

    python -m irl.response --policy policy.pt --out policy.response.npz

The policy plays ``--episodes`` episodes at each point of a design of weight vectors
(:mod:`irl.response.simulate`; the defaults, 41 points x 256 episodes, are the design of the
models shipped beside the default policy: 15-20 s on a 2-core CPU). The file format is
:mod:`irl.response.model`'s. Every design option is a field of
:class:`irl.response.DesignConfig`; the others are fields of :class:`ResponseOptions`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from arena.cli import add_dataclass_arguments, from_namespace, option, prog_name
from arena.outputs import check_output_file
from irl.compat import check_match, env_factory_from_config
from irl.infer_options import check_design, check_unit
from irl.lineup import unit_layout
from irl.response.design import DesignConfig, default_grid
from irl.response.simulate import build_response, default_env_config, simulate_points
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy

PROG = ("irl.response", "crlirl-response")


@dataclass(frozen=True)
class ResponseOptions:
    """What ``python -m irl.response`` simulates and where it writes, beside the design."""

    policy: str
    """Contextual policy checkpoint."""
    out: str
    """Response model file to write (.npz)."""
    bot: str = field(default="heuristic", metadata=option(choices=tuple(sorted(BOTS))))
    """Policy of the other units (arena only)."""
    env_config: str | None = field(default=None, metadata=option(metavar="JSON"))
    """JSON env configuration (default: the checkpoint's env_config, else the paper's Derk
    arena)."""
    no_progress: bool = False
    """Hide the progress bar."""
    ray: str | None = field(default=None, metadata=option(nargs="?", const="local",
                                                          metavar="ADDRESS"))
    """Simulate the design points as Ray tasks (pip install 'crlirl[ray]'), the same
    numbers; ADDRESS is a cluster (auto, HOST:6379), none starts a local Ray
    (irl.distributed)."""

    def __post_init__(self) -> None:
        if not self.out:
            raise ValueError("--out: expected a file name for the response model (.npz)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog_name(*PROG), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_arguments(p, ResponseOptions)
    add_dataclass_arguments(p.add_argument_group("the design (DesignConfig)"), DesignConfig)
    # No --grid: irl.response.design.default_grid, 41 points for K = 2, a lattice beyond
    # (41 per axis would be 861 points for K = 3 and 1.2 million for K = 6).
    p.set_defaults(grid=None)
    return p


def validate(opts: ResponseOptions, config: DesignConfig, factory: Any) -> None:
    """Every check that needs the policy and its env, before the simulation: the learner
    unit against the env's units, the design against K, and the output file's place."""
    env = factory(1)
    check_unit(config.learner_unit, unit_layout(env)[0])
    check_design(config, len(env.subreward_names), "--grid/--degree")
    check_output_file(opts.out)


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    p = build_parser()
    args = p.parse_args(argv)
    try:
        opts = from_namespace(ResponseOptions, args)
        given = args.grid  # the design is checked now, and built once K is known
        from_namespace(DesignConfig, args, grid=DesignConfig.grid if given is None else given)
    except ValueError as exc:
        p.error(str(exc))
    torch.set_num_threads(1)  # small batches: one thread is faster on a shared CPU
    try:
        policy = ContextualPolicy.load(opts.policy)
        env_cfg = json.loads(opts.env_config) if opts.env_config else default_env_config(policy)
        factory = env_factory_from_config(env_cfg)
        check_match(policy, factory)
        k = len(factory(1).subreward_names)
        config = from_namespace(DesignConfig, args,
                                grid=default_grid(k) if given is None else given)
        validate(opts, config, factory)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    is_arena = env_cfg.get("env", "VectorArena") == "VectorArena"
    simulate = None
    if opts.ray:
        from irl.distributed import RaySimulator

        simulate = RaySimulator(simulate_points, opts.ray)
    model = build_response(policy, factory, config, BOTS[opts.bot]() if is_arena else None,
                           progress=not opts.no_progress, simulate=simulate)  # fmt: skip
    model.save(opts.out)
    print(f"{len(model.design)} design points x {model.episodes} episodes in "
          f"{model.info['seconds']:.1f} s; wrote {opts.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
