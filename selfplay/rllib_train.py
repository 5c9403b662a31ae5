"""Train the contextual policy with RLlib's PPO on Ray, then export it to our format.

    python -m selfplay.rllib_train --env-runners 2 --iterations 20 --out runs/rllib

trains in the default game (sub-rewards damage_to_units,hp_healed; ``--arena paper`` for the
paper's literal dmg,heal).

The RLlib analogue of ``python -m selfplay.train --mode shared``, with its recipe (our
actor and critic optimisers, advantages normalised per context, 32 arenas and 20 epochs per
update): one network shared by all six units (parameter sharing), each unit drawing its w
per episode (``--context``), the arena played by ``--env-runners`` Ray workers, every unit a
row of one vector env (``--api vector``, the default) or agent by agent through PettingZoo
(``--api multi_agent``). On a cluster, start Ray on every machine
(``ray start --head`` on one, ``ray start --address=HEAD_IP:6379`` on the others, each with
``pip install 'crlirl[ray]'``) and pass ``--address auto`` on the head.

OUT/policy.pt is our checkpoint format (selfplay.checkpoint), with the arena, observation
and sub-reward names our trainer stores, so ``python -m irl.infer --policy OUT/policy.pt``,
``python -m irl.diagnose`` and ``python -m replays`` take it unchanged. Every option is a
field of selfplay.rllib_training.RLlibConfig. Needs the extra: pip install 'crlirl[ray]'.
"""

from __future__ import annotations

import argparse
import json
import sys

from arena.cli import add_dataclass_arguments, from_namespace
from selfplay.rllib_training import RLlibConfig, train_rllib  # neither imports Ray yet

__all__ = ["main", "parser"]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m selfplay.rllib_train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_arguments(p, RLlibConfig)
    return p


def command_line(argv: list[str]) -> str:
    return " ".join(["python -m selfplay.rllib_train", *argv])


def main(argv: list[str] | None = None) -> int:
    p = parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    try:
        config = from_namespace(RLlibConfig, args)
    except ValueError as exc:
        p.error(str(exc))
    try:
        report = train_rllib(config, command=command_line(argv))
    except ImportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not config.quiet:
        print(json.dumps({k: report[k] for k in ("train_time_s", "env_steps",
                                                 "env_steps_per_s", "checks", "policy")},
                         indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
