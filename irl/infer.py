"""Recover every player's reward weights from a studio's own demonstrations.

    python -m irl.infer --demos players.npz --out results/
        [--policy policy.pt] [--method amortised|gradient] [--response FILE ...]

reads a contextual policy checkpoint (:mod:`selfplay.checkpoint`; default: the shipped one)
and a demonstrations file (:mod:`irl.demos`), checks that they describe the same game
(observation names, sub-reward names, environment config) and the same co-players (who
played the other units, schema 2; ``--ignore-coplayers`` overrides), and infers every
player's w (the Python API is :func:`irl.infer_weights`):

* ``--method amortised`` (default): :mod:`irl.amortised`, every player's posterior from the
  policy's response models (``--response FILE``, else those shipped beside the policy, else
  one simulated here and saved to ``--out``/response_model.npz), no per-player simulation;
  ``recovered_weights.csv``/``.json``
  gain each weight's credible interval, posterior sd and a ``wide`` flag, and
  ``intervals.png`` shows every player's interval against the truth where known;
* ``--method gradient``: the population IRL of :mod:`irl.gradient` (the paper's Algorithm
  2), with one convergence PNG per user (``--plots``).

Both write ``recovered_weights.csv``/``.json`` and ``report.html`` (:mod:`irl.report`, one
self-contained page) to ``--out`` and print a table. Every argument, input and the output
location is checked before any simulation (:func:`validate`; a fault exits 2 with one line
naming it). The result set is written to a staging folder beside ``--out`` and swapped in
whole (:class:`arena.outputs.ResultFolder`): a folder that already holds results is refused
unless ``--overwrite``, which replaces every file of the earlier set, and a second run to
the same folder at the same time fails at once on its lock.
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

from arena.cli import dataclass_parser, fields_help, parse_dataclass
from arena.outputs import ResultFolder, check_inputs_outside, check_output_folder
from irl.action_read import read_ensemble
from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.compat import env_factory_from_config
from irl.coplayers import (
    coplayer_library,
    kind_prior,
    library_files,
    library_note,
    use_library,
)
from irl.demos import user_names
from irl.gradient import IRLConfig, solve_population
from irl.infer_matches import run_matches
from irl.infer_options import INFER_OUTPUTS, InferOptions, check_design, check_unit
from irl.infer_output import print_intervals, print_notes, print_table, true_weights
from irl.lineup import check_coplayers, unit_layout, world_of
from irl.match_gradient import solve_matches
from irl.match_model import check_match_log
from irl.players import coplayer_notes, load_inputs, models_world, response_models
from irl.plots import plot_convergence, plot_intervals, write_results
from irl.policy_fit import OTHER_WORLD, UNKNOWN_WORLD, overridden
from irl.report import REPORT, report_from_results
from irl.response import DesignConfig, ResponseModel, load_response, simulate_points
from irl.response.design import design_size
from irl.shipped import response_files
from irl.trajectories import Trajectories
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy

PROG = ("irl.infer", "crlirl-infer")


def build_parser() -> argparse.ArgumentParser:
    epilog = "\n\n".join([
        fields_help(AmortisedConfig, "AmortisedConfig fields for --amortised KEY=VALUE:"),
        fields_help(DesignConfig, "DesignConfig fields for --design KEY=VALUE:"),
        fields_help(IRLConfig, "IRLConfig fields for --irl KEY=VALUE (gradient IRL; "
                               "--preset picks Table 2's values first):")])
    return dataclass_parser(InferOptions, PROG, __doc__, epilog)


def parse_options(argv: Sequence[str] | None = None) -> InferOptions:
    """The options of a command line; a bad value exits 2 naming the option."""
    return parse_dataclass(build_parser(), InferOptions, argv)


def solver(opts: InferOptions) -> Any:
    """solve_population, or its Ray version (irl.distributed, imported only with --ray)."""
    if not opts.ray:
        return solve_population
    from functools import partial

    from irl import distributed

    return partial(distributed.solve_population, address=opts.ray, num_shards=opts.ray_shards)


def validate(opts: InferOptions, policy: ContextualPolicy, demos: Trajectories,
             bot: Any) -> tuple[list[int], list[str]]:
    """Every check that needs the inputs, run before anything is simulated or written: the
    learner unit against the env's units, the users asked for against those with episodes,
    the design of a response model to simulate against K, the co-players a simulated model
    would assume, the input files outside --out, and --out itself. Returns (the user ids to
    infer, notes to print); raises ValueError naming what was wrong."""
    env_config = demos.metadata["env_config"]
    units, teams = unit_layout(env_factory_from_config(env_config)(1))
    check_unit(opts.learner_unit, units)
    have = [int(u) for u in demos.user_ids()]
    listed = demos.metadata.get("user_ids")
    notes = []
    empty = sorted(set(listed) - set(have)) if isinstance(listed, list) else []
    if empty:
        notes.append(f"users {empty} are listed in {opts.demos}'s metadata but have no "
                     "episodes: they are skipped")
    missing = [u for u in opts.users if u not in have]
    if missing:
        raise ValueError(f"--users {missing}: no episodes of them in {opts.demos}; expected "
                         f"ids of users with episodes ({_span(have)})")
    amortised = opts.chosen_method() == "amortised"
    for name in (*opts.response, *opts.ensemble):
        if not Path(name).is_file():
            raise FileNotFoundError(f"{name}: no response model here (build one with python -m "
                                    "irl.response --policy P --out FILE)")
    if opts.match_model:
        try:
            check_match_log(demos)
        except ValueError as err:
            raise ValueError(f"--match-model: {opts.demos}: {err}") from None
        if opts.design_given():
            k = len(demos.subreward_names)
            check_design(opts.design_config(k), k, "--design")
    elif amortised and opts.coplayers == "library":
        coplayer_library(policy, demos.metadata["env_config"], opts.policy)  # files there?
    elif amortised and opts.simulates_response():
        k = len(demos.subreward_names)
        check_design(opts.design_config(k), k,
                     "--design (the response model simulated here)")
        check_coplayers(demos, world_of(teams, opts.learner_unit, bot), opts.ignore_coplayers,
                        where="the response model simulated here")
    check_output_folder(opts.out, overwrite=opts.overwrite, known=INFER_OUTPUTS)
    check_inputs_outside(opts.out, [opts.policy, opts.demos, *opts.response, *opts.ensemble])
    return list(opts.users) or have, notes


def _span(ids: Sequence[int]) -> str:
    return ", ".join(map(str, ids[:8])) + (f", ... ({len(ids)} users)" if len(ids) > 8 else "")


def main(argv: Sequence[str] | None = None) -> int:
    opts = parse_options(argv)
    torch.set_num_threads(opts.threads)
    try:
        policy, demos = load_inputs(opts.policy, opts.demos)
        is_arena = demos.metadata["env_config"].get("env", "VectorArena") == "VectorArena"
        bot = BOTS[opts.bot]() if is_arena else None
        ids, notes = validate(opts, policy, demos, bot)
        print_notes(notes)
        amortised = opts.chosen_method() == "amortised"
        run = (run_matches if opts.match_model and amortised
               else run_amortised if amortised else run_gradient)  # fmt: skip
        # The whole result set goes to a staging folder beside OUT, swapped in at the end.
        with ResultFolder(opts.out, overwrite=opts.overwrite, known=INFER_OUTPUTS,
                          tool="irl.infer") as results:
            done = run(opts, policy, demos, bot, ids, results.path, notes)
            report_from_results(results.path, title=f"Recovered weights: {opts.demos}", summary={
                "method": opts.chosen_method(), "episodes": int(np.isin(demos.users, ids).sum())})
            results.commit()
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{done}; results in {opts.out}, report {Path(opts.out) / REPORT}")
    return 0


def run_gradient(opts: InferOptions, policy: ContextualPolicy, demos: Trajectories, bot: Any,
                 ids: list[int], out: Path, notes: Sequence[str]) -> str:
    """``--method gradient``: the paper's population IRL, written to ``out``."""
    factory = env_factory_from_config(demos.metadata["env_config"])
    names, truth = user_names(demos), true_weights(demos)
    if opts.match_model:
        assumed: Any = "the population: every co-player at their current estimate"
        notes = [*notes, f"co-players: {assumed} (irl.match_gradient)"]
        result = solve_matches(demos, policy, factory, opts.irl_config(), seed=opts.seed,
                               progress=not opts.no_progress).select(ids)
    else:
        world = world_of(unit_layout(factory(1))[1], opts.learner_unit, bot)
        coplayers = check_coplayers(demos, world, opts.ignore_coplayers,
                                    where="the gradient-IRL simulations")
        print_notes(coplayers)
        notes, assumed = [*notes, *coplayers], world.to_dict()
        result = solver(opts)(demos, policy, factory, opts.irl_config(), seed=opts.seed,
                              user_ids=ids, bot=bot, learner_unit=opts.learner_unit,
                              shard_size=opts.shard_size, progress=not opts.no_progress)
    sub = result.subreward_names
    tw = np.stack([truth.get(int(u), np.full(len(sub), np.nan)) for u in result.user_ids])
    write_results(out, result.user_ids, result.weights, sub, tw if truth else None,
                  extra={"name": [names.get(int(u), str(u)) for u in result.user_ids],
                         "env_steps": result.env_steps.tolist()},
                  summary={"config": result.config, "seconds": result.seconds,
                           "policy": opts.policy, "demos": opts.demos,
                           "coplayers": {"assumed": assumed,
                                         "notes": list(notes)}})  # fmt: skip
    for j, u in enumerate(result.user_ids[:opts.plots]):
        plot_convergence(out / f"convergence_user_{int(u)}.png", result.w_history[:, j], sub,
                         truth.get(int(u)), window=opts.smooth,
                         title=f"user {int(u)} ({names.get(int(u), u)})")  # fmt: skip
    print_table(result, names, truth)
    return f"{len(ids)} users in {result.seconds:.1f} s"


