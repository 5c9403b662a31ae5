"""MO-Gymnasium copies stepped one by one against the array-stepping twin, side by side.

    python benchmarks/bench_mo_vector.py --policy runs/mo_mc/policy.pt

For the env of a trained policy (a checkpoint of ``selfplay.train --env mo-gymnasium:ID``
whose env :mod:`arena.mo_array_envs` steps as arrays), times, alternately with
``vectorization="sync"`` (each copy its own env object, as before) and ``"array"``:

- the bare step of ``--envs`` copies under seeded random actions (microseconds per row-step);
- a response model of the policy (``--grid`` x ``--response-episodes``, both cores, as
  ``irl.experiments.mo_gymnasium`` builds it);
- gradient IRL (Algorithm 2, Table 2's Derk settings at ``--iterations``) for ``--users``
  players of one simulated population (w ~ Dirichlet(1), played by the policy).

Every figure is the best of ``--repeats``; the ratio is sync / array. The returns of the
response models and the recovered weights must be equal both ways (printed): the stepping
changed, the episodes did not.

``--queue`` also times the response model's design in one process on the arrays, as fixed
batches of ``max_slots`` episodes (every batch plays until its longest episode ends: how
MO-Gymnasium envs were simulated before ``MOGymnasiumBatch.reset_slots``) against the episode
queue (:mod:`irl.episode_queue`: a slot starts its next episode the step its last ends).

``--async-envs ID ...`` also times MO-Gymnasium's own vector envs on those ids, the
per-copy loop (``MOSyncVectorEnv``) against a process per copy (``MOAsyncVectorEnv``), for
``--async-copies`` copies: does Gymnasium's async route pay off on this machine?
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np
import torch

from arena.mo_gymnasium_env import MOGymnasiumBatch
from irl.compat import policy_env_config
from irl.gradient import IRLConfig, solve_population
from irl.population import SubPopulation, simulate_population
from irl.response import DesignConfig
from irl.response.simulate import build_response
from selfplay.checkpoint import ContextualPolicy

MODES = ("sync", "array")


def step_us(factory, n: int, steps: int) -> float:
    env = factory(n)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    if env.action_box is None:
        acts = rng.integers(0, env.action_nvec, size=(steps, n, len(env.action_nvec)))
    else:
        acts = rng.uniform(env.action_box.low, env.action_box.high, (steps, n, env.action_box.dim))
    t0 = time.perf_counter()
    for a in acts:
        env.step(a)
    return (time.perf_counter() - t0) / steps / n * 1e6


def gymnasium_vector_us(env_id: str, n: int, steps: int) -> dict[str, float]:
    """us per row-step of MO-Gymnasium's sync and async vector envs on ``n`` copies."""
    import mo_gymnasium
    from mo_gymnasium.wrappers.vector import MOAsyncVectorEnv, MOSyncVectorEnv

    out = {}
    for name, cls in (("sync", MOSyncVectorEnv), ("async", MOAsyncVectorEnv)):
        env = cls([functools.partial(mo_gymnasium.make, env_id) for _ in range(n)])
        env.reset(seed=0)
        env.action_space.seed(0)
        acts = [env.action_space.sample() for _ in range(steps)]
        t0 = time.perf_counter()
        for a in acts:
            env.step(a)
        out[name] = (time.perf_counter() - t0) / steps / n * 1e6
        env.close()
    return out


