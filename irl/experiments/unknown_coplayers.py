"""Unknown co-players: logs that do not say who played the other units, inferred by assuming
heuristic bots (today's default models) and by the co-player library (:mod:`irl.coplayers`).

    python -m irl.experiments.unknown_coplayers --out runs/unknown           # seeds 0-4
    python -m irl.experiments.unknown_coplayers --out runs/unknown_val --seeds 100

For every world (``heuristic``: the players against heuristic bots; ``random``: against
random bots; ``matches``: whole matches of players, random lineups) and seed, 36 players
with w_dmg uniform on [0, 1] play ``--episodes`` episodes with the shipped policy, and the
lineup is dropped (a version-1 file). Reported per world and model, mean +- sd over seeds:
rho, MAE, 90% coverage and width of w_dmg, the mean probability of the true kind, the share
of players whose most likely kind is the true one and the share flagged misfit. The players
are the very policy the IRL uses (the best case).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena.cli import dataclass_parser, option, parse_dataclass
from arena.core import VectorArena
from irl.amortised import Posterior
from irl.coplayers import coplayer_probability
from irl.experiments.tables import mean_sd_cells, save_rows, save_table
from irl.matches import deal, play_matches
from irl.metrics import interval_scores
from irl.players import infer_weights
from irl.population import SubPopulation, record_population, sample_weights
from irl.shipped import DEFAULT_POLICY
from irl.trajectories import Trajectories
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config

PROG = ("irl.experiments.unknown_coplayers", "crlirl-unknown-coplayers")
WORLDS = {"heuristic": "bot:heuristic", "random": "bot:random", "matches": "population"}
SPREAD = (SubPopulation("spread", 36, "beta", (1.0, 1.0)),)


@dataclass(frozen=True)
class UnknownCoplayersExperiment:
    """One run of ``python -m irl.experiments.unknown_coplayers``."""

    out: str
    """Output directory (created): results.json, results.md."""
    worlds: tuple[str, ...] = field(default=tuple(WORLDS), metadata=option(
        nargs="+", choices=tuple(WORLDS)))  # fmt: skip
    """Who played the other units: heuristic bots, random bots, or players (matches)."""
    seeds: tuple[int, ...] = field(default=(0, 1, 2, 3, 4), metadata=option(nargs="+"))
    """Population seeds reported (choices on validation seed 100)."""
    episodes: int = 64
    """Episodes (matches) every player plays."""
    population_prior: bool = False
    """Fit the prior over the library's levels to the population (empirical Bayes)."""
    no_progress: bool = False
    """Hide progress bars."""


def play(policy: ContextualPolicy, world: str, seed: int, episodes: int
         ) -> tuple[Trajectories, np.ndarray]:
    """The players' log in ``world`` with its lineup dropped, and their true weights."""
    config = policy_arena_config(policy)

    def factory(n: int) -> VectorArena:
        return VectorArena(n, config)

    w, _ = sample_weights(SPREAD, 2, seed)
    if world == "matches":
        ids = np.arange(len(w))
        log = play_matches(policy, factory, deal(ids, episodes, "random", seed),
                           {int(u): w[u] for u in ids}, seed=seed)  # fmt: skip
    else:
        bot = HeuristicBot() if world == "heuristic" else RandomBot()
        log = record_population(policy, factory, w, episodes, seed=seed, bot=bot).trajectories
    return replace(log, **dict.fromkeys(Trajectories.LINEUP)), w


def kind_scores(post: Posterior, kind: str) -> dict[str, float]:
    prob = coplayer_probability(post)
    names = list(prob)
    best = np.array(names)[np.argmax(np.stack([prob[n] for n in names], axis=1), axis=1)]
    return {"p_true_kind": float(prob[kind].mean()), "true_kind_best": float(np.mean(best == kind))}


def run_one(policy: ContextualPolicy, world: str, seed: int, episodes: int,
            population_prior: bool) -> dict[str, Any]:
    log, w = play(policy, world, seed, episodes)
    row: dict[str, Any] = {"world": world, "seed": seed}
    for model, mode in (("assume heuristic bots", "model"), ("library", "library")):
        post = infer_weights(log, DEFAULT_POLICY, coplayers=mode, progress=False,
                             population_prior=population_prior and mode == "library")
        scores = interval_scores(w[post.players, 0], post.mean[:, 0], post.lower[:, 0],
                                 post.upper[:, 0])  # fmt: skip
        scores["misfit"] = float(post.misfit.mean())
        if mode == "library":
            scores |= kind_scores(post, WORLDS[world])
        row[model] = scores
    return row


def table(rows: list[dict[str, Any]]) -> str:
    """Mean +- sd over seeds, one line per world and model."""
    keys = (("rho", ".3f"), ("mae", ".3f"), ("coverage", ".2f"), ("width", ".3f"),
            ("p_true_kind", ".2f"), ("true_kind_best", ".2f"), ("misfit", ".2f"))
    lines = ["| world | model | seeds | rho | MAE | 90% coverage | width | p(true kind) | "
             "true kind most likely | misfit |", "|---|---|---:|" + "---:|" * 7]
    for world in dict.fromkeys(r["world"] for r in rows):
        sel = [r for r in rows if r["world"] == world]
        for model in ("assume heuristic bots", "library"):
            cells = mean_sd_cells([r[model] for r in sel], keys)
            lines.append(f"| {world} | {model} | {len(sel)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = dataclass_parser(UnknownCoplayersExperiment, PROG, __doc__)
    args = parse_dataclass(parser, UnknownCoplayersExperiment, argv, folders=("out",))
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    policy = ContextualPolicy.load(DEFAULT_POLICY)
    rows: list[dict[str, Any]] = []
    for world in args.worlds:
        for seed in args.seeds:
            rows.append(run_one(policy, world, seed, args.episodes, args.population_prior))
            lib = rows[-1]["library"]
            print(f"{world} seed {seed}: library MAE {lib['mae']:.3f} coverage "
                  f"{lib['coverage']:.2f} p(true kind) {lib['p_true_kind']:.2f}", flush=True)
            save_rows(out, args, rows)
    save_table(out, table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
