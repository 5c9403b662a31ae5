"""The toolkit's main job on its built-in default: a population's reward weights, inferred.

    python -m irl.demo [--out runs/demo]

1. load the contextual policy shipped with the package (``irl/data/derk_policy_v2.pt``,
   trained by ``python -m selfplay.train`` on the Derk event pair (damage dealt to units, HP
   healed); ``--retrain`` trains a fresh one instead, ``--policy`` takes any other, e.g.
   the paper's pair ``irl/data/derk_policy.pt``);
2. simulate a population of players with known weights: the paper's two sub-populations
   (w_dmg ~ Beta(127.2, 31.8), attackers, and Beta(9.6, 17.8), healers), each player's
   episodes played by the contextual policy on unit home_0 against heuristic bots;
3. infer every player's w = (w_dmg, w_heal): with ``--method amortised`` (the default when
   the policy has response models: the shipped one ships them beside it) from the policy's
   response models (:mod:`irl.amortised`, no further simulation, a 90% interval per
   player); with ``--method gradient`` by the paper's population IRL (Table 2's Derk
   preset, all players solved side by side in one batched rollout);
4. print true and recovered weights, Pearson rho, MAE and the time per player; write the
   Figure 3 plots (and, for gradient IRL, convergence plots) and results CSV/JSON; and
   record one attacker-leaning and one healer-leaning player's episode next to an episode
   of the policy at the recovered weights, as rerun recordings to open with ``rerun FILE.rrd``;
   and one self-contained page of it all, ``report.html`` (:mod:`irl.report`), linking them.

The defaults finish in a few minutes on a 2-core laptop CPU: amortised IRL at the paper's
128 episodes per player; gradient IRL at 64 episodes and N_sim = 16 (``--full``: the paper's
128 and 32). A policy without response models gets one simulated first (``--grid`` x
``--design-episodes``, written to OUT/response.npz).

Everything goes to a staging folder beside OUT and is swapped in whole at the end
(:class:`arena.outputs.ResultFolder`): a rerun replaces the earlier results whole. The
default OUT, runs/demo, is the demo's own folder, replaced without asking; any other folder
that already holds results needs ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from arena import ArenaConfig, VectorArena
from arena.atomic import atomic_write_text
from arena.cli import dataclass_parser, option, parse_dataclass
from arena.outputs import ResultFolder, check_inputs_outside, check_output_folder
from irl.action_read import with_action_read
from irl.amortised import Posterior
from irl.compat import check_match, env_factory_from_config
from irl.gradient import IRLConfig
from irl.match_model import MatchConfig, infer_matches, summary
from irl.matches import deal, play_matches
from irl.metrics import interval_scores
from irl.players import infer_weights
from irl.policy_fit import with_action_test
from irl.population import DERK_POPULATION, sample_weights
from irl.recovery import run_amortised, run_experiment
from irl.report import REPORT, report_from_results, write_report
from irl.response import QUICK_DESIGN, DesignConfig, build_response
from irl.shipped import DEFAULT_POLICY, response_files
from replays import play_episode, write_recording
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config, train_policy


def load_or_train(args: DemoOptions, out: Path) -> tuple[ContextualPolicy, str]:
    if args.policy:
        return ContextualPolicy.load(args.policy), args.policy
    if args.retrain or not DEFAULT_POLICY.exists():
        why = "--retrain" if args.retrain else f"no shipped policy at {DEFAULT_POLICY}"
        print(f"training a contextual policy ({why}); this takes about 5-10 minutes on a "
              "2-core CPU", file=sys.stderr)
        path = train_policy(out, seed=args.seed)
        return ContextualPolicy.load(path), str(Path(args.out) / path.relative_to(out))
    return ContextualPolicy.load(DEFAULT_POLICY), str(DEFAULT_POLICY)


def record_pairs(policy: ContextualPolicy, pop, weights: np.ndarray, out: Path,
                 seed: int) -> list[Path]:
    """One rerun file per chosen player: their episode beside the inferred policy's."""
    bot, arena = HeuristicBot(), policy_arena_config(policy)
    paths = []
    true_d = pop.weights[:, 0]
    for tag, j in (("attacker", int(np.argmax(true_d))), ("healer", int(np.argmin(true_d)))):
        w_true, w_hat = pop.weights[j], weights[j]
        info = {"user": int(pop.user_ids[j]), "w_true": w_true.tolist(),
                "w_recovered": w_hat.tolist()}
        expert = play_episode({0: policy}, arena, seed=seed + j, weights=w_true, others=bot,
                              info={**info, "role": "player"})
        inferred = play_episode({0: policy}, arena, seed=seed + j, weights=w_hat, others=bot,
                                info={**info, "role": "policy at recovered w"})
        path = write_recording(out / f"replay_{tag}_user{pop.user_ids[j]}.rrd",
                               {"player": expert, "inferred": inferred},
                               name=f"{tag} user {pop.user_ids[j]}")
        if path is not None:
            paths.append(path)
    return paths


