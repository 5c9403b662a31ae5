"""Players who are not the policy: the default estimator against an ensemble of independently
trained policies, on players of the policy itself and of a policy that is never shipped.

    crlirl-train --out runs/indep/s3 --seed 3      # validation players' policy
    crlirl-train --out runs/indep/s4 --seed 4      # test players' policy (never shipped)
    python -m irl.experiments.ensemble --out runs/ensemble --players runs/indep/s4/policy.pt

For every seed, the main job's population (the paper's two clusters, 20 + 25 players, 128
episodes each against heuristic bots) is played once by the default policy (``own``: the
best case) and once by ``--players`` (an independently trained policy), and inferred by
each estimator: ``policy`` (the default policy's sampling and greedy models, today's
default), ``spread`` (the same, its model error widened by the ensemble members' spread,
``irl.infer --ensemble``) and ``mixture`` (:mod:`irl.ensemble`: every member a level under
one prior share per policy). Reported mean +- sd over seeds: rho, MAE, 90% coverage and
width of w_dmg.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from arena.cli import dataclass_parser, option, parse_dataclass
from arena.core import VectorArena
from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.ensemble import default_own_models, ensemble_models, member_files, policy_prior
from irl.experiments.tables import mean_sd_cells, save_rows, save_table
from irl.metrics import interval_scores
from irl.population import DERK_POPULATION, record_population, sample_weights
from irl.response import load_response
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config

PROG = ("irl.experiments.ensemble", "crlirl-ensemble")
ESTIMATORS = ("policy", "spread", "mixture")


@dataclass(frozen=True)
class EnsembleExperiment:
    """One run of ``python -m irl.experiments.ensemble``."""

    out: str
    """Output directory (created): results.json, results.md."""
    players: str
    """Checkpoint of the independently trained policy the other players play (the same
    recipe, a seed no member has)."""
    seeds: tuple[int, ...] = field(default=(0, 1, 2, 3, 4), metadata=option(nargs="+"))
    """Population seeds reported (choices on validation seed 100 with another policy)."""
    episodes: int = 128
    """Episodes every player plays."""
    estimators: tuple[str, ...] = field(default=ESTIMATORS, metadata=option(
        nargs="+", choices=ESTIMATORS))  # fmt: skip
    """Estimators compared."""

    def __post_init__(self) -> None:
        if not Path(self.players).is_file():
            raise ValueError(f"--players {self.players}: no such checkpoint (train one with "
                             "crlirl-train --out DIR --seed N)")


def estimators(names: Sequence[str]) -> dict[str, tuple[AmortisedEstimator, Any]]:
    own = default_own_models()
    members = {name: load_response(p) for name, p in member_files().items()}
    out: dict[str, tuple[AmortisedEstimator, Any]] = {}
    for name in names:
        if name == "policy":
            out[name] = (AmortisedEstimator(own), None)
        elif name == "spread":
            out[name] = (AmortisedEstimator(own, AmortisedConfig(), list(members.values())), None)
        else:
            est = AmortisedEstimator(ensemble_models(own, members))
            out[name] = (est, policy_prior(est.levels))
    return out


def run_one(players: dict[str, ContextualPolicy], seed: int, episodes: int,
            est: dict[str, tuple[AmortisedEstimator, Any]]) -> list[dict[str, Any]]:
    rows = []
    w, _ = sample_weights(DERK_POPULATION, 2, seed)
    for who, policy in players.items():
        config = policy_arena_config(policy)
        pop = record_population(policy, lambda n, c=config: VectorArena(n, c), w, episodes,
                                seed=seed, bot=HeuristicBot(), lean=True)  # fmt: skip
        for name, (estimator, prior) in est.items():
            post = estimator.infer(estimator.stats(list(pop.returns)), prior)
            rows.append({"players": who, "estimator": name, "seed": seed,
                         **interval_scores(w[:, 0], post.mean[:, 0], post.lower[:, 0],
                                           post.upper[:, 0])})  # fmt: skip
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| players | estimator | seeds | rho | MAE | 90% coverage | width |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for who, name in dict.fromkeys((r["players"], r["estimator"]) for r in rows):
        sel = [r for r in rows if (r["players"], r["estimator"]) == (who, name)]
        cells = mean_sd_cells(sel, (("rho", ".3f"), ("mae", ".3f"), ("coverage", ".2f"),
                                    ("width", ".3f")))  # fmt: skip
        lines.append(f"| {who} | {name} | {len(sel)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_dataclass(dataclass_parser(EnsembleExperiment, PROG, __doc__),
                           EnsembleExperiment, argv, folders=("out",))  # fmt: skip
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    players = {"own": ContextualPolicy.load(DEFAULT_POLICY),
               "independent": ContextualPolicy.load(args.players)}
    est = estimators(args.estimators)
    rows: list[dict[str, Any]] = []
    for seed in args.seeds:
        rows += run_one(players, seed, args.episodes, est)
        print(table([r for r in rows if r["seed"] == seed]), flush=True)
        save_rows(out, args, rows)
    save_table(out, table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
