"""Contextual RL + IRL on an MO-Gymnasium environment nobody here wrote.

    python -m selfplay.train --env mo-gymnasium:deep-sea-treasure-v0 --out runs/mo_dst \\
        --total-steps 300000 --ppo num_epochs=10
    python -m irl.experiments.mo_gymnasium --policy runs/mo_dst/policy.pt --out runs/mo_dst/irl

Given a contextual policy trained on the env (its checkpoint names the env), this simulates
populations of users with known weights spread over the simplex (w ~ Dirichlet(1), played by
the policy itself: the best case, where the model is exactly right), infers every user's w
with amortised IRL (one response model of the policy, then no simulation per user) and with
gradient IRL (the paper's Algorithm 2, Table 2's Derk settings) on the same episodes (and
the players who act like the policy read from their own actions, :mod:`irl.action_read`,
the default of ``irl.infer``), and reports Pearson rho and MAE
(mean over the K weights), the amortised 90% intervals' coverage and the identifiability
floor of :mod:`irl.diagnose` (the smallest sd of w that any unbiased estimator from the
user's mean returns can reach). Population seed 100 is a validation seed, printed apart; the
reported figures are mean +- sd over ``--seeds``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena.atomic import atomic_write_text
from arena.cli import dataclass_parser, option, parse_dataclass
from irl.action_read import with_action_read
from irl.amortised import AmortisedEstimator
from irl.compat import check_match, env_factory_from_config, policy_env_config
from irl.diagnose import diagnose_returns
from irl.gradient import IRLConfig, solve_population
from irl.infer_options import check_design
from irl.metrics import mean_scores
from irl.policy_fit import with_action_test
from irl.population import SubPopulation, simulate_population
from irl.response import DesignConfig, ResponseModel
from irl.response.cache import cached_response
from irl.response.design import lattice_grid
from selfplay.checkpoint import ContextualPolicy
from selfplay.gaussian_policy import GaussianActorCritic
from selfplay.policy import ContextualActorCritic

VALIDATION_SEED = 100


def run_seed(policy: ContextualPolicy, factory, model: ResponseModel, users: int,
             episodes: int, seed: int, gradient: IRLConfig | None, progress: bool
             ) -> dict[str, Any]:
    k = model.design.shape[1]
    names = tuple(model.subreward_names)
    actions = isinstance(policy.module, ContextualActorCritic | GaussianActorCritic)
    pop = simulate_population(policy, factory, k, (SubPopulation("spread", users, "dirichlet",
                              (1.0,) * k),), episodes=episodes, seed=seed,
                              lean=not actions)  # fmt: skip
    t0 = time.perf_counter()
    post = AmortisedEstimator(model)(pop.returns, names)
    row: dict[str, Any] = {"seed": seed, "users": users, "episodes": episodes,
                           "amortised": mean_scores(pop.weights, post.mean, post.lower, post.upper)}
    row["amortised"]["seconds"] = time.perf_counter() - t0
    if actions:  # the policy's own players, read from their actions (irl.action_read)
        t0 = time.perf_counter()
        tested = with_action_test(policy, pop.trajectories, replace(post, players=pop.user_ids))
        read = with_action_read(tested, policy, pop.trajectories)
        row["actions"] = {**mean_scores(pop.weights, read.mean, read.lower, read.upper),
                          "from_actions": float(read.from_actions.mean()),
                          "seconds": row["amortised"]["seconds"] + time.perf_counter() - t0}
    if gradient is not None:
        res = solve_population(pop.expert_returns(), policy, factory, gradient,
                               seed=seed, progress=progress)  # fmt: skip
        row["gradient"] = {**mean_scores(pop.weights, res.weights), "seconds": res.seconds,
                           "env_steps_per_user": float(np.mean(res.env_steps))}
    return row


def summarise(rows: Sequence[dict[str, Any]], method: str) -> dict[str, Any]:
    have = [r[method] for r in rows if method in r]
    if not have:
        return {}
    return {key: (float(np.mean([h[key] for h in have])), float(np.std([h[key] for h in have])))
            for key in have[0]} | {"seeds": len(have)}  # fmt: skip


def fmt(summary: dict[str, Any], key: str, digits: int = 3) -> str:
    if key not in summary:
        return ""
    m, s = summary[key]
    return f"{m:.{digits}f} +- {s:.{digits}f}"


PROG = ("irl.experiments.mo_gymnasium", "crlirl-mo-gymnasium")


@dataclass(frozen=True)
class MOExperiment:
    """One run of ``python -m irl.experiments.mo_gymnasium``."""

    policy: str
    """Contextual policy trained on an MO-Gymnasium env (python -m selfplay.train --env
    mo-gymnasium:ENV_ID)."""
    out: str
    """Directory for response.npz, results.json."""
    users: int = 40
    """Users per population."""
    episodes: int = 64
    """Episodes per user."""
    seeds: tuple[int, ...] = field(default=(0, 1, 2, 3, 4), metadata=option(nargs="+"))
    """Population seeds reported (mean +- sd)."""
    gradient_seeds: tuple[int, ...] | None = field(default=None, metadata=option(nargs="*"))
    """Seeds on which gradient IRL runs too (default: all of --seeds; it simulates 40 x 32
    episodes per user)."""
    gradient_iterations: int = IRLConfig.derk().iterations
    """Gradient IRL's iterations I (Table 2: 40)."""
    grid: int | None = None
    """Response-model design points per axis (default 101 for K = 2, 21 for K > 2 up to
    the grid of at most 2,000 points: 9 for K = 6, fruit-tree's; a
    near-deterministic policy's returns change in steps, and a coarser design smears the
    steps, which left the 90% intervals covering 0.68 of the validation population on
    deep-sea-treasure at 21 points, 0.83 at 101)."""
    response_episodes: int = 128
    """Episodes per design point."""
    no_progress: bool = False
    """Hide the progress bars."""

    def __post_init__(self) -> None:
        for name in ("users", "episodes", "response_episodes", "gradient_iterations"):
            if getattr(self, name) < (2 if name == "users" else 1):
                raise ValueError(f"--{name.replace('_', '-')}: expected a positive count, "
                                 f"got {getattr(self, name)}")


