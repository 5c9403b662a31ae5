"""Section 4.1 end to end: the m-D navigation experiment (Figures 2 middle/right, 6, 7).

    python -m irl.experiments.navigation --out runs/nav --quick   # whole pipeline, minutes
    python -m irl.experiments.navigation --out runs/nav           # K = 2..8, 20 users

1. pretrain one contextual policy per K with PPO (Table 1's nav5d preset, one-hot contexts;
   cached in OUT/policies/ so reruns skip it);
2. per K: 20 users with w ~ Dir(1), 128 expert episodes each played with that policy;
3. recover every user's w with cRL+IRL (Table 2's nav5d preset, solve_population), report the
   symmetric KL against the truth and the 1/K baseline (Figure 2 middle) and the regret of
   the policy played at the recovered weights (Figure 7, Appendix D);
4. for K = 3: AIRL (Table 3) and AIRL warmstart on a subset of the users, sKL quantiles
   against environment interactions per user (Figure 2 right), the env steps each method
   needs to reach the same accuracy, and the break-even population size.

Interactions are env steps: one agent step in one navigation task. cRL+IRL counts only its
IRL simulation steps (I * N_sim * 150 per user); pretraining is reported apart. AIRL counts
its generator's env steps (N_sim * 150 per iteration). The recovered w of cRL+IRL is the
trailing mean over ``--smooth`` iterations (the paper smooths over 50), and AIRL's the same
trailing mean of its iterates, so both are judged alike. Pretraining runs ``pretrain_envs``
tasks in parallel (64 by default; Table 1 uses one), which changes how its env steps compare.
The K's run side by side in one process per usable CPU (``--workers``), K = ``airl_k`` with
AIRL after it.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from arena.atomic import atomic_write_bytes
from arena.cli import add_dataclass_arguments, from_namespace, option, prog_name
from arena.navigation import NavConfig, VectorNavigation
from arena.outputs import check_output_dir
from irl.experiments import nav_plots
from irl.experiments.nav_airl import compare, run_airl
from irl.experiments.nav_amortised import amortised_k
from irl.gradient import IRLConfig, solve_population, user_seed
from irl.metrics import normalised_regret, regret, skl, skl_baseline
from irl.plots import plot_convergence, smooth, to_json
from irl.population import SubPopulation, record_population, sample_weights
from irl.processes import map_in_processes, usable_cpus
from irl.rollouts import simulate_returns
from irl.seeds import SeedTag
from selfplay.checkpoint import load_policy, save_policy
from selfplay.context import ContextSampler
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig, PPOTrainer


@dataclass(frozen=True)
class NavExperiment:
    """Budgets of one run; the defaults are the full experiment, :meth:`quick` the small one."""

    ks: tuple[int, ...] = field(default=(2, 3, 4, 5, 6, 7, 8), metadata=option(nargs="+"))
    """Numbers of goals K, one experiment each (Figure 2, middle)."""
    dims: int = 5
    """m, the dimension of the navigation task."""
    users: int = 20
    """Users per K (the paper: 20)."""
    episodes: int = 128
    """Expert episodes per user (the paper: 128)."""
    pretrain_steps: int = 600_000
    """PPO env steps of the contextual policy per K (Table 1: 2M; Appendix B.4.2: about 500K
    suffice)."""
    pretrain_envs: int = 64
    """Parallel tasks of the PPO rollouts (Table 1: 1)."""
    irl_iterations: int = 1200
    """IRL iterations I (Table 2)."""
    irl_lr: float = 0.01
    """IRL Adam learning rate alpha_IRL (Table 2)."""
    smooth: int = 50
    """Trailing window (iterations) of cRL+IRL's recovered w (as the paper's 50-step
    smoothing)."""
    regret_points: int = 9
    """IRL iterations at which Figure 7's regret is evaluated."""
    regret_episodes: int = 32
    """Episodes per user for each regret evaluation (the paper: 100)."""
    airl_k: int = 3
    """K of the AIRL comparison."""
    airl_users: int = 3
    """Users (the first ones) AIRL is run on, minutes each; 0 skips AIRL. AIRL warmstart runs
    on all but the first."""
    airl_iterations: int = 2000
    """AIRL iterations per user (Table 3: 10000)."""
    warm_iterations: int = 1000
    """AIRL warmstart iterations per user."""
    warmstart_iteration: int = 2000
    """Iteration of the first AIRL run whose checkpoint warm-starts the others (Section 4.1.2:
    2000)."""
    response_episodes: int = 128
    """Amortised IRL beside gradient IRL: episodes per design point of each K's response model
    (0 skips it)."""
    seed: int = 0
    """Root seed."""


    @classmethod
    def quick(cls, **overrides: Any) -> NavExperiment:
        base = cls(ks=(2, 3, 4), users=4, episodes=32, pretrain_steps=100_000,
                   irl_iterations=300, irl_lr=0.05, smooth=20, regret_points=4,
                   regret_episodes=8, airl_users=2, airl_iterations=60, warm_iterations=40,
                   warmstart_iteration=30, response_episodes=16)  # fmt: skip
        return replace(base, **overrides)