def print_table(pop, weights: np.ndarray, summary: dict, first: str = "dmg") -> None:
    """The players by true w of the first sub-reward (the paper's w_dmg), and the scores."""
    order = np.argsort(pop.weights[:, 0])
    label = f"true w_{first}"[:16]
    print(f"\n{'player':>6} {'group':>9} {label:>16} {'recovered':>9} {'error':>6}")
    for j in order:
        t, r = pop.weights[j, 0], weights[j, 0]
        print(f"{pop.user_ids[j]:>6} {pop.labels[j]:>9} {t:>16.3f} {r:>9.3f} {r - t:>+6.3f}")
    # The population's w_0 is the paper's w_dmg whatever the first sub-reward is called.
    print(f"\nPearson rho(w_{first}) = {summary['rho_w_dmg']:.3f}   (paper: 0.90)")
    print(f"MAE(w_{first})         = {summary['mae_w_dmg']:.3f}   (paper: 0.08)")
    if summary.get("method") == "amortised":
        print(f"90% intervals cover {summary['coverage_w_dmg']:.0%} of the true weights, "
              f"{summary['mean_width_w_dmg']:.2f} wide on average; IRL time per player "
              f"{summary['seconds_per_user'] * 1e3:.2f} ms (paper: ~11 min on a P100)")
        if summary.get("unlike_policy") is not None:
            print(f"players whose own actions the policy would not take (the action test): "
                  f"{summary['unlike_policy']} of {len(pop.user_ids)}")
        if summary.get("from_actions") is not None:
            print(f"players read from their own actions (irl.action_read; the rest from "
                  f"their returns): {summary['from_actions']} of {len(pop.user_ids)}; "
                  "--returns-only reads every player from their returns, as the paper does")
        return
    print(f"IRL time per player = {summary['seconds_per_user']:.1f} s on this CPU "
          f"({summary['env_steps_per_user']:,.0f} env steps each; paper: ~11 min on a P100)")


PROG = ("irl.demo", "crlirl-demo")


@dataclass(frozen=True)
class DemoOptions:
    """One run of the main job, ``python -m irl.demo``."""

    out: str = "runs/demo"
    """Output folder (replaced whole by each run; runs/demo, the default, without asking)."""
    overwrite: bool = False
    """Replace the results already in an --out other than the default runs/demo."""
    policy: str | None = None
    """Use this checkpoint, not the shipped one."""
    retrain: bool = False
    """Train a fresh contextual policy first (5-10 min on 2 cores)."""
    users_scale: float = 1.0
    """Scale both sub-populations (1.0: 20 + 25 players)."""
    method: str = field(default="auto", metadata=option(
        choices=("auto", "amortised", "gradient")))  # fmt: skip
    """Amortised IRL from response models, or the paper's gradient IRL (auto: amortised
    when the policy has response models beside it or --response is given, else gradient)."""
    response: tuple[str, ...] = field(default=(), metadata=option(nargs="+", metavar="FILE"))
    """Response model files of the policy (python -m irl.response)."""
    grid: int = QUICK_DESIGN.grid
    """Design points of a response model simulated here (irl.response.QUICK_DESIGN's)."""
    design_episodes: int = QUICK_DESIGN.episodes
    """Episodes per design point of that model (irl.response.QUICK_DESIGN's)."""
    episodes: int | None = None
    """Recorded episodes per player (default: 128, the paper's, for amortised IRL; 64 for
    gradient IRL)."""
    n_sim: int = 16
    """Episodes simulated per player per IRL iteration (the paper: 32)."""
    iterations: int | None = None
    """IRL iterations (default: Table 2's 40)."""
    full: bool = False
    """The paper's sizes: 128 episodes per player, N_sim = 32."""
    seed: int = 0
    """Seed of the population and the IRL."""
    no_replays: bool = False
    """Skip the rerun recordings."""
    no_progress: bool = False
    """Hide progress bars."""
    matches: bool = False
    """A match log instead: the paper's two clusters at 16 + 20 players (36 fill six matches;
    --users-scale scales them further) dealt into --episodes whole matches each (random
    lineups, every unit a player), inferred with the population as the other units
    (irl.match_model) beside the default model of heuristic bots."""
    returns_only: bool = False
    """Read every player's w from their returns alone, as the paper does. By default the
    players whose own actions the policy explains are read from their actions
    (irl.action_read), which needs no model of the co-players."""

    def __post_init__(self) -> None:
        if self.full:
            object.__setattr__(self, "episodes", 128)
            object.__setattr__(self, "n_sim", 32)
        if min(self.episodes or 1, self.n_sim, self.grid - 1, self.design_episodes - 1) < 1 \
                or self.users_scale <= 0:
            raise ValueError("--episodes and --n-sim must be >= 1, --grid and "
                             "--design-episodes >= 2 and --users-scale > 0")
        if self.iterations is not None and self.iterations < 1:
            raise ValueError(f"--iterations must be >= 1, got {self.iterations}")
        from irl.infer_options import check_design

        check_design(DesignConfig(episodes=self.design_episodes, grid=self.grid), 2, "--grid")

    def replaces_out(self) -> bool:
        """Whether results already in --out may be replaced: --overwrite, or the default
        folder, the demo's own (so the main job reruns as it is)."""
        return self.overwrite or self.out == DemoOptions.__dataclass_fields__["out"].default


