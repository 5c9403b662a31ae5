"""Recover every player's reward weights from a studio's own demonstrations.

    python -m irl.infer --policy policy.pt --demos players.npz --out results/
        [--method amortised|gradient] [--response policy.response.npz ...]

reads a contextual policy checkpoint (:mod:`selfplay.checkpoint`) and a demonstrations file
(:mod:`irl.demos`), checks that they describe the same game (observation names, sub-reward
names, environment config), and infers every player's w:

* ``--method amortised`` (default): :mod:`irl.amortised`, every player's posterior from the
  policy's response model (``--response FILE``, or simulated once here and saved to
  ``--out``/response_model.npz), no per-player simulation; ``recovered_weights.csv``/``.json``
  gain each weight's credible interval, posterior sd and a ``wide`` flag, and
  ``intervals.png`` shows every player's interval against the truth where known;
* ``--method gradient``: the population IRL of :mod:`irl.gradient` (the paper's Algorithm
  2), with one convergence PNG per user (``--plots``).

Both write ``recovered_weights.csv``/``.json`` to ``--out`` and print a table.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena.cli import fields_help
from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.compat import check_match, env_factory_from_config
from irl.demos import load_demos, user_names
from irl.gradient import PRESETS, IRLConfig, IRLResult, solve_population
from irl.plots import plot_convergence, plot_intervals, write_results
from irl.response import (
    DesignConfig,
    ResponseModel,
    build_response,
    load_response,
    simulate_points,
)
from irl.trajectories import Trajectories
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy


def load_inputs(policy_path: str, demos_path: str) -> tuple[ContextualPolicy, Trajectories]:
    """Load both files, validating the demos against what the policy was trained on."""
    policy = ContextualPolicy.load(policy_path)
    expect: dict[str, Any] = {}
    for key in ("observation_names", "subreward_names", "env_config"):
        if policy.metadata.get(key) is not None:
            expect[key] = policy.metadata[key]
    demos = load_demos(demos_path, expect=expect)
    check_match(policy, env_factory_from_config(demos.metadata["env_config"]))
    return policy, demos


def print_table(result: IRLResult, names: dict[int, str], true_w: dict[int, np.ndarray],
                file: Any = None) -> None:
    """One line per user: id, name, recovered (and true) weights, env steps."""
    file = sys.stdout if file is None else file  # looked up now, so redirection works
    sub = result.subreward_names
    head = ["user", "name", *[f"w_{n}" for n in sub]]
    if true_w:
        head += [f"true_{n}" for n in sub]
    head.append("env_steps")
    print("  ".join(f"{h:>12}" for h in head), file=file)
    for j, u in enumerate(result.user_ids):
        cells = [str(int(u)), names.get(int(u), str(u))[:12]]
        cells += [f"{x:.3f}" for x in result.weights[j]]
        if true_w:
            cells += [f"{x:.3f}" for x in true_w.get(int(u), np.full(len(sub), np.nan))]
        cells.append(str(int(result.env_steps[j])))
        print("  ".join(f"{c:>12}" for c in cells), file=file)


def true_weights(demos: Trajectories) -> dict[int, np.ndarray]:
    """Known true w per user (first episode's row), skipping users whose w is NaN."""
    out = {}
    for u in demos.user_ids():
        w = demos.weights[demos.users == u][0]
        if np.all(np.isfinite(w)):
            out[int(u)] = w
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m irl.infer", description=__doc__,
        epilog=fields_help(IRLConfig, "Gradient IRL's hyperparameters (IRLConfig; --preset "
                                      "picks Table 2's values, the options above override):"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--policy", required=True, help="contextual policy checkpoint "
                   "(selfplay.checkpoint.save_policy) trained on the same game as the demos")
    p.add_argument("--demos", required=True, help="demonstrations file (.npz, format in "
                   "irl/demos.py): the players' episodes")
    p.add_argument("--out", required=True, help="directory for the results (created)")
    p.add_argument("--method", choices=("amortised", "gradient"),
                   help="amortised (the default: posteriors from the response model, with "
                   "intervals; more accurate on every population measured) or gradient "
                   "(the paper's population IRL, simulating per player; chosen by default "
                   "when a gradient option --preset/--iterations/--lr/--n-sim/--init is given)")
    p.add_argument("--response", nargs="+", help="amortised: response model file(s) of this "
                   "policy and env (python -m irl.response; one per rationality level, e.g. "
                   "a sampling and a --deterministic one; with two or more --epsilon rates "
                   "each player's rate is read continuously between them and reported as "
                   "epsilon with its interval); built and saved to OUT if not given")
    p.add_argument("--population-prior", action="store_true", help="amortised, several "
                   "levels: fit the prior over the rationality levels to these players "
                   "(empirical Bayes; written as level_prior in the summary) instead of one "
                   "share per kind of player")
    p.add_argument("--greedy-level", action="store_true", help="amortised, no --response: "
                   "also simulate the policy acting greedily and infer each player's "
                   "rationality level (sampling or greedy) jointly with w")
    p.add_argument("--response-episodes", type=int, default=DesignConfig().episodes,
                   help="amortised: episodes per design point when building the model")
    p.add_argument("--response-grid", type=int, default=DesignConfig().grid,
                   help="amortised: design points per axis when building the model")
    p.add_argument("--ensemble", nargs="+", default=[], metavar="FILE", help="amortised: "
                   "response models of other policies trained the same way (other seeds); "
                   "their spread around this policy's widens every interval, for players who "
                   "are not exactly this policy")
    p.add_argument("--refine", type=int, default=0, metavar="K", help="amortised: then run K "
                   "gradient-IRL iterations (the --preset's other settings) from every "
                   "player's posterior mean; w becomes the refined one, the intervals stay "
                   "the amortised posterior's (default 0: no refinement)")
    p.add_argument("--level", type=float, default=0.9, help="amortised: credible level "
                   "of the intervals (default 0.9)")
    p.add_argument("--preset", choices=sorted(PRESETS),
                   help="Table 2 hyperparameters to start from (default: derk)")
    p.add_argument("--iterations", type=int, help="IRL iterations I (overrides the preset)")
    p.add_argument("--lr", type=float, help="Adam learning rate on nu (overrides the preset)")
    p.add_argument("--n-sim", type=int, help="episodes simulated per user per iteration")
    p.add_argument("--init", choices=("random", "uniform"), help="initial weights: random "
                   "nu (paper) or uniform w")
    p.add_argument("--seed", type=int, default=0, help="root seed; per-user seeds derive "
                   "from (seed, user id), so any --users subset gives the same per-user result")
    p.add_argument("--bot", choices=sorted(BOTS), default="heuristic",
                   help="policy of the units the player does not control (arena only; the "
                   "paper's IRL uses the heuristic bot)")
    p.add_argument("--learner-unit", type=int, default=0, help="arena unit (0-5) the player "
                   "is simulated on (default 0 = home_0)")
    p.add_argument("--users", type=int, nargs="*", help="solve only these user ids (a shard)")
    p.add_argument("--shard-size", type=int, help="users per batched rollout (bounds memory)")
    p.add_argument("--plots", type=int, default=20, help="convergence PNGs for the first N "
                   "users (default 20; 0 = none)")
    p.add_argument("--smooth", type=int, default=1, help="moving-average window of the "
                   "convergence plots (the paper uses 50 for 1200 iterations)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: "
                   "the policy's batches are small, and more threads mostly wait on each "
                   "other, many times slower on a busy machine)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS", help="run on Ray "
                   "(pip install 'crlirl[ray]'): gradient IRL's user shards, the response "
                   "model's design points and the amortised per-player inference as Ray "
                   "tasks, same results as without; ADDRESS is a cluster (auto, HOST:6379), "
                   "none starts a local Ray (irl.distributed)")
    p.add_argument("--ray-shards", type=int, help="with --ray: shards (default: one per "
                   "CPU of the Ray cluster)")
    return p


def solver(args: argparse.Namespace) -> Any:
    """solve_population, or its Ray version (irl.distributed, imported only with --ray)."""
    if not args.ray:
        return solve_population
    from functools import partial

    from irl import distributed

    return partial(distributed.solve_population, address=args.ray, num_shards=args.ray_shards)


def config_from_args(args: argparse.Namespace) -> IRLConfig:
    over = {k: v for k, v in (("iterations", args.iterations), ("lr", args.lr),
                              ("n_sim", args.n_sim), ("init", args.init)) if v is not None}
    return replace(PRESETS[args.preset or "derk"], **over)


def chosen_method(args: argparse.Namespace) -> str:
    """--method, else gradient when a gradient-IRL option was given, else amortised."""
    if args.method:
        return args.method
    gradient_opts = (args.preset, args.iterations, args.lr, args.n_sim, args.init)
    return "gradient" if any(v is not None for v in gradient_opts) else "amortised"


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    try:
        policy, demos = load_inputs(args.policy, args.demos)
        config = config_from_args(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    factory = env_factory_from_config(demos.metadata["env_config"])
    is_arena = demos.metadata["env_config"].get("env", "VectorArena") == "VectorArena"
    bot = BOTS[args.bot]() if is_arena else None
    names, truth = user_names(demos), true_weights(demos)
    ids = args.users if args.users else [int(u) for u in demos.user_ids()]
    if chosen_method(args) == "amortised":
        return run_amortised(args, policy, demos, factory, bot, ids, names, truth)
    result = solver(args)(demos, policy, factory, config, seed=args.seed, user_ids=ids,
                          bot=bot, learner_unit=args.learner_unit,
                          shard_size=args.shard_size, progress=not args.no_progress)
    out = Path(args.out)
    sub = result.subreward_names
    tw = np.stack([truth.get(int(u), np.full(len(sub), np.nan)) for u in result.user_ids])
    write_results(out, result.user_ids, result.weights, sub, tw if truth else None,
                  extra={"name": [names.get(int(u), str(u)) for u in result.user_ids],
                         "env_steps": result.env_steps.tolist()},
                  summary={"config": result.config, "seconds": result.seconds,
                           "policy": args.policy, "demos": args.demos})  # fmt: skip
    for j, u in enumerate(result.user_ids[: max(0, args.plots)]):
        plot_convergence(out / f"convergence_user_{int(u)}.png", result.w_history[:, j], sub,
                         truth.get(int(u)), window=args.smooth,
                         title=f"user {int(u)} ({names.get(int(u), u)})")  # fmt: skip
    print_table(result, names, truth)
    print(f"{len(ids)} users in {result.seconds:.1f} s; results in {out}")
    return 0


def response_for(args: argparse.Namespace, policy: ContextualPolicy, demos: Trajectories,
                 factory: Any, bot: Any) -> list[ResponseModel]:
    """The stored response models (checked against policy and env), or fresh ones."""
    env_config = demos.metadata["env_config"]
    if args.response:
        return [load_response(path, policy, env_config) for path in args.response]
    models = []
    for greedy in (False, True) if args.greedy_level else (False,):
        config = DesignConfig(episodes=args.response_episodes, grid=args.response_grid,
                              seed=args.seed, learner_unit=args.learner_unit,
                              deterministic=greedy)  # fmt: skip
        simulate = None
        if args.ray:
            from irl.distributed import RaySimulator

            simulate = RaySimulator(simulate_points, args.ray, args.ray_shards)
        model = build_response(policy, factory, config, bot, progress=not args.no_progress,
                               simulate=simulate)
        model.check(env_config=env_config, where="the response model just simulated")
        model.save(Path(args.out) / f"response_model{'_greedy' if greedy else ''}.npz")
        models.append(model)
    return models


def print_intervals(ids: Sequence[int], point: np.ndarray, post: Posterior,
                    sub: Sequence[str], names: dict[int, str], truth: dict[int, np.ndarray]
                    ) -> None:
    head = ["user", "name", *[f"w_{n}" for n in sub], f"{post.level:.0%} interval"]
    head += [f"true_{n}" for n in sub] if truth else []
    print("  ".join(f"{h:>12}" for h in [*head, "episodes", "wide"]))
    for j, u in enumerate(ids):
        cells = [str(u), names.get(u, str(u))[:12], *[f"{x:.3f}" for x in point[j]],
                 f"[{post.lower[j, 0]:.2f}, {post.upper[j, 0]:.2f}]"]  # fmt: skip
        if truth:
            cells += [f"{x:.3f}" for x in truth.get(u, np.full(len(sub), np.nan))]
        cells += [str(int(post.count[j])), "wide" if post.wide[j] else ""]
        print("  ".join(f"{c:>12}" for c in cells))


def run_amortised(args: argparse.Namespace, policy: ContextualPolicy, demos: Trajectories,
                  factory: Any, bot: Any, ids: list[int], names: dict[int, str],
                  truth: dict[int, np.ndarray]) -> int:
    """``--method amortised``: posteriors of every user from the response model."""
    t0 = time.perf_counter()
    try:
        models = response_for(args, policy, demos, factory, bot)
        ensemble = [load_response(f, env_config=demos.metadata["env_config"])
                    for f in args.ensemble]
        estimator = AmortisedEstimator(models, AmortisedConfig(level=args.level), ensemble)
        known = set(int(u) for u in demos.user_ids())
        missing = [u for u in ids if u not in known]
        if missing:
            raise ValueError(f"--users: no episodes for users {missing[:10]}")
        rets = demos.returns()
        stats = estimator.stats([rets[demos.users == u] for u in ids], demos.subreward_names)
        level_prior = estimator.fit_level_prior(stats) if args.population_prior else None
        if args.ray:
            from irl.distributed import infer_posteriors

            post = infer_posteriors(estimator, stats, args.ray, args.ray_shards,
                                    progress=not args.no_progress, level_prior=level_prior)
        else:
            post = estimator.infer(stats, level_prior)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out, sub = Path(args.out), tuple(demos.subreward_names)
    point, extra = post.mean, {}
    if args.refine > 0:
        refined = solver(args)(
            demos, policy, factory, replace(config_from_args(args), iterations=args.refine),
            seed=args.seed, user_ids=ids, bot=bot, learner_unit=args.learner_unit,
            shard_size=args.shard_size, progress=not args.no_progress,
            init_weights={u: post.mean[j] for j, u in enumerate(ids)})
        point = refined.weights
        extra |= {f"amortised_{n}": post.mean[:, k].tolist() for k, n in enumerate(sub)}
        extra["env_steps"] = refined.env_steps.tolist()
    seconds = time.perf_counter() - t0
    tw = np.stack([truth.get(u, np.full(len(sub), np.nan)) for u in ids])
    extra |= {"name": [names.get(u, str(u)) for u in ids],
              "episodes": post.count.tolist(), "wide": post.wide.tolist()}
    rate = post.epsilon()
    if rate is not None:  # a rate of random actions per player, read on its axis
        extra |= {"epsilon": rate[0].tolist(), "epsilon_lower": rate[1].tolist(),
                  "epsilon_upper": rate[2].tolist()}
        if "greedy" in post.levels:
            extra["p_greedy"] = post.rationality[:, post.levels.index("greedy")].tolist()
    elif len(post.levels) > 1:
        extra |= {f"p_{lv}": post.rationality[:, i].tolist() for i, lv in enumerate(post.levels)}
    for k, n in enumerate(sub):
        extra |= {f"lower_{n}": post.lower[:, k].tolist(),
                  f"upper_{n}": post.upper[:, k].tolist(), f"sd_{n}": post.sd[:, k].tolist()}
    write_results(out, ids, point, sub, tw if truth else None, extra=extra,
                  summary={"method": "amortised", "level": post.level, "seconds": seconds,
                           "refine_iterations": args.refine, "ensemble": args.ensemble,
                           "response": args.response or str(out / "response_model.npz"),
                           "levels": list(post.levels), "policy": args.policy,
                           "level_prior": None if level_prior is None else
                           dict(zip(post.levels, level_prior.tolist(), strict=True)),
                           "response_info": [m.info for m in models],
                           "demos": args.demos})  # fmt: skip
    plot_intervals(out / "intervals.png", point[:, 0], post.lower[:, 0], post.upper[:, 0],
                   tw[:, 0] if truth else None, name=f"w_{sub[0]}", level=post.level)
    print_intervals(ids, point, post, sub, names, truth)
    print(f"{len(ids)} users in {seconds:.1f} s (amortised); results in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
