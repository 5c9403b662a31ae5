"""Contextual RL + IRL on a MOMAland env: every agent of every episode is a player.

    python -m selfplay.train --env momaland:catch_v0 --out runs/catch --total-steps 1000000
    python -m irl.experiments.momaland --policy runs/catch/policy.pt --out runs/catch/irl

Given a contextual policy trained on a MOMAland parallel env (its checkpoint names the env),
each population seed draws ``--players`` players with w ~ Dirichlet(1), deals them into
``--rounds`` rounds of random lineups (every player plays every round, on any agent:
:func:`irl.matches.deal`) and plays every match with the policy on every agent at its
player's w (the players are the very policy the IRL uses: the best case). Every player's w
is inferred from the log by

* ``mean field, round 0``: amortised IRL with the other agents played by the policy at w
  drawn uniformly from the simplex (the first model of :func:`irl.match_model.infer_matches`);
* ``match model``: the fixed point, further rounds with the co-players drawn from the last
  round's posteriors (``irl.infer --match-model``);
* ``match model, and from actions where they fit``: the default of ``irl.infer
  --match-model`` (discrete actions): the players whose own actions the policy explains
  read from them (:mod:`irl.action_read`), the others as the match model reads them;
* ``gradient``: the paper's Algorithm 2 with the co-players of every logged episode at
  their current estimates (:func:`irl.match_gradient.solve_matches`, ``--gradient-seeds``).

Reported: Pearson rho, MAE, 90% coverage and width averaged over the K weights, the rounds,
the wall time and the median identifiability floor of round 0's model (:mod:`irl.diagnose`:
the smallest sd of w any unbiased estimator reaches from ``--rounds`` episodes' mean
returns); population seed 100 is a validation seed, printed apart; the figures are
mean +- sd over ``--seeds``. ``results.json`` is rewritten after every seed.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena.cli import dataclass_parser, option, parse_dataclass
from irl.action_read import readable, with_action_read
from irl.amortised import AmortisedEstimator
from irl.compat import check_match, env_factory_from_config, policy_env_config
from irl.diagnose import diagnose_returns
from irl.experiments.tables import mean_sd_cells, save_rows, save_table
from irl.gradient import IRLConfig
from irl.infer_options import check_design
from irl.match_gradient import solve_matches
from irl.match_model import MatchConfig, infer_matches
from irl.matches import deal, play_matches
from irl.metrics import mean_scores
from irl.policy_fit import with_action_test
from irl.population import SubPopulation, sample_weights
from irl.response import DesignConfig
from selfplay.checkpoint import ContextualPolicy

PROG = ("irl.experiments.momaland", "crlirl-momaland")
VALIDATION_SEED = 100


@dataclass(frozen=True)
class MOMAlandExperiment:
    """One run of ``python -m irl.experiments.momaland``."""

    policy: str
    """Contextual policy trained on a MOMAland env (python -m selfplay.train --env
    momaland:NAME)."""
    out: str
    """Output directory (created): results.json, results.md."""
    players: int = 40
    """Players per population (a multiple of the env's agents)."""
    rounds: int = 64
    """Rounds of matches: episodes per player."""
    seeds: tuple[int, ...] = field(default=(0, 1, 2, 3, 4), metadata=option(nargs="+"))
    """Population seeds reported (mean +- sd)."""
    gradient_seeds: tuple[int, ...] = field(default=(), metadata=option(nargs="*"))
    """Seeds on which gradient IRL runs too (none by default: it simulates 40 x 32
    episodes per player per iteration)."""
    gradient_iterations: int = IRLConfig.derk().iterations
    """Gradient IRL's iterations I (Table 2: 40)."""
    grid: int = 21
    """Design points per axis of every round's response model."""
    response_episodes: int = 128
    """Episodes per design point of every round."""
    match_rounds: int = 3
    """Most mean-field rounds (round 0 included)."""
    no_progress: bool = False
    """Hide the progress bars."""

    def __post_init__(self) -> None:
        for name in ("players", "rounds", "grid", "response_episodes", "match_rounds",
                     "gradient_iterations"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')}: expected a positive count, "
                                 f"got {getattr(self, name)}")


def run_seed(args: MOMAlandExperiment, policy: ContextualPolicy, factory: Any, seed: int,
             gradient: IRLConfig | None) -> list[dict[str, Any]]:
    units = factory(1).agents_per_slot
    k = len(policy.subreward_names or ())
    w, _ = sample_weights((SubPopulation("spread", args.players, "dirichlet", (1.0,) * k),),
                          k, seed)  # fmt: skip
    ids = np.arange(args.players)
    lineups = deal(ids, args.rounds, seed=seed, units=units)
    log = play_matches(policy, factory, lineups, {int(i): w[i] for i in ids}, seed=seed)
    config = MatchConfig(mean_field=DesignConfig(grid=args.grid,
                                                 episodes=args.response_episodes),
                         rounds=args.match_rounds, seed=seed)  # fmt: skip
    result = infer_matches(log, policy, factory, config, progress=not args.no_progress)
    rows = []
    m0 = result.models[0]
    floor = diagnose_returns(m0.design, m0.returns[..., :k], m0.subreward_names,
                             experts=args.rounds).summary()  # fmt: skip
    first = AmortisedEstimator(m0, config.amortised).infer_demos(log)
    readings = [("mean field, round 0", first, result.models[0].info["seconds"], 1),
                ("match model", result.posterior, result.seconds, len(result.models))]
    if readable(policy, log):  # the default of irl.infer --match-model
        t0 = time.perf_counter()
        read = with_action_read(with_action_test(policy, log, result.posterior), policy, log)
        readings.append(("match model, and from actions where they fit", read,
                         result.seconds + time.perf_counter() - t0, len(result.models)))
    for name, post, seconds, rounds in readings:
        truth = w[post.players]
        rows.append({"seed": seed, "model": name, "rounds": rounds, "seconds": seconds,
                     "median_floor": floor["median_floor"],
                     "from_actions": (np.nan if post.from_actions is None
                                      else float(post.from_actions.mean())),
                     **mean_scores(truth, post.mean, post.lower, post.upper)})  # fmt: skip
    if gradient is not None:
        res = solve_matches(log, policy, factory, gradient, seed=seed,
                            progress=not args.no_progress)  # fmt: skip
        truth = w[np.asarray(res.user_ids, np.int64)]
        rows.append({"seed": seed, "model": "gradient, co-players at their estimates",
                     "rounds": gradient.iterations, "seconds": res.seconds,
                     **mean_scores(truth, res.weights)})  # fmt: skip
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| model | seeds | rho | MAE | 90% coverage | width | rounds | s | floor |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name in dict.fromkeys(r["model"] for r in rows):
        sel = [r for r in rows if r["model"] == name]
        cells = mean_sd_cells(sel, (("rho", ".3f"), ("mae", ".3f"), ("coverage", ".2f"),
                                    ("width", ".3f"), ("rounds", ".1f"), ("seconds", ".0f"),
                                    ("median_floor", ".3f")))
        lines.append(f"| {name} | {len(sel)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = dataclass_parser(MOMAlandExperiment, PROG, __doc__)
    args = parse_dataclass(p, MOMAlandExperiment, argv, folders=("out",))
    torch.set_num_threads(1)
    policy = ContextualPolicy.load(args.policy)
    env_config = policy_env_config(policy)
    if env_config is None or env_config.get("env") != "MOMAlandBatch":
        p.error(f"--policy {args.policy}: not trained on a MOMAland env (its env: "
                f"{None if env_config is None else env_config.get('env')})")
    factory = env_factory_from_config(env_config)
    check_match(policy, factory)
    units = factory(1).agents_per_slot
    if args.players % units:
        p.error(f"--players {args.players}: expected a multiple of the env's {units} agents")
    try:
        check_design(DesignConfig(grid=args.grid, episodes=args.response_episodes),
                     len(policy.subreward_names or ()), "--grid")
    except ValueError as exc:
        p.error(str(exc))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gradient = IRLConfig.derk(iterations=args.gradient_iterations)
    t0 = time.perf_counter()
    validation = run_seed(args, policy, factory, VALIDATION_SEED, None)
    print(f"validation seed {VALIDATION_SEED}:\n" + table(validation), flush=True)
    rows: list[dict[str, Any]] = []
    for seed in args.seeds:
        rows += run_seed(args, policy, factory, seed,
                         gradient if seed in args.gradient_seeds else None)
        save_rows(out, args, [*validation, *rows])
    save_table(out, f"{env_config['env_id']}, {args.players} players x {args.rounds} rounds, "
                    f"seeds {list(args.seeds)} ({time.perf_counter() - t0:.0f} s):\n\n"
                    + table(rows))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