def response_for(opts: InferOptions, policy: ContextualPolicy, demos: Trajectories,
                 bot: Any, out: Path) -> list[ResponseModel]:
    """The response models given, those shipped beside the policy, or fresh ones saved to
    ``out`` (the staging folder of OUT; each checked against the policy and the demos' env)."""
    if opts.simulates_response():
        # Minutes of simulation before the first result: say so, and how to skip it next time.
        k = len(demos.subreward_names)
        d = opts.design_config(k)
        n = design_size(k, d.grid)
        why = ("a design of your own given" if opts.design_given()
               else f"no response model given or shipped beside {opts.policy}")
        print(f"{why}: simulating one "
              f"({n:,} design points x {d.episodes} episodes = {n * d.episodes:,} episodes"
              f"{', then the greedy one' if opts.greedy_level else ''}; --design grid=G "
              f"episodes=E for a smaller one), saved as {Path(opts.out) / 'response_model.npz'} "
              "to pass as --response next time", flush=True)
    simulate = None
    if opts.ray:
        from irl.distributed import RaySimulator

        simulate = RaySimulator(simulate_points, opts.ray, opts.ray_shards)
    return response_models(policy, demos.metadata["env_config"], opts.response or None,
                           policy_path=opts.policy,
                           design=opts.design_config(len(demos.subreward_names)),
                           greedy_level=opts.greedy_level, bot=bot,
                           progress=not opts.no_progress, simulate=simulate, save_dir=out,
                           shipped=not opts.design_given())  # a design of one's own: simulate


