"""Population inference as Ray tasks over shards: the same numbers, on as many cores as Ray has.

Everything here splits work that is already independent per user or per design point:

* gradient IRL (:func:`solve_population`): the users are split round robin
  (:func:`irl.gradient.shard`) and every shard is one :func:`irl.gradient.solve_population`
  task. Every user's seeds derive from (seed, user id) alone, so a user's result is the
  same whichever shard solves it; the shards are put back in the caller's order.
* the response model's simulation (:class:`RaySimulator`, passed to
  :func:`irl.response.build_response`): the design points are split and each shard runs
  :func:`irl.response.simulate_points`; every episode is seeded by (seed, point, episode)
  alone, random actions (``epsilon`` > 0) included.
* the amortised per-player inference (:func:`infer_posteriors`): contiguous shards of
  players, each :meth:`irl.amortised.AmortisedEstimator.infer`, which acts row by row.

The policy (and the env factory, bot and estimator) go into Ray's object store once with
``ray.put``; every task gets a reference, so a cluster ships them once per node, not once
per task. A tqdm bar counts finished shards. Ray is imported only when one of these runs:
``--ray [ADDRESS]`` of ``python -m irl.infer`` and ``python -m irl.response``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from tqdm import tqdm

from irl.gradient import (
    IRLConfig,
    IRLResult,
    _as_user_list,
    shard,
)
from irl.gradient import solve_population as solve_local
from irl.trajectories import BotPolicy, EnvFactory, PolicyLike, Trajectories
from selfplay.ray_import import require_ray

LOCAL = "local"
"""``--ray`` without an address: start a Ray on this machine."""


def init(address: str | None = None, num_cpus: int | None = None) -> Any:
    """The ``ray`` module, connected: to ``address`` (``"auto"``, ``HOST:6379``,
    ``ray://...``), or a new local Ray for None / ``"local"``; an initialised Ray is kept."""
    ray = require_ray("Inference on Ray (--ray)")
    if not ray.is_initialized():
        if address in (None, LOCAL):
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
    return ray


def default_shards(ray: Any, items: int) -> int:
    """One shard per CPU of the cluster (at least 1, at most one per item)."""
    cpus = int(ray.cluster_resources().get("CPU", 1))
    return max(1, min(items, cpus))


def _gather(ray: Any, refs: list[Any], desc: str, progress: bool) -> list[Any]:
    """Results of ``refs`` in their order, a bar ticking as each finishes."""
    index = {ref: i for i, ref in enumerate(refs)}
    out: list[Any] = [None] * len(refs)
    pending = list(refs)
    with tqdm(total=len(refs), desc=desc, unit="shard", disable=not progress) as bar:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                out[index[ref]] = ray.get(ref)
                bar.update(1)
    return out


def _remote(ray: Any, fn: Callable[..., Any]) -> Any:
    # One CPU per task; torch on one thread inside, as the local CLIs run it, so the
    # numbers do not depend on how many threads a worker happens to get.
    def run(*args: Any, **kwargs: Any) -> Any:
        import torch

        torch.set_num_threads(1)
        return fn(*args, **kwargs)

    return ray.remote(num_cpus=1)(run)


# ---- gradient IRL ------------------------------------------------------------------------
def solve_population(expert: Mapping[int, np.ndarray] | Sequence[np.ndarray] | Trajectories,
                     policy: PolicyLike, env_factory: EnvFactory, config: IRLConfig,
                     seed: int = 0, user_ids: Sequence[int] | None = None,
                     bot: BotPolicy | None = None, learner_unit: int = 0,
                     shard_size: int | None = None, progress: bool = True,
                     init_weights: Mapping[int, np.ndarray] | None = None,
                     address: str | None = None, num_shards: int | None = None) -> IRLResult:
    """:func:`irl.gradient.solve_population` with the users split into ``num_shards``
    (default: one per cluster CPU) Ray tasks; the same per-user results, users in the same
    order. ``shard_size`` bounds the users per batched rollout inside each task."""
    ray = init(address)
    ids, data = _as_user_list(expert, user_ids)
    by_user = dict(zip(ids, data, strict=True))
    n = num_shards or default_shards(ray, len(ids))
    parts = [shard(ids, n, i) for i in range(n)]
    parts = [p for p in parts if p]
    policy_ref, factory_ref, bot_ref = ray.put(policy), ray.put(env_factory), ray.put(bot)
    task = _remote(ray, _solve_shard)
    refs = [task.remote({u: by_user[u] for u in p}, policy_ref, factory_ref, config, seed,
                        p, bot_ref, learner_unit, shard_size,
                        None if init_weights is None else {u: init_weights[u] for u in p})
            for p in parts]  # fmt: skip
    results = _gather(ray, refs, f"IRL on Ray, {len(ids)} users", progress)
    return IRLResult.concat(results).select(ids)


def _solve_shard(expert: dict[int, np.ndarray], policy: PolicyLike, env_factory: EnvFactory,
                 config: IRLConfig, seed: int, ids: list[int], bot: BotPolicy | None,
                 learner_unit: int, shard_size: int | None,
                 init_weights: dict[int, np.ndarray] | None) -> IRLResult:
    return solve_local(expert, policy, env_factory, config, seed=seed, user_ids=ids, bot=bot,
                       learner_unit=learner_unit, shard_size=shard_size, progress=False,
                       init_weights=init_weights)


# ---- the response model ------------------------------------------------------------------
class RaySimulator:
    """``simulate`` (:func:`irl.response.simulate_points`) over shards of design points as
    Ray tasks: ``build_response(..., simulate=RaySimulator(simulate_points, address))``.
    (irl.response calls this module, so the function is handed in, not imported.)"""

    def __init__(self, simulate: Callable[..., tuple[np.ndarray, int]],
                 address: str | None = None, num_shards: int | None = None) -> None:
        self.simulate, self.address, self.num_shards = simulate, address, num_shards

    def __call__(self, policy: PolicyLike, env_factory: EnvFactory, design: np.ndarray,
                 points: Sequence[int], config: Any, bot: BotPolicy | None = None,
                 progress: bool = True) -> tuple[np.ndarray, int]:
        """The ``simulate_points`` signature (``config``: an irl.response.DesignConfig)."""
        ray = init(self.address)
        points = list(points)
        n = self.num_shards or default_shards(ray, len(points))
        parts = [p for p in np.array_split(np.asarray(points, np.int64), n) if len(p)]
        policy_ref, factory_ref = ray.put(policy), ray.put(env_factory)
        design_ref, bot_ref = ray.put(design), ray.put(bot)
        task = _remote(ray, self.simulate)
        one_process = replace(config, workers=1)  # a task is one CPU of Ray's
        refs = [task.remote(policy_ref, factory_ref, design_ref, [int(g) for g in p],
                            one_process, bot_ref, False) for p in parts]  # fmt: skip
        results = _gather(ray, refs, f"response model on Ray, {len(points)} points", progress)
        returns = np.concatenate([r for r, _ in results], axis=0)
        return returns, int(sum(s for _, s in results))


# ---- amortised per-player inference ------------------------------------------------------
def infer_posteriors(estimator: Any, stats: Any, address: str | None = None,
                     num_shards: int | None = None, progress: bool = True,
                     level_prior: Any = None) -> Any:
    """``estimator.infer(stats, level_prior)`` (an :class:`irl.amortised.AmortisedEstimator` and its
    :class:`irl.amortised.features.PlayerStats`) over contiguous shards of players as Ray tasks,
    the estimator (its tables) put in the object store once; returns the same
    :class:`irl.amortised.Posterior`, players in the same order. (Typed loosely: irl.response
    imports this module and irl.amortised imports irl.response, so no import back.)"""
    ray = init(address)
    players = len(stats.count)
    n = num_shards or default_shards(ray, players)
    bounds = np.linspace(0, players, n + 1).astype(np.int64)
    est_ref = ray.put(estimator)
    task = _remote(ray, _infer_shard)
    refs = [task.remote(est_ref, stats.select(slice(int(a), int(b))), level_prior)
            for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    parts = _gather(ray, refs, f"amortised IRL on Ray, {players} players", progress)
    return replace(type(parts[0]).concat(parts), levels=estimator.levels)


def _infer_shard(estimator: Any, stats: Any, level_prior: Any = None) -> Any:
    return estimator.infer(stats, level_prior)