def queue_against_batches(policy, factory, design: DesignConfig) -> dict[str, float]:
    """Seconds and slot-steps of one process's design, as fixed batches and through the
    queue; the returns must be equal."""
    from irl.response.design import design_points
    from irl.response.simulate import _jobs, _simulate_chunk, _simulate_queue

    points = design_points(len(policy.subreward_names), design.grid)
    jobs = _jobs(list(range(len(points))), design)
    t0 = time.perf_counter()
    parts = [_simulate_chunk(policy, factory, None, points, design, jobs[i:i + design.max_slots])
             for i in range(0, len(jobs), design.max_slots)]  # fmt: skip
    batches_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    queued, queue_steps = _simulate_queue(policy, factory, None, points, design, jobs)
    queue_s = time.perf_counter() - t0
    same = np.array_equal(np.concatenate([r for r, _ in parts]), queued)
    return {"batches_s": batches_s, "queue_s": queue_s, "same": float(same),
            "batches_steps": float(sum(n for _, n in parts)), "queue_steps": float(queue_steps)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a checkpoint trained on an MO-Gymnasium env")
    p.add_argument("--envs", type=int, default=64, help="copies for the bare step")
    p.add_argument("--steps", type=int, default=600, help="steps for the bare step")
    p.add_argument("--grid", type=int, default=21)
    p.add_argument("--response-episodes", type=int, default=64)
    p.add_argument("--users", type=int, default=40)
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--queue", action="store_true")
    p.add_argument("--async-envs", nargs="*", default=[], metavar="ID")
    p.add_argument("--async-copies", type=int, default=8)
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = ContextualPolicy.load(args.policy)
    cfg = policy_env_config(policy)
    if cfg is None or cfg.get("env") != "MOGymnasiumBatch":
        p.error(f"--policy {args.policy}: not trained on an MO-Gymnasium env")
    # partials pickle into the response model's helper processes
    factories = {m: functools.partial(MOGymnasiumBatch, cfg["env_id"],
                                      max_episode_steps=cfg["max_steps"], vectorization=m,
                                      scale_observations=cfg.get("scale_observations", True),
                                      **cfg.get("env_kwargs", {}))
                 for m in MODES}  # fmt: skip
    if factories["array"](1)._vector is None:
        p.error(f"{cfg['env_id']}: arena.mo_array_envs has no array-stepping twin of it")
    k = len(policy.subreward_names or ())
    design = DesignConfig(grid=args.grid, episodes=args.response_episodes)
    pop = simulate_population(policy, factories["array"], k,
                              (SubPopulation("spread", args.users, "dirichlet", (1.0,) * k),),
                              episodes=32, seed=0, lean=True)  # fmt: skip
    gradient = IRLConfig.derk(iterations=args.iterations)
    times: dict[str, dict[str, list[float]]] = {m: {"step": [], "response": [], "gradient": []}
                                                for m in MODES}  # fmt: skip
    results: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for _ in range(args.repeats):
        for m in MODES:
            f = factories[m]
            times[m]["step"].append(step_us(f, args.envs, args.steps))
            t0 = time.perf_counter()
            model = build_response(policy, f, design, progress=False)
            times[m]["response"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            res = solve_population(pop.expert_returns(), policy, f, gradient, seed=0,
                                   progress=False)  # fmt: skip
            times[m]["gradient"].append(time.perf_counter() - t0)
            results[m] = (model.returns, res.weights)
    print(f"{cfg['env_id']}, best of {args.repeats} (sync = copies one by one, array = "
          f"arena.mo_array_envs):")
    rows = (("bare step", "step", f"us per row-step, {args.envs} copies"),
            ("response model", "response", f"s, {args.grid} x {args.response_episodes}"),
            ("gradient IRL", "gradient", f"s, {args.users} players x {args.iterations} "
                                          f"iterations"))
    print(f"  {'':<16}{'sync':>10}{'array':>10}{'sync/array':>12}  unit")
    for label, key, unit in rows:
        s, a = min(times["sync"][key]), min(times["array"][key])
        print(f"  {label:<16}{s:>10.2f}{a:>10.2f}{s / a:>11.2f}x  {unit}")
    same_model = np.array_equal(results["sync"][0], results["array"][0])
    same_w = np.array_equal(results["sync"][1], results["array"][1])
    print(f"  same response-model returns: {same_model}; same recovered weights: {same_w}")
    if args.queue:
        q = queue_against_batches(policy, factories["array"], design)
        print(f"  response model in one process, arrays: fixed batches {q['batches_s']:.2f} s "
              f"({q['batches_steps']:,.0f} slot-steps), queue {q['queue_s']:.2f} s "
              f"({q['queue_steps']:,.0f}): {q['batches_s'] / q['queue_s']:.2f}x; same "
              f"returns: {bool(q['same'])}")
        same_model = same_model and bool(q["same"])
    for env_id in args.async_envs:
        us = gymnasium_vector_us(env_id, args.async_copies, 300)
        print(f"{env_id}, {args.async_copies} copies: MOSyncVectorEnv {us['sync']:.1f}, "
              f"MOAsyncVectorEnv {us['async']:.1f} us per row-step (async / sync "
              f"{us['async'] / us['sync']:.2f})")
    return 0 if same_model and same_w else 1


if __name__ == "__main__":
    raise SystemExit(main())