def build_parser() -> argparse.ArgumentParser:
    return dataclass_parser(DemoOptions, PROG, __doc__)


def infer_amortised(args: DemoOptions, policy: ContextualPolicy, policy_path: str,
                    arena: ArenaConfig, subpops: list, responses: list, out: Path
                    ) -> tuple[dict, object, Posterior]:
    """The population's posteriors from response models (simulated here if none exist)."""
    if not responses:
        path = out / "response.npz"
        print(f"simulating a response model ({args.grid} x {args.design_episodes} "
              f"episodes) into {Path(args.out) / path.name}", file=sys.stderr)
        factory = env_factory_from_config({"env": "VectorArena", **arena.to_dict()})
        build_response(policy, factory,  # a plain object, so both cores can simulate
                       DesignConfig(episodes=args.design_episodes, grid=args.grid),
                       bot=HeuristicBot(), progress=not args.no_progress).save(path)
        responses = [path]
    print(f"policy: {policy_path}\nplayers: {_players(subpops)}; {args.episodes} episodes "
          f"each; IRL: amortised, response models {[str(r) for r in responses]}")
    summary, pop, post = run_amortised(policy, out, arena, subpops, args.episodes,
                                       [Path(r) for r in responses], seed=args.seed,
                                       policy_path=policy_path,
                                       from_actions=not args.returns_only)
    return summary, pop, post


def infer_gradient(args: DemoOptions, policy: ContextualPolicy, policy_path: str,
                   arena: ArenaConfig, subpops: list, out: Path
                   ) -> tuple[dict, object, np.ndarray]:
    """The population's weights by the paper's gradient IRL at the main job's settings."""
    config = replace(IRLConfig.derk(), n_sim=args.n_sim, n_w=min(32, args.n_sim))
    if args.iterations is not None:
        config = replace(config, iterations=args.iterations)
    print(f"policy: {policy_path}\nplayers: {_players(subpops)}; {args.episodes} episodes "
          f"each; IRL: gradient, {config.iterations} iterations x {config.n_sim} simulated "
          "episodes per player")
    summary, pop, result = run_experiment(
        policy, out, arena, subpops, episodes=args.episodes, config=config,
        seed=args.seed, progress=not args.no_progress, policy_path=policy_path)
    return summary, pop, result.weights


def _players(subpops: list) -> str:
    return ", ".join(f"{sp.size} {sp.name}" for sp in subpops)


OUTPUTS = ("recovered_weights.csv", "recovered_weights.json", "summary.json", "demo.json",
           "population_histograms.png", "cross_plot.png", "convergence_user_*.png",
           "replay_*.rrd", ".replay_*.part", "response.npz", "demos.npz", "policy_training",
           REPORT)
"""What the demo writes into --out (the names that mark an older run's folder)."""


