"""A recovery experiment: simulate players with known weights, infer them, score and plot.

The body of the paper's Derk experiment (Section 4.2), shared by ``irl.experiments.derk`` and
the main job ``irl.demo``: simulate a population with a contextual policy, recover every
player's w with gradient IRL (:func:`run_experiment`) or amortised IRL from the policy's
response models (:func:`run_amortised`), and write the weights, Pearson rho and MAE, and
Figure 3's histograms and cross-plot.
"""

from __future__ import annotations

import resource
import time
from dataclasses import replace
from pathlib import Path

from arena.atomic import atomic_write_bytes
from arena.core import VectorArena
from irl.action_read import read_ensemble
from irl.amortised import AmortisedEstimator
from irl.compat import env_factory_from_config
from irl.demos import save_demos
from irl.ensemble import members_for
from irl.gradient import IRLConfig, solve_population
from irl.metrics import interval_scores, mae, pearson, per_subreward
from irl.plots import (
    plot_convergence,
    plot_cross,
    plot_population_histograms,
    to_json,
    write_results,
)
from irl.population import simulate_population
from irl.response import load_response
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy


def run_experiment(policy: ContextualPolicy, out: Path, arena_cfg, subpops, episodes: int,
                   config: IRLConfig, seed: int = 0, bot_name: str = "heuristic",
                   shard_size: int | None = None, progress: bool = True,
                   save_all_demos: bool = False, policy_path: str | None = None,
                   plots: int = 4, workers: int = 1) -> tuple[dict, object, object]:
    """Simulate the population, infer every user's w, write results and figures to ``out``.

    Returns (summary, population, IRL result); shared by ``irl.experiments.derk`` and ``irl.demo``.
    ``workers``: processes of the gradient IRL (:func:`irl.gradient.solve_population`).
    """
    out.mkdir(parents=True, exist_ok=True)
    names = tuple(arena_cfg.subrewards)

    # A plain object, not a closure, so that gradient IRL's helper processes can build it.
    factory = env_factory_from_config({"env": "VectorArena", **arena_cfg.to_dict()})
    bot = BOTS[bot_name]()
    t0 = time.perf_counter()
    pop = simulate_population(policy, factory, 2, subpops, episodes=episodes, seed=seed,
                              bot=bot, lean=not save_all_demos)
    t_pop = time.perf_counter() - t0
    if pop.trajectories is not None:
        save_demos(out / "demos.npz", pop.trajectories)
    t1 = time.perf_counter()
    result = solve_population(pop.expert_returns(), policy, factory, config, seed=seed,
                              bot=bot, shard_size=shard_size, progress=progress,
                              workers=workers)
    t_irl = time.perf_counter() - t1  # wall time: with workers, shards overlap
    n_users = len(pop.user_ids)
    true_d, rec_d = pop.weights[:, 0], result.weights[:, 0]
    rho = pearson(true_d, rec_d) if n_users > 1 else float("nan")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    summary = {
        "users": n_users, "episodes_per_user": episodes, "rho_w_dmg": rho,
        "mae_w_dmg": mae(true_d, rec_d), "per_subreward": per_subreward(
            pop.weights, result.weights, names),
        "irl_seconds": t_irl, "seconds_per_user": t_irl / n_users,
        "env_steps_per_user": float(result.env_steps.mean()),
        "learner_steps_per_user": float(result.learner_steps.mean()),
        "population_seconds": t_pop, "peak_memory_mb": peak_mb, "config": result.config,
        "policy": policy_path, "bot": bot_name, "seed": seed,
    }  # fmt: skip
    write_results(out, result.user_ids, result.weights, names, pop.weights,
                  extra={"subpopulation": list(pop.labels),
                         "env_steps": result.env_steps.tolist()}, summary=summary)
    plot_population_histograms(out / "population_histograms.png", true_d, rec_d, pop.labels)
    plot_cross(out / "cross_plot.png", true_d, rec_d, pop.labels)
    for j in range(min(plots, n_users)):
        plot_convergence(out / f"convergence_user_{j}.png", result.w_history[:, j], names,
                         pop.weights[j], title=f"user {j} ({pop.labels[j]})")
    atomic_write_bytes(out / "summary.json", to_json(summary).encode())
    return summary, pop, result


