"""Players among players: populations dealt into whole matches, inferred with the default
(bots-only) model and with the population as the other units (:mod:`irl.match_model`).

    python -m irl.experiments.matches --out runs/matches                 # seeds 0-4
    python -m irl.experiments.matches --out runs/matches_val --seeds 100 101   # validation

For every population (``derk``: the paper's two clusters, 16 + 20 players; ``spread``: 36
players with w_dmg uniform on [0, 1]), lineup (``random``: the units dealt anew every match;
``teams``: every player keeps the same two teammates; ``mixed``: random lineups with
``--bot-seats`` seats of every match played by heuristic bots, a mixed log) and seed, each
player plays ``--matches`` matches with the shipped policy on every unit at its player's w.
Reported per row, mean +- sd over the seeds: Pearson rho, MAE, 90% coverage and width of
w_dmg, and the wall time of the whole population's inference. The rows: ``default`` (the
shipped models of heuristic bots, returns alone), ``match model`` (returns alone) and
``actions`` (the default of ``irl.infer --match-model``: the match model, with the players
whose own actions the policy explains read from them, :mod:`irl.action_read`). The
players are the very policy the IRL uses (the best case) unless ``--players`` names another
checkpoint (e.g. an independently trained policy: players who are not the policy).
``results.json`` keeps every seed's figures and is rewritten after every run, so an
interrupted experiment keeps what it finished.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena.cli import dataclass_parser, option, parse_dataclass
from irl.action_read import with_action_read
from irl.amortised import Posterior
from irl.compat import env_factory_from_config
from irl.ensemble import returns_spread
from irl.experiments.tables import mean_sd_cells, save_rows, save_table
from irl.gradient import IRLConfig, solve_population
from irl.match_gradient import solve_matches
from irl.match_model import MatchConfig, infer_matches
from irl.matches import LINEUPS, deal, play_matches
from irl.metrics import interval_scores, mae, pearson
from irl.players import infer_weights
from irl.population import DERK_POPULATION, SubPopulation, sample_weights
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config

PROG = ("irl.experiments.matches", "crlirl-matches")
POPULATIONS = {
    "derk": tuple(sp.scaled(0.8) for sp in DERK_POPULATION),  # 16 + 20: fills 6 matches
    "spread": (SubPopulation("spread", 36, "beta", (1.0, 1.0)),),
}


@dataclass(frozen=True)
class MatchesExperiment:
    """One run of ``python -m irl.experiments.matches``."""

    out: str
    """Output directory (created): results.json, results.md."""
    populations: tuple[str, ...] = field(default=("derk", "spread"), metadata=option(
        nargs="+", choices=tuple(POPULATIONS)))  # fmt: skip
    """Populations: derk (the paper's two clusters, 36 players) and spread (uniform)."""
    lineups: tuple[str, ...] = field(default=LINEUPS, metadata=option(
        nargs="+", choices=(*LINEUPS, "mixed")))  # fmt: skip
    """random (units dealt anew every match), teams (fixed teams of three) and mixed (random,
    --bot-seats seats of every match heuristic bots)."""
    bot_seats: int = 2
    """Seats of every match played by heuristic bots in the mixed lineup."""
    players: str | None = None
    """Checkpoint of the policy that plays every player's unit (default: the shipped policy
    the IRL infers with, the best case). Another policy trained the same way (``crlirl-train
    --seed 4``) measures players who are not the policy."""
    gradient: bool = False
    """Also gradient IRL (Algorithm 2 at :data:`GRADIENT`'s budget): against heuristic bots
    (the paper's set-up) and with the co-players at their current estimates
    (irl.match_gradient)."""
    seeds: tuple[int, ...] = field(default=(0, 1, 2, 3, 4), metadata=option(nargs="+"))
    """Population seeds reported (choices were made on validation seeds 100 and 101)."""
    matches: int = 64
    """Matches every player plays (episodes per player)."""
    threads: int = 1
    """Torch CPU threads."""
    mean_field_only: bool = False
    """Mean-field rounds for every log, not the teammate slices (MatchConfig's
    teammate_slices=False; compared on validation seed 100, not chosen)."""
    no_teammate_spread: bool = False
    """Leave the teammates' shared uncertainty out of the slices' intervals (MatchConfig's
    teammate_spread=False: the model before it; compared on validation seed 100)."""
    no_joint_teams: bool = False
    """Fixed teams: iterate every player's estimate against the teammates' current ones
    instead of reading a team's three players jointly (MatchConfig's joint_teams=False: the
    model before it; compared on validation seed 100)."""
    ensemble: bool = False
    """Add the shipped ensemble members' spread of mean returns around v2's
    (:func:`irl.ensemble.returns_spread`; MatchConfig's policy_spread) to the model error of
    the players whose own actions v2 would not take (the action test, irl.policy_fit, as
    irl.infer does; --widen all: every player's): players who may not be the policy."""
    widen: str = field(default="unlike", metadata=option(choices=("unlike", "all")))
    """With --ensemble: whom the spread widens, the players the action test flags or all."""
    no_progress: bool = False
    """Hide progress bars."""

    def __post_init__(self) -> None:
        if self.players is not None and not Path(self.players).is_file():
            raise ValueError(f"--players {self.players}: no such file; expected a policy "
                             "checkpoint (.pt)")


def scores(post: Posterior, truth: np.ndarray) -> dict[str, float]:
    """:func:`irl.metrics.interval_scores` of w_dmg, players in ``post.players`` order."""
    return interval_scores(truth[post.players, 0], post.mean[:, 0], post.lower[:, 0],
                           post.upper[:, 0])


GRADIENT = IRLConfig.derk(n_sim=8)
"""Table 2's Derk column with 8 episodes simulated per user and iteration (the ring of the
last 32 fills in four iterations): a quarter of the paper's simulation."""


def gradient_rows(policy: ContextualPolicy, factory: Any, demos: Any, w: np.ndarray,
                  seed: int, progress: bool) -> dict[str, Any]:
    """Gradient IRL against heuristic bots and on the match log itself, scored on w_dmg."""
    out = {}
    for name, solve in (("gradient_bots", lambda: solve_population(
            demos, policy, factory, GRADIENT, seed=seed, bot=HeuristicBot(),
            progress=progress)),
            ("gradient_matches", lambda: solve_matches(demos, policy, factory, GRADIENT,
                                                       seed=seed, progress=progress))):
        t0 = time.perf_counter()
        res = solve()
        est = res.weights[:, 0]
        out[name] = {"rho": pearson(w[res.user_ids, 0], est),
                     "mae": mae(w[res.user_ids, 0], est),
                     "seconds": time.perf_counter() - t0,
                     "env_steps": int(res.env_steps.sum())}  # fmt: skip
    return out


def run_one(policy: ContextualPolicy, population: str, lineup: str, seed: int,
            matches: int, progress: bool, bot_seats: int = 2, gradient: bool = False,
            slices: bool = True, spread: bool = True, joint: bool = True,
            players: ContextualPolicy | None = None,
            policy_spread: np.ndarray | None = None, widen: str = "unlike") -> dict[str, Any]:
    """One population's log (played by ``players``, default ``policy``) inferred with
    ``policy``'s default and match models."""
    # A plain object, not a closure: the match model's matches then run on every core.
    factory = env_factory_from_config({"env": "VectorArena",
                                       **policy_arena_config(policy).to_dict()})

    w, _ = sample_weights(POPULATIONS[population], 2, seed)
    ids = np.arange(len(w))
    bots = bot_seats if lineup == "mixed" else 0
    lineups = deal(ids, matches, "random" if bots else lineup, seed, bots=bots)
    demos = play_matches(players or policy, factory, lineups, {int(u): w[u] for u in ids},
                         seed=seed, bot=HeuristicBot() if bots else None)  # fmt: skip
    t0 = time.perf_counter()
    default = infer_weights(demos, policy, ignore_coplayers=True, progress=False,
                            from_actions=False)
    t_default = time.perf_counter() - t0
    flagged = default.unlike_policy  # the action test, made by the default estimator
    listed = None if flagged is None or widen == "all" else tuple(
        int(u) for u in default.players[flagged])  # fmt: skip
    config = MatchConfig(seed=seed, teammate_slices=slices, teammate_spread=spread,
                         joint_teams=joint, policy_spread=policy_spread,
                         spread_players=listed if policy_spread is not None else None)
    result = infer_matches(demos, policy, factory, config, progress=progress)
    extra = gradient_rows(policy, factory, demos, w, seed, progress) if gradient else {}
    if flagged is not None:  # the default of irl.infer --match-model: and from actions
        t0 = time.perf_counter()
        row = {int(u): j for j, u in enumerate(default.players)}
        tested = replace(result.posterior, action_fit_p=default.action_fit_p[
            [row[int(u)] for u in result.posterior.players]])  # fmt: skip
        read = with_action_read(tested, policy, demos)
        extra["actions"] = {**scores(read, w), "from_actions": float(read.from_actions.mean()),
                            "seconds": result.seconds + time.perf_counter() - t0}
    return {"population": population, "lineup": lineup, "seed": seed, **extra,
            "flagged": None if flagged is None else float(flagged.mean()),
            "default": {**scores(default, w), "seconds": t_default},
            "match_model": {**scores(result.posterior, w), "seconds": result.seconds,
                            "iterations": len(result.moves), "converged": result.converged,
                            "simulated_episodes": int(sum(m.design.shape[0] * m.episodes
                                                          for m in result.models))}}


def table(rows: list[dict[str, Any]]) -> str:
    """Mean +- sd over seeds, one line per population, lineup and model."""
    lines = ["| population | lineup | model | seeds | rho | MAE | 90% coverage | width | s |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    groups = dict.fromkeys((r["population"], r["lineup"]) for r in rows)
    for pop, lineup in groups:
        sel = [r for r in rows if (r["population"], r["lineup"]) == (pop, lineup)]
        models = [m for m in ("default", "match_model", "actions", "gradient_bots",
                              "gradient_matches") if m in sel[0]]
        for model in models:
            cells = mean_sd_cells([r[model] for r in sel], (
                ("rho", ".3f"), ("mae", ".3f"), ("coverage", ".2f"), ("width", ".3f"),
                ("seconds", ".0f")))  # fmt: skip
            lines.append(f"| {pop} | {lineup} | {model.replace('_', ' ')} | {len(sel)} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    return dataclass_parser(MatchesExperiment, PROG, __doc__)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_dataclass(build_parser(), MatchesExperiment, argv, folders=("out",))
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if "mixed" in args.lineups:
        for pop in args.populations:
            size = sum(sp.size for sp in POPULATIONS[pop])
            if not 0 < args.bot_seats < 6 or size % (6 - args.bot_seats):
                raise SystemExit(f"--bot-seats {args.bot_seats}: the {pop} population's {size} "
                                 f"players must fill the {6 - args.bot_seats} other seats of "
                                 "every match; expected 1-5 seats that divide it")
    policy = ContextualPolicy.load(DEFAULT_POLICY)
    players = None if args.players is None else ContextualPolicy.load(args.players)
    if players is not None and policy_arena_config(players) != policy_arena_config(policy):
        raise SystemExit(f"--players {args.players}: its arena differs from the shipped "
                         "policy's; expected a policy of the same game")
    spread = returns_spread() if args.ensemble else None
    rows: list[dict[str, Any]] = []
    for pop in args.populations:
        for lineup in args.lineups:
            for seed in args.seeds:
                rows.append(run_one(policy, pop, lineup, seed, args.matches,
                                    not args.no_progress, args.bot_seats, args.gradient,
                                    not args.mean_field_only,
                                    not args.no_teammate_spread,
                                    not args.no_joint_teams, players, spread,
                                    args.widen))  # fmt: skip
                rows[-1]["players"] = args.players or "the inferring policy"
                rows[-1]["ensemble"] = args.ensemble
                r = rows[-1]["match_model"]
                print(f"{pop} {lineup} seed {seed}: MAE {r['mae']:.3f} coverage "
                      f"{r['coverage']:.2f} ({r['seconds']:.0f} s); flagged by the action "
                      f"test: {rows[-1]['flagged']}", flush=True)
                save_rows(out, args, rows)
    save_table(out, table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
