"""Scale-out on Ray: a local Ray against the plain local run, per-worker rates, and N machines.

    python benchmarks/bench_ray.py --workers 2

On the shipped v2 policy (irl/data/derk_policy_v2.pt) in the arena against heuristic bots,
measured side by side in one run, plain local first, then the same work as Ray tasks on a
local Ray of ``--workers`` CPUs (the same numbers both ways, checked):

1. the response model's simulation (``--points`` design points x ``--episodes`` episodes):
   env steps per second;
2. gradient IRL (``--users`` players, ``--iterations`` iterations, N_sim ``--n-sim``):
   players per second;
3. amortised per-player inference (``--players`` synthetic players of 64 episodes each,
   resampled from the shipped response model): players per second;
4. RLlib training (``--rllib-iterations`` iterations of ``--train-batch`` env steps, one
   env runner per worker): env steps per second, set-up excluded.

Overhead ratio = Ray wall time x workers / local wall time (1.0: Ray costs nothing; the
ideal speed-up is ``workers``). Per-worker rate = Ray throughput / workers. From those, on
paper: how long 1M players and a 100M-step training take on N machines of C cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from irl import distributed
from irl.amortised import AmortisedEstimator, Posterior
from irl.compat import env_factory_from_config
from irl.gradient import IRLConfig, solve_population
from irl.response import DesignConfig, build_response, load_response, simulate_points
from irl.shipped import SHIPPED_POLICY_V2, response_files
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def row(name: str, unit: str, work: float, local_s: float, ray_s: float, workers: int
        ) -> dict[str, Any]:
    r = {"name": name, "unit": unit, "local_rate": work / local_s, "ray_rate": work / ray_s,
         "overhead": ray_s * workers / local_s, "per_worker": work / ray_s / workers,
         "local_s": local_s, "ray_s": ray_s}  # fmt: skip
    fmt = ",.2f" if r["local_rate"] < 100 else ",.0f"
    print(f"{name:<28} local {r['local_rate']:>10{fmt}} {unit}/s ({local_s:5.1f} s)   "
          f"Ray x{workers} {r['ray_rate']:>10{fmt}} {unit}/s ({ray_s:5.1f} s)   "
          f"overhead {r['overhead']:.2f}   per worker {r['per_worker']:{fmt}} {unit}/s",
          flush=True)
    return r


def _warm() -> int:
    import irl.amortised  # noqa: F401
    import irl.gradient  # noqa: F401
    import selfplay.checkpoint  # noqa: F401

    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=2, help="CPUs of the local Ray (default 2)")
    p.add_argument("--points", type=int, default=8, help="response design points")
    p.add_argument("--episodes", type=int, default=64, help="episodes per design point")
    p.add_argument("--users", type=int, default=8, help="gradient-IRL players")
    p.add_argument("--iterations", type=int, default=4, help="gradient-IRL iterations")
    p.add_argument("--n-sim", type=int, default=8, help="gradient IRL: episodes per player "
                   "per iteration")
    p.add_argument("--players", type=int, default=200_000, help="amortised-IRL players")
    p.add_argument("--rllib-iterations", type=int, default=3, help="RLlib iterations")
    p.add_argument("--train-batch", type=int, default=1200, help="RLlib env steps/iteration")
    p.add_argument("--cores", type=int, default=16, help="cores per machine, on paper")
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = ContextualPolicy.load(SHIPPED_POLICY_V2)
    factory = env_factory_from_config(policy.metadata["env_config"])
    bot, w = HeuristicBot(), args.workers
    ray, ray_start = timed(lambda: distributed.init(None, num_cpus=w))
    print(f"ray {ray.__version__}: local Ray of {w} CPUs started in {ray_start:.1f} s")
    # Workers start cold (a Python process each, then torch and the arena imported on the
    # first task): a fixed cost per worker, paid once per cluster, measured apart.
    _, warm = timed(lambda: ray.get([ray.remote(_warm).remote() for _ in range(w)]))
    print(f"first task on each of {w} workers (process start, imports): {warm:.1f} s")
    rows = []

    # 1. response-model simulation
    design = DesignConfig(episodes=args.episodes, grid=args.points, seed=0, max_slots=512)
    local, t_local = timed(lambda: build_response(policy, factory, design, bot, progress=False))
    remote, t_ray = timed(lambda: build_response(
        policy, factory, design, bot, progress=False,
        simulate=distributed.RaySimulator(simulate_points, num_shards=w)))
    assert np.array_equal(local.returns, remote.returns), "Ray response model differs"
    rows.append(row("response simulation", "env-steps", local.info["env_steps"], t_local,
                    t_ray, w))

    # 2. gradient IRL, players drawn from the shipped response model's episodes
    model = load_response(response_files(SHIPPED_POLICY_V2)[0])
    rng = np.random.default_rng(0)
    experts = {u: model.returns[rng.integers(0, len(model.design)),
                                rng.integers(0, model.episodes, 64)]
               for u in range(args.users)}  # fmt: skip
    cfg = replace(IRLConfig.derk(), iterations=args.iterations, n_sim=args.n_sim,
                  n_w=args.n_sim, n_expert=32)
    g_local, t_local = timed(lambda: solve_population(experts, policy, factory, cfg, seed=0,
                                                      bot=bot, progress=False))
    g_ray, t_ray = timed(lambda: distributed.solve_population(
        experts, policy, factory, cfg, seed=0, bot=bot, progress=False, num_shards=w))
    assert np.array_equal(g_local.w_history, g_ray.w_history), "Ray gradient IRL differs"
    rows.append(row(f"gradient IRL ({args.iterations} it)", "players", args.users, t_local,
                    t_ray, w))

    # 3. amortised per-player inference
    est = AmortisedEstimator(model)
    g = rng.integers(0, len(model.design), args.players)
    e = rng.integers(0, model.episodes, (args.players, 64))
    stats = est.stats(model.returns[g[:, None], e])
    a_local, t_local = timed(lambda: est.infer(stats))
    a_ray, t_ray = timed(lambda: distributed.infer_posteriors(est, stats, num_shards=4 * w,
                                                              progress=False))
    assert all(np.array_equal(getattr(a_local, f), getattr(a_ray, f)) for f in Posterior.ARRAYS)
    rows.append(row("amortised inference", "players", args.players, t_local, t_ray, w))

    # 4. RLlib training: env steps per second once built (no local counterpart here)
    from selfplay.rllib_training import RLlibConfig, train_rllib

    with tempfile.TemporaryDirectory() as out:
        cfg_r = RLlibConfig(out=out, env_runners=w, iterations=args.rllib_iterations,
                            train_batch=args.train_batch, minibatch=args.train_batch,
                            epochs=2, eval_episodes=0, quiet=True,
                            subrewards=("damage_to_units", "hp_healed"))
        rep = train_rllib(cfg_r)
    sps = rep["env_steps_per_s"]
    print(f"{'RLlib PPO training':<28} {rep['env_steps']:,} env steps in "
          f"{rep['train_time_s']:.1f} s with {w} env runners: {sps:,.0f} env steps/s "
          f"({sps * 6:,.0f} agent steps/s), per runner {sps / w:,.0f} env steps/s")

    # On paper: N machines of C cores, one worker per core, at the measured per-worker rates.
    per = {r["name"]: r["per_worker"] for r in rows}
    amort, grad = per["amortised inference"], per[f"gradient IRL ({args.iterations} it)"]
    derk = IRLConfig.derk()  # a player's cost grows with iterations x N_sim (40 x 32)
    scale = args.iterations * args.n_sim / (derk.iterations * derk.n_sim)
    print(f"\nOn paper, {args.cores}-core machines, one Ray worker per core, at these "
          f"per-worker rates (no network or scheduling costs beyond those measured here):")
    for n in (1, 10, 100):
        cores = n * args.cores
        t_amort = 1e6 / (amort * cores)
        t_grad = 1e6 / (grad * scale * cores)
        t_train = 100e6 / (sps / w * cores)
        print(f"  N={n:>3}: 1M players amortised {t_amort:8.0f} s, gradient IRL (40 it, N_sim 32) "
              f"{t_grad / 3600:8.1f} h; 100M env steps of RLlib training {t_train / 3600:7.1f} h")
    ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