def _world_dict(models: Sequence[ResponseModel]) -> dict | None:
    world = models_world(models)
    return None if world is None else world.to_dict()


def response_sources(opts: InferOptions) -> list[str]:
    """Where the response models come from, for the summary: the files given, those shipped
    beside the policy, or the ones simulated into OUT."""
    if opts.response:
        return list(opts.response)
    shipped = [] if opts.design_given() else response_files(opts.policy)
    if shipped:
        return [str(p) for p in shipped]
    out = Path(opts.out)
    return [str(out / f"response_model{s}.npz") for s in ("", "_greedy")[:1 + opts.greedy_level]]


def run_amortised(opts: InferOptions, policy: ContextualPolicy, demos: Trajectories,
                  bot: Any, ids: list[int], out: Path, notes: Sequence[str]) -> str:
    """``--method amortised``: posteriors of every user from the response model, written to
    ``out``."""
    t0 = time.perf_counter()
    names, truth = user_names(demos), true_weights(demos)
    # The ensemble first: a bad file fails before a response model is simulated.
    files = opts.ensemble_files(policy)
    ensemble = [load_response(f, env_config=demos.metadata["env_config"]) for f in files]
    library = use_library(opts.coplayers, demos, opts.policy,
                          bool(opts.response) or opts.design_given())
    if library:
        models = coplayer_library(policy, demos.metadata["env_config"], opts.policy)
        coplayers: tuple[str, ...] = ()
    else:
        models = response_for(opts, policy, demos, bot, out)
        coplayers = coplayer_notes(demos, models, opts.ignore_coplayers)
    why_not = None if not ensemble else (
        UNKNOWN_WORLD if library else OTHER_WORLD if overridden(coplayers) else None)
    config = opts.amortised_config()
    estimator = AmortisedEstimator(models, config, ensemble if opts.widen == "all"
                                   and not why_not else ())  # fmt: skip
    players, stats = estimator.demo_stats(demos, ids)
    prior = (estimator.fit_level_prior(stats) if opts.population_prior
             else kind_prior(estimator.levels) if library else None)  # fmt: skip
    if opts.ray:
        from irl.distributed import infer_posteriors

        post = infer_posteriors(estimator, stats, opts.ray, opts.ray_shards,
                                progress=not opts.no_progress, level_prior=prior)
    else:
        post = estimator.infer(stats, prior)
    post = read_ensemble(replace(post, players=players), policy, demos, models, config,
                         ensemble, opts.widen, why_not, not opts.returns_only)
    coplayers = (*coplayers, *post.notes)
    if library:
        coplayers = (library_note(post), *coplayers)
    print_notes(coplayers)
    sub = tuple(demos.subreward_names)
    point, extra = post.mean, {"name": [names.get(u, str(u)) for u in ids]}
    if opts.refine > 0:
        refined = solver(opts)(
            demos, policy, env_factory_from_config(demos.metadata["env_config"]),
            replace(opts.irl_config(), iterations=opts.refine), seed=opts.seed, user_ids=ids,
            bot=bot, learner_unit=opts.learner_unit, shard_size=opts.shard_size,
            progress=not opts.no_progress, init_weights={u: post.mean[j] for j, u in
                                                         enumerate(ids)})  # fmt: skip
        point = refined.weights
        extra |= {f"amortised_{n}": post.mean[:, k].tolist() for k, n in enumerate(sub)}
        extra["env_steps"] = refined.env_steps.tolist()
    seconds = time.perf_counter() - t0
    tw = np.stack([truth.get(u, np.full(len(sub), np.nan)) for u in ids])
    extra |= {k: v.tolist() for k, v in post.columns().items()
              if k != "user_id" and not k.startswith("w_hat_")}
    level_prior = None if post.level_prior is None else dict(
        zip(post.levels, post.level_prior.tolist(), strict=True))  # fmt: skip
    write_results(out, ids, point, sub, tw if truth else None, extra=extra,
                  summary={"method": "amortised", "level": post.level, "seconds": seconds,
                           "refine_iterations": opts.refine, "ensemble": [str(f) for f in files],
                           "widen": opts.widen if files else None,
                           "response": [str(f) for fs in library_files(opts.policy).values()
                                        for f in fs] if library else response_sources(opts),
                           "levels": list(post.levels), "policy": opts.policy,
                           "level_prior": level_prior,
                           "response_info": [m.info for m in models],
                           "coplayers": {"assumed": "library" if library
                                         else _world_dict(models),
                                         "notes": [*notes, *coplayers]},
                           "demos": opts.demos})  # fmt: skip
    plot_intervals(out / "intervals.png", point[:, 0], post.lower[:, 0], post.upper[:, 0],
                   tw[:, 0] if truth else None, name=f"w_{sub[0]}", level=post.level)
    print_intervals(ids, point, post, sub, names, truth)
    return f"{len(ids)} users in {seconds:.1f} s (amortised)"


if __name__ == "__main__":
    raise SystemExit(main())