def build_parser() -> argparse.ArgumentParser:
    return dataclass_parser(MOExperiment, PROG, __doc__)


def main(argv: Sequence[str] | None = None) -> int:
    p = build_parser()
    args = parse_dataclass(p, MOExperiment, argv, folders=("out",))
    torch.set_num_threads(1)  # small batches: more threads only wait on each other
    policy = ContextualPolicy.load(args.policy)
    env_config = policy_env_config(policy)
    if env_config is None or env_config.get("env") != "MOGymnasiumBatch":
        p.error(f"--policy {args.policy}: not trained on an MO-Gymnasium env (its env: "
                f"{None if env_config is None else env_config.get('env')})")
    factory = env_factory_from_config(env_config)
    check_match(policy, factory)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    k = len(policy.subreward_names or ())
    grid = args.grid or (101 if k == 2 else lattice_grid(k))
    try:
        check_design(DesignConfig(grid=grid, episodes=args.response_episodes), k, "--grid")
    except ValueError as exc:
        p.error(str(exc))
    progress = not args.no_progress
    t0 = time.perf_counter()
    model = cached_response(policy, factory, out / "response.npz",
                            DesignConfig(grid=grid, episodes=args.response_episodes), progress)
    model_seconds = model.info.get("seconds", time.perf_counter() - t0)
    diag = diagnose_returns(model.design, model.returns[..., :k], model.subreward_names,
                            experts=args.episodes).summary()
    gradient_seeds = set(args.seeds if args.gradient_seeds is None else args.gradient_seeds)
    config = IRLConfig.derk(iterations=args.gradient_iterations)

    def run(seed: int) -> dict[str, Any]:
        return run_seed(policy, factory, model, args.users, args.episodes, seed,
                        config if seed in gradient_seeds else None, progress)

    validation = run(VALIDATION_SEED)
    rows = [run(s) for s in args.seeds]
    result = {
        "env_id": env_config["env_id"], "policy": args.policy,
        "training_seconds": policy.metadata.get("seconds"),
        "training_steps": policy.metadata.get("total_steps"),
        "response_model_seconds": model_seconds, "floor": diag,
        "amortised": summarise(rows, "amortised"), "actions": summarise(rows, "actions"),
        "gradient": summarise(rows, "gradient"),
        "validation": validation, "rows": rows,
    }  # fmt: skip
    atomic_write_text(out / "results.json", json.dumps(result, indent=1))
    a, g = result["amortised"], result["gradient"]
    print(f"{result['env_id']}: K = {k}, {args.users} users x {args.episodes} episodes, "
          f"seeds {args.seeds}; policy trained {result['training_steps']} steps in "
          f"{(result['training_seconds'] or 0) / 60:.1f} min")
    print(f"  identifiability floor (sd of w, {args.episodes} episodes): median "
          f"{diag['median_floor']:.3f}, range {diag['min_floor']:.3f}-{diag['max_floor']:.3f}"
          + (f"; meaningless at {diag['degenerate_points']} of {diag['design_points']} design "
             "points, where a return never varies (a near-deterministic policy)"
             if diag["degenerate_points"] else ""))
    print(f"  amortised: rho {fmt(a, 'rho')}, MAE {fmt(a, 'mae')}, 90% coverage "
          f"{fmt(a, 'coverage', 2)}, width {fmt(a, 'width', 2)}")
    if result["actions"]:
        r = result["actions"]
        print(f"  and from actions where they fit (irl.action_read; read "
              f"{fmt(r, 'from_actions', 2)}): rho {fmt(r, 'rho')}, MAE {fmt(r, 'mae')}, "
              f"90% coverage {fmt(r, 'coverage', 2)}, width {fmt(r, 'width', 2)}")
    if g:
        print(f"  gradient ({g['seeds']} seeds): rho {fmt(g, 'rho')}, MAE {fmt(g, 'mae')}, "
              f"{fmt(g, 'seconds', 0)} s per population")
    print(f"  validation seed {VALIDATION_SEED}: {json.dumps(validation['amortised'])}"
          + (f"; from actions: {json.dumps(validation['actions'])}" if "actions" in validation
             else ""))
    print(f"wrote {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