def run_amortised(policy: ContextualPolicy, out: Path, arena_cfg, subpops, episodes: int,
                  responses: list[Path], seed: int = 0, bot_name: str = "heuristic",
                  policy_path: str | None = None, from_actions: bool = True
                  ) -> tuple[dict, object, object]:
    """The same experiment with amortised IRL (:mod:`irl.amortised`): the population is
    simulated as above, then every player's w is read off the policy's response models
    (``responses``: files of ``python -m irl.response`` for this policy, e.g. sampling and
    greedy) with no further simulation. Every player's own actions are tested against the
    policy (:mod:`irl.policy_fit`): those it flags are widened by the ensemble shipped
    beside the policy, and (``from_actions``) those who act like it are read from their
    actions (:mod:`irl.action_read`), as ``irl.infer`` does by default. Writes the
    recovered weights with their 90% intervals, Figure 3's histograms and cross-plot.
    Returns (summary, population, posterior).
    """
    out.mkdir(parents=True, exist_ok=True)
    names = tuple(arena_cfg.subrewards)

    def factory(n: int) -> VectorArena:
        return VectorArena(n, arena_cfg)

    t0 = time.perf_counter()
    pop = simulate_population(policy, factory, len(names), subpops, episodes=episodes,
                              seed=seed, bot=BOTS[bot_name]())
    t_pop = time.perf_counter() - t0
    t0 = time.perf_counter()
    models = [load_response(p, policy) for p in responses]
    est = AmortisedEstimator(models)
    member_paths = [str(p) for p in members_for(policy).values()]
    post = read_ensemble(replace(est(pop.returns, names), players=pop.user_ids), policy,
                         pop.trajectories, models, est.config,
                         [load_response(p) for p in member_paths],
                         from_actions=from_actions)  # fmt: skip
    t_irl = time.perf_counter() - t0
    unlike = None if post.unlike_policy is None else int(post.unlike_policy.sum())
    n_users = len(pop.user_ids)
    true_d, rec_d = pop.weights[:, 0], post.mean[:, 0]
    scores = interval_scores(true_d, rec_d, post.lower[:, 0], post.upper[:, 0])
    summary = {
        "method": "amortised", "users": n_users, "episodes_per_user": episodes,
        "rho_w_dmg": scores["rho"], "mae_w_dmg": scores["mae"],
        "per_subreward": per_subreward(pop.weights, post.mean, names),
        "coverage_w_dmg": scores["coverage"], "level": post.level,
        "mean_width_w_dmg": scores["width"],
        "irl_seconds": t_irl, "seconds_per_user": t_irl / n_users, "env_steps_per_user": 0.0,
        "population_seconds": t_pop, "responses": [str(p) for p in responses],
        "levels": list(post.levels), "policy": policy_path, "bot": bot_name, "seed": seed,
        "unlike_policy": unlike, "ensemble": member_paths,
        "from_actions": None if post.from_actions is None else int(post.from_actions.sum()),
    }  # fmt: skip
    extra = {"subpopulation": list(pop.labels),
             **{f"lower_{n}": post.lower[:, i].tolist() for i, n in enumerate(names)},
             **{f"upper_{n}": post.upper[:, i].tolist() for i, n in enumerate(names)}}
    write_results(out, pop.user_ids, post.mean, names, pop.weights, extra=extra,
                  summary=summary)
    plot_population_histograms(out / "population_histograms.png", true_d, rec_d, pop.labels)
    plot_cross(out / "cross_plot.png", true_d, rec_d, pop.labels)
    atomic_write_bytes(out / "summary.json", to_json(summary).encode())
    return summary, pop, post