def nav_config(k: int, dims: int) -> NavConfig:
    return NavConfig(dims=dims, num_goals=k)


def pretrain(k: int, exp: NavExperiment, cache: Path, progress: bool = True
             ) -> tuple[ContextualActorCritic, dict[str, Any]]:
    """The contextual policy of K goals: loaded from ``cache`` if it was trained there with
    the same task and step budget, else trained with PPO (nav5d preset) and saved."""
    cfg = nav_config(k, exp.dims)
    path = cache / f"nav{exp.dims}d_K{k}_{exp.pretrain_steps}.pt"
    env = VectorNavigation(exp.pretrain_envs, cfg, seed=exp.seed)
    want = {"subreward_names": list(env.subreward_names), "nav_config": asdict(cfg),
            "total_steps_requested": exp.pretrain_steps}  # fmt: skip
    if path.exists():
        try:
            return load_policy(path, expect=want)
        except ValueError as exc:
            print(f"retraining K = {k}: {exc}")
    pol = ContextualActorCritic(env.observation_size, k, env.action_nvec, seed=exp.seed)
    trainer = PPOTrainer(env, pol, PPOConfig.nav5d(total_steps=exp.pretrain_steps),
                         ContextSampler(k, seed=exp.seed), seed=exp.seed)  # fmt: skip
    steps, rets = [], []
    bar = tqdm(total=exp.pretrain_steps, desc=f"pretrain K={k}", disable=not progress,
               leave=False, unit="step")  # fmt: skip
    start = time.perf_counter()

    def log(stats: dict[str, Any]) -> None:
        steps.append(int(stats["global_step"]))
        rets.append(float(stats["episode_return_mean"]))
        bar.update(trainer.steps_per_update)
        bar.set_postfix(ret=f"{rets[-1]:.2f}")

    trainer.train(callback=log)
    bar.close()
    meta = {**want, "observation_names": list(env.observation_names), "preset": "nav5d",
            "total_steps": trainer.global_step, "seconds": time.perf_counter() - start,
            "curve_steps": steps, "curve_returns": rets}  # fmt: skip
    save_policy(path, pol, meta)
    return pol.eval(), {**meta, "architecture": pol.architecture()}


def skl_curve(w_hist: np.ndarray, true_w: np.ndarray, window: int) -> np.ndarray:
    """(I + 1, U) sKL of the trailing-``window`` mean of w_history against the truth."""
    return skl(true_w[None], smooth(w_hist, window))