def main(argv: list[str] | None = None) -> int:
    args = parse_dataclass(build_parser(), DemoOptions, argv)
    torch.set_num_threads(1)
    start = time.perf_counter()
    try:
        check_output_folder(args.out, overwrite=args.replaces_out(), known=OUTPUTS)
        check_inputs_outside(args.out, [args.policy, *args.response])
        with ResultFolder(args.out, overwrite=args.replaces_out(), known=OUTPUTS,
                          tool="irl.demo") as results:
            run(args, results.path, start)
            results.relocate("summary.json", "recovered_weights.json", "demo.json", REPORT)
            results.commit()
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def run(args: DemoOptions, out: Path, start: float) -> None:
    """The main job, writing into ``out`` (the staging folder of --out)."""
    policy, policy_path = load_or_train(args, out)
    arena = policy_arena_config(policy)
    check_match(policy, lambda n: VectorArena(n, arena))
    if len(arena.subrewards) != 2:
        raise ValueError(f"the Derk population weighs two sub-rewards; the policy has "
                         f"{arena.subrewards}")
    if args.matches:
        return run_matches(args, policy, arena, out)
    subpops = [sp.scaled(args.users_scale) for sp in DERK_POPULATION]
    responses = args.response or response_files(policy_path)
    amortised = args.method == "amortised" or (args.method == "auto" and bool(responses))
    if args.episodes is None:
        args = replace(args, episodes=128 if amortised else 64)
    columns = None  # the report's level probabilities and flags, beside the results' columns
    if amortised:
        summary, pop, post = infer_amortised(args, policy, policy_path, arena, subpops,
                                             list(responses), out)
        weights, columns = post.mean, post.columns()
    else:
        summary, pop, weights = infer_gradient(args, policy, policy_path, arena, subpops, out)
    print_table(pop, weights, summary, arena.subrewards[0])
    replays = [] if args.no_replays else record_pairs(policy, pop, weights, out, args.seed)
    report_from_results(out, replays=replays, title="irl.demo: the Derk population's weights",
                        summary={"method": summary.get("method", "gradient")}, columns=columns)
    total = time.perf_counter() - start
    print(f"\nwrote to {args.out}/: {REPORT}, recovered_weights.csv, recovered_weights.json, "
          "summary.json, population_histograms.png, cross_plot.png"
          + ("" if summary.get("method") == "amortised" else ", convergence_user_*.png"))
    for path in replays:
        shown = Path(args.out) / path.name
        print(f"replay: {shown}   view with: rerun {shown}")
    print(f"total time: {total / 60:.1f} min")
    atomic_write_text(out / "demo.json", json.dumps({"total_seconds": total, **{
        k: summary[k] for k in ("rho_w_dmg", "mae_w_dmg", "seconds_per_user", "users")},
        "method": summary.get("method", "gradient"), "policy": policy_path}))


def run_matches(args: DemoOptions, policy: ContextualPolicy, arena: ArenaConfig,
                out: Path) -> None:
    """``--matches``: the population in whole matches, the match model beside the default."""
    def factory(n: int) -> VectorArena:
        return VectorArena(n, arena)

    subpops = [sp.scaled(0.8 * args.users_scale) for sp in DERK_POPULATION]
    w, _ = sample_weights(subpops, 2, args.seed)
    if len(w) % 6:
        raise ValueError(f"--users-scale {args.users_scale} gives {len(w)} players; matches "
                         "need a multiple of 6")
    ids = np.arange(len(w))
    rounds = args.episodes or 64
    print(f"players: {_players(subpops)}, each in {rounds} matches (random lineups, every "
          "unit a player)")
    demos = play_matches(policy, factory, deal(ids, rounds, "random", args.seed),
                         {int(u): w[u] for u in ids}, seed=args.seed)  # fmt: skip
    default = infer_weights(demos, policy, ignore_coplayers=True, progress=False,
                            from_actions=False)
    result = infer_matches(demos, policy, factory, MatchConfig(seed=args.seed),
                           progress=not args.no_progress)  # fmt: skip
    post = with_action_test(policy, demos, result.posterior)
    readings = [("default model (heuristic bots)", default),
                ("the population as co-players", post)]
    if not args.returns_only:
        post = with_action_read(post, policy, demos)
        readings.append(("and from actions where they fit", post))
    for name, post in readings:
        sc = interval_scores(w[post.players, 0], post.mean[:, 0], post.lower[:, 0],
                             post.upper[:, 0])
        print(f"{name:>32}: rho {sc['rho']:.3f}, MAE {sc['mae']:.3f}, 90% intervals cover "
              f"{sc['coverage']:.0%}, {sc['width']:.2f} wide")
    print(f"match model: {result.seconds:.0f} s, {result.posterior.notes[-1]}")
    if not args.returns_only:
        print(post.notes[-1])
    post.to_csv(out / "recovered_weights.csv")
    write_report(out / REPORT, ids=post.players, weights=post.mean, lower=post.lower,
                 upper=post.upper, subreward_names=post.names(), truth=w[post.players],
                 columns=post.columns(), level=post.level, title="irl.demo --matches",
                 summary={"method": "match model", "matches per player": rounds})
    atomic_write_text(out / "summary.json", json.dumps(
        {"matches": rounds, "players": len(w), "seed": args.seed, **summary(result)}))


if __name__ == "__main__":
    raise SystemExit(main())
