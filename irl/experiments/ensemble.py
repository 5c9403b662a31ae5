"""Players who are not the policy: the default estimator against an ensemble of independently
trained policies, on players of the policy itself and of a policy that is never shipped.

    crlirl-train --out runs/indep/s3 --seed 3      # validation players' policy
    crlirl-train --out runs/indep/s4 --seed 4      # test players' policy (never shipped)
    python -m irl.experiments.ensemble --out runs/ensemble --players runs/indep/s4/policy.pt

For every seed, the main job's population (the paper's two clusters, 20 + 25 players, 128
episodes each against heuristic bots) is played once by the default policy (``own``: the
best case) and once by ``--players`` (an independently trained policy), and inferred by
each estimator: ``policy`` (the default policy's sampling and greedy models alone),
``spread`` (the same, every player's model error widened by the ensemble members' spread,
``irl.infer --widen all``), ``mixture`` (:mod:`irl.ensemble`: every member a level under
one prior share per policy) and ``tested`` (the default of ``irl.infer``: the players whose
own actions the policy would not take, by :mod:`irl.policy_fit`'s action test, widened by the
spread times :data:`irl.ensemble.UNLIKE_SCALE`, every player read from their returns) and
``actions`` (the default of ``irl.infer``: ``tested``, with the players who act like the
policy read from their actions, :mod:`irl.action_read`). Reported mean +- sd over seeds:
rho, MAE, 90% coverage and width of w_dmg, the share of players the action test flags and
the share read from their actions, and the seconds of each estimator.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena.cli import dataclass_parser, option, parse_dataclass
from arena.core import VectorArena
from irl.action_read import read_ensemble
from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.ensemble import default_own_models, ensemble_models, member_files, policy_prior
from irl.experiments.tables import mean_sd_cells, save_rows, save_table
from irl.metrics import interval_scores
from irl.population import DERK_POPULATION, Population, record_population, sample_weights
from irl.response import load_response
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config

PROG = ("irl.experiments.ensemble", "crlirl-ensemble")
ESTIMATORS = ("policy", "spread", "mixture", "tested", "actions")
Estimator = Callable[[Population, ContextualPolicy], Posterior]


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


def estimators(names: Sequence[str]) -> dict[str, Estimator]:
    """Each estimator as ``(population, inferring policy) -> posterior``."""
    own = default_own_models()
    named = {n: load_response(p) for n, p in member_files().items()}
    members = list(named.values())
    out: dict[str, Estimator] = {}

    def reading(est: AmortisedEstimator, prior: Any = None) -> Estimator:
        return lambda pop, _: replace(est.infer(est.stats(list(pop.returns)), prior),
                                      players=pop.user_ids)

    for name in names:
        if name == "policy":
            out[name] = reading(AmortisedEstimator(own))
        elif name == "spread":
            out[name] = reading(AmortisedEstimator(own, AmortisedConfig(), members))
        elif name == "mixture":
            est = AmortisedEstimator(ensemble_models(own, named))
            out[name] = reading(est, policy_prior(est.levels))
        else:
            plain = reading(AmortisedEstimator(own))
            out[name] = lambda pop, policy, plain=plain, act=name == "actions": read_ensemble(
                plain(pop, policy), policy, pop.trajectories, own, AmortisedConfig(), members,
                from_actions=act)
    return out


def run_one(players: dict[str, ContextualPolicy], seed: int, episodes: int,
            est: dict[str, Estimator]) -> list[dict[str, Any]]:
    rows = []
    w, _ = sample_weights(DERK_POPULATION, 2, seed)
    inferring = players["own"]
    for who, policy in players.items():
        config = policy_arena_config(policy)
        pop = record_population(policy, lambda n, c=config: VectorArena(n, c), w, episodes,
                                seed=seed, bot=HeuristicBot(),
                                lean=not {"tested", "actions"} & set(est))  # fmt: skip
        for name, estimator in est.items():
            t0 = time.perf_counter()
            post = estimator(pop, inferring)
            seconds = time.perf_counter() - t0
            flagged, read = post.unlike_policy, post.from_actions
            rows.append({"players": who, "estimator": name, "seed": seed, "seconds": seconds,
                         "unlike": float("nan") if flagged is None else float(flagged.mean()),
                         "from_actions": float("nan") if read is None else float(read.mean()),
                         **interval_scores(w[:, 0], post.mean[:, 0], post.lower[:, 0],
                                           post.upper[:, 0])})  # fmt: skip
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| players | estimator | seeds | rho | MAE | 90% coverage | width | flagged | "
             "from actions | s |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for who, name in dict.fromkeys((r["players"], r["estimator"]) for r in rows):
        sel = [r for r in rows if (r["players"], r["estimator"]) == (who, name)]
        cells = mean_sd_cells(sel, (("rho", ".3f"), ("mae", ".3f"), ("coverage", ".2f"),
                                    ("width", ".3f")))  # fmt: skip
        for key in ("unlike", "from_actions"):
            shares = [r[key] for r in sel if r.get(key, np.nan) == r.get(key, np.nan)]
            cells.append(f"{np.mean(shares):.2f}" if shares else "")
        cells.append(f"{np.mean([r.get('seconds', np.nan) for r in sel]):.1f}")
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