def regret_table(policy: ContextualActorCritic, cfg: NavConfig, w_gen: np.ndarray,
                 w_hats: Sequence[np.ndarray], episodes: int, seed: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Raw (P, U) regret E_{pi(w_hat)}[w_gen . R] at each of P recovered-weight sets and the
    (U,) reference E_{pi(w_gen)}[w_gen . R]; the same episode seeds everywhere (common
    random numbers keep the ratio's noise small)."""
    u = len(w_gen)
    seqs = [user_seed(seed, j, SeedTag.REGRET_EPISODE, e)
            for j in range(u) for e in range(episodes)]
    env = VectorNavigation(u * episodes, cfg)

    def returns(w: np.ndarray) -> np.ndarray:
        r = simulate_returns(env, policy, np.repeat(w, episodes, axis=0), seed=seqs)
        return r.returns[:, 0].reshape(u, episodes, -1)

    ref = returns(w_gen)
    r_gen = np.array([regret(ref[j], w_gen[j]) for j in range(u)])
    raw = np.array([[regret(r[j], w_gen[j]) for j in range(u)] for r in map(returns, w_hats)])
    return raw, r_gen


def run_k(k: int, exp: NavExperiment, out: Path, progress: bool) -> dict[str, Any]:
    """Pretrain (or load), record the population, solve it, compute sKL and regrets."""
    cfg = nav_config(k, exp.dims)
    t0 = time.perf_counter()
    policy, meta = pretrain(k, exp, out / "policies", progress)
    t_pre = time.perf_counter() - t0

    def factory(n: int) -> VectorNavigation:
        return VectorNavigation(n, cfg)

    w_true, _ = sample_weights([SubPopulation("dir1", exp.users, "dirichlet", (1.0,) * k)], k,
                               seed=exp.seed + k)  # fmt: skip
    pop = record_population(policy, factory, w_true, exp.episodes, seed=exp.seed,
                            lean=k != exp.airl_k)  # fmt: skip
    irl_cfg = IRLConfig.nav5d(iterations=exp.irl_iterations, lr=exp.irl_lr)
    res = solve_population(pop.expert_returns(), policy, factory, irl_cfg, seed=exp.seed,
                           progress=progress)  # fmt: skip
    curve = skl_curve(res.w_history, w_true, exp.smooth)
    points = np.unique(np.linspace(0, exp.irl_iterations, exp.regret_points).astype(int))
    w_s = smooth(res.w_history, exp.smooth)
    raw, r_gen = regret_table(policy, cfg, w_true, [w_s[p] for p in points],
                              exp.regret_episodes, exp.seed)  # fmt: skip
    norm = np.array([[normalised_regret(r, g) for r, g in zip(row, r_gen, strict=True)]
                     for row in raw])  # fmt: skip
    amortised = None if not exp.response_episodes else amortised_k(
        policy, factory, pop.returns, w_true, tuple(factory(1).subreward_names),
        exp.response_episodes, exp.seed, progress,
        cache=out / "policies" / f"nav{exp.dims}d_K{k}.response{exp.response_episodes}.npz")
    plot_convergence(out / f"convergence_K{k}_user0.png", res.w_history[:, 0],
                     [f"w_{i}" for i in range(k)], w_true[0], window=exp.smooth,
                     title=f"K = {k}, user 0")  # fmt: skip
    return {"k": k, "w_true": w_true, "w_hat": w_s[-1], "skl": curve[-1], "curve": curve,
            "irl": res, "population": pop, "policy": policy, "pretrain_meta": meta,
            "pretrain_seconds": t_pre, "irl_seconds": res.seconds,
            "regret_points": points, "regret_raw": raw, "regret_gen": r_gen,
            "regret_norm": norm, "amortised": amortised,
            "seconds": time.perf_counter() - t0}  # fmt: skip


def run_k_and_airl(exp: NavExperiment, out: Path, progress: bool, threads: int, k: int
                   ) -> tuple[dict[str, Any], dict[str, Any] | None, dict[str, Any] | None]:
    """:func:`run_k`, then for K = ``airl_k`` AIRL and its comparison with cRL+IRL, on
    ``threads`` torch threads in whichever process runs it."""
    torch.set_num_threads(max(1, threads))
    result = run_k(k, exp, out, progress)
    if k != exp.airl_k or exp.airl_users <= 0:
        return result, None, None
    airl = run_airl(result, exp, nav_config(k, exp.dims), out, progress)
    return result, airl, compare(result, airl, int(result["pretrain_meta"]["total_steps"]))


def write_outputs(out: Path, exp: NavExperiment, results: dict[int, dict[str, Any]],
                  airl: dict[str, Any] | None, cmp: dict[str, Any] | None,
                  wall: float) -> dict[str, Any]:
    """Every CSV, PNG and summary.json; returns the summary."""
    ks = sorted(results)
    base = {k: skl_baseline(1.0, k, samples=20_000, seed=exp.seed) for k in ks}
    per_user, table, reg_rows, pre_rows = [], [], [], []
    for k in ks:
        r = results[k]
        for j in range(exp.users):
            per_user.append({"K": k, "user": j, "skl": r["skl"][j],
                             "w_true": " ".join(f"{x:.4f}" for x in r["w_true"][j]),
                             "w_hat": " ".join(f"{x:.4f}" for x in r["w_hat"][j])})  # fmt: skip
        q = np.quantile(r["skl"], [0.25, 0.5, 0.75])
        table.append({"K": k, "median_skl": q[1], "q25": q[0], "q75": q[2],
                      "mean_skl": float(r["skl"].mean()), "baseline_1_over_K": base[k],
                      "median_below_baseline": bool(q[1] < base[k]),
                      "normalised_regret_mean": float(r["regret_norm"][-1].mean()),
                      "normalised_regret_median": float(np.median(r["regret_norm"][-1])),
                      "raw_regret_mean": float(r["regret_raw"][-1].mean()),
                      "reference_return_mean": float(r["regret_gen"].mean()),
                      "irl_env_steps_per_user": int(r["irl"].env_steps[0]),
                      "irl_seconds": r["irl_seconds"],
                      "pretrain_steps": int(r["pretrain_meta"]["total_steps"]),
                      "pretrain_seconds": float(r["pretrain_meta"]["seconds"])})  # fmt: skip
        if r["amortised"] is not None:
            a = r["amortised"]
            qa = np.quantile(a["skl"], [0.25, 0.5, 0.75])
            table[-1].update(amortised_median_skl=qa[1], amortised_q25=qa[0],
                             amortised_q75=qa[2], amortised_coverage=a["coverage"],
                             amortised_width=a["width"],
                             amortised_model_seconds=a["model_seconds"],
                             amortised_model_env_steps=a["model_env_steps"],
                             amortised_infer_seconds=a["infer_seconds"])  # fmt: skip
        for p, it in enumerate(r["regret_points"]):
            reg_rows.append({"K": k, "iteration": int(it), "raw_mean": r["regret_raw"][p].mean(),
                             "normalised_mean": r["regret_norm"][p].mean(),
                             "normalised_median": float(np.median(r["regret_norm"][p]))})
        m = r["pretrain_meta"]
        pre_rows += [{"K": k, "env_steps": s, "episode_return_mean": v}
                     for s, v in zip(m["curve_steps"], m["curve_returns"], strict=True)]
    nav_plots.write_csv(out / "skl_per_user.csv", per_user)
    nav_plots.write_csv(out / "skl_summary.csv", table)
    nav_plots.write_csv(out / "regret.csv", reg_rows)
    nav_plots.write_csv(out / "pretraining.csv", pre_rows)
    nav_plots.plot_skl_vs_k(out / "fig2_middle_skl_vs_K.png", {k: results[k]["skl"] for k in ks},
                            base)
    pts = results[ks[0]]["regret_points"]
    nav_plots.plot_regret(out / "fig7_regret.png", pts,
                          {k: results[k]["regret_raw"].mean(1) for k in ks},
                          {k: results[k]["regret_norm"].mean(1) for k in ks})  # fmt: skip
    nav_plots.plot_pretraining(out / "fig6_pretraining.png", {
        k: (results[k]["pretrain_meta"]["curve_steps"],
            results[k]["pretrain_meta"]["curve_returns"]) for k in ks})  # fmt: skip
    summary: dict[str, Any] = {"config": asdict(exp), "wall_seconds": wall,
                               "skl_table": table, "regret": reg_rows,
                               "interaction_unit": "env steps (one agent step in one task); "
                               "cRL+IRL: IRL simulation steps only; AIRL: generator steps"}
    if cmp is not None and airl is not None:
        rows = [{"method": name, "env_steps": s, "q25": a, "q50": b, "q75": c}
                for name, cv in cmp["curves"].items()
                for s, a, b, c in zip(cv["steps"], cv["q25"], cv["q50"], cv["q75"],
                                      strict=True)]  # fmt: skip
        nav_plots.write_csv(out / "skl_vs_interactions.csv", rows)
        pre = int(results[exp.airl_k]["pretrain_meta"]["total_steps"])
        a = cmp.get("airl", {})
        note = (f"pretraining of the contextual policy: {pre:,} env steps over "
                f"{exp.pretrain_envs} parallel tasks (Table 1: 1); break-even "
                f"population: {a.get('break_even_users', float('nan')):.3g} users; AIRL on "
                f"users {airl['users']}, warmstart on {airl['warm_users']}")
        nav_plots.plot_skl_vs_interactions(out / "fig2_right_skl_vs_interactions.png",
                                           cmp["curves"], note)  # fmt: skip
        summary["airl_comparison"] = {k: v for k, v in cmp.items() if k != "curves"}
        summary["airl_comparison"].update(
            pretrain_steps=pre, note=note, seconds=airl["seconds"],
            seconds_per_iteration=airl["seconds_per_iteration"],
            final_w={str(u): w for u, w in airl["final_w"].items()},
            disc_accuracy_last=airl["disc_accuracy_last"],
            warmstart_source=airl["warmstart_source"])  # fmt: skip
    atomic_write_bytes(out / "summary.json", to_json(summary).encode())
    return summary


PROG = ("irl.experiments.navigation", "crlirl-navigation")


@dataclass(frozen=True)
class RunOptions:
    """How ``python -m irl.experiments.navigation`` runs, beside the budgets."""

    out: str
    """Output directory (created; pretrained policies are cached in OUT/policies and reused
    by reruns)."""
    quick: bool = False
    """Small budgets for every step (K in 2..4, 4 users, 100K pretraining steps, 300 IRL
    iterations, AIRL on 2 users for 60 iterations): the whole pipeline in a few minutes.
    The budgets' defaults below become NavExperiment.quick()'s (see --quick --help)."""
    threads: int = 1
    """Torch CPU threads of each process."""
    workers: int = 0
    """Processes running the K's side by side (0: one per usable CPU over ``threads``).
    Every K is seeded by itself, so the numbers are the same with any count, but for the
    last digits of numpy's matrix products (a helper runs numpy's BLAS on one thread)."""
    no_progress: bool = False
    """Hide progress bars."""

    def __post_init__(self) -> None:
        if self.threads < 1 or self.workers < 0:
            raise ValueError(f"--threads must be >= 1 and --workers >= 0, got {self.threads} "
                             f"and {self.workers}")  # fmt: skip


def build_parser(quick: bool = False) -> argparse.ArgumentParser:
    """The options: :class:`RunOptions`, and every :class:`NavExperiment` budget with the
    full experiment's defaults (``quick``: :meth:`NavExperiment.quick`'s)."""
    p = argparse.ArgumentParser(prog=prog_name(*PROG), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_arguments(p, RunOptions)
    budgets = p.add_argument_group("budgets (NavExperiment" + (".quick()" if quick else "") + ")")
    add_dataclass_arguments(budgets, NavExperiment,
                            defaults=NavExperiment.quick() if quick else NavExperiment())
    return p


def parse_args(argv: Sequence[str] | None) -> tuple[RunOptions, NavExperiment]:
    first = argparse.ArgumentParser(add_help=False)
    first.add_argument("--quick", action="store_true")
    quick = first.parse_known_args(argv)[0].quick
    p = build_parser(quick)
    args = p.parse_args(argv)
    try:
        check_output_dir(args.out)
        return from_namespace(RunOptions, args), from_namespace(NavExperiment, args)
    except (TypeError, ValueError) as exc:
        p.error(str(exc))


def main(argv: Sequence[str] | None = None) -> int:
    args, exp = parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    out, progress, start = Path(args.out), not args.no_progress, time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    results: dict[int, dict[str, Any]] = {}
    airl = cmp = None
    # AIRL needs its K's population: that K goes first, with AIRL after it in one call.
    ks = sorted(exp.ks, key=lambda k: k != exp.airl_k)
    bar = tqdm(total=len(ks), desc="K", disable=not progress)

    def done(i: int, result: tuple) -> None:
        nonlocal airl, cmp
        k = ks[i]
        results[k], k_airl, k_cmp = result
        if k_airl is not None:
            airl, cmp = k_airl, k_cmp
        bar.update(1)
        print(f"K = {k}: median sKL {np.median(results[k]['skl']):.4f}, "
              f"normalised regret {results[k]['regret_norm'][-1].mean():.3f}, "
              f"{results[k]['seconds']:.0f} s", flush=True)

    workers = min(args.workers or max(1, usable_cpus() // max(1, args.threads)), len(ks))
    if workers == 1:
        for i, k in enumerate(ks):
            done(i, run_k_and_airl(exp, out, progress, args.threads, k))
    else:  # bars of the other processes would interleave: only the K bar shows
        map_in_processes(run_k_and_airl, (exp, out, False, args.threads), [(k,) for k in ks],
                         workers, done)  # fmt: skip
    bar.close()
    summary = write_outputs(out, exp, results, airl, cmp, time.perf_counter() - start)
    print(f"{'K':>3} {'median sKL':>11} {'1/K base':>9} {'norm. regret':>13} "
          f"{'amortised sKL':>14} {'90% cov.':>9}")
    for row in summary["skl_table"]:
        print(f"{row['K']:>3} {row['median_skl']:>11.4f} {row['baseline_1_over_K']:>9.4f} "
              f"{row['normalised_regret_mean']:>13.3f} "
              f"{row.get('amortised_median_skl', float('nan')):>14.4f} "
              f"{row.get('amortised_coverage', float('nan')):>9.2f}")
    for key, v in (summary.get("airl_comparison") or {}).items():
        if key in ("airl", "warm"):
            print(f"{key}: target median sKL {v['target_median_skl']:.4f}: cRL+IRL "
                  f"{v['crl_irl_steps']:.4g} steps/user, AIRL {v['airl_steps']:.4g} "
                  f"(x{v['ratio']:.3g}); break-even {v['break_even_users']:.3g} users")
    print(f"wall time {summary['wall_seconds']:.0f} s; results in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
