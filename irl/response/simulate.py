"""Simulating a policy's response model: ``episodes`` episodes at every point of a design of w.

The policy pi(a | s, w) is the same for every player, so its feature expectations
m(w) = E_pi(w)[phi] and their per-episode covariance S(w) can be estimated once and shared
by a whole population (:mod:`irl.amortised` infers every player's w from them without any
further simulation). The design is an evenly spaced grid of w_0 for K = 2, the simplex
lattice with ``grid - 1`` divisions (every vertex, edge and interior point on it;
space-filling and reproducible) for K > 2 (:mod:`irl.response.design`). Every episode is
seeded by (seed, design point, episode) alone, so any split of the design gives the same
numbers. ``python -m irl.response`` is the command line.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
from tqdm import tqdm

from irl.episode_queue import can_queue, simulate_jobs
from irl.lineup import unit_layout, world_of
from irl.processes import map_in_processes, process_count
from irl.response.design import DesignConfig, design_points
from irl.response.model import ResponseModel, policy_sha256
from irl.response.rationality import RandomActing
from irl.rollouts import simulate_returns
from irl.seeds import SeedTag
from irl.trajectories import (
    BotPolicy,
    EnvFactory,
    PolicyLike,
    default_learner_rows,
    env_config_dict,
)
from selfplay.checkpoint import ContextualPolicy

__all__ = ["build_response", "default_env_config", "simulate_points"]

TAG_RESPONSE_EPISODE = int(SeedTag.RESPONSE_EPISODE)  # the design's episodes


def _jobs(points: Sequence[int], config: DesignConfig) -> list[tuple[int, int]]:
    return [(g, e) for g in points for e in range(config.episodes)]


def episode_seeds(seed: int, jobs: Sequence[tuple[int, int]]) -> list[np.random.SeedSequence]:
    """The seed of episode e of design point g, for every (g, e) of ``jobs``: (seed, g, tag,
    e) alone (match models seed their matches the same way)."""
    return [np.random.SeedSequence(seed, spawn_key=(int(g), TAG_RESPONSE_EPISODE, int(e)))
            for g, e in jobs]  # fmt: skip


def _simulate_queue(policy: PolicyLike, env_factory: EnvFactory, bot: BotPolicy | None,
                    design: np.ndarray, config: DesignConfig, jobs: list[tuple[int, int]],
                    tick: Callable[[int], None] | None = None) -> tuple[np.ndarray, int]:
    """Returns (len(jobs), K) and the slot-steps of ``jobs`` played through one queue."""
    env = env_factory(min(config.max_slots, len(jobs)))
    res = simulate_jobs(env, policy, design[[g for g, _ in jobs]], episode_seeds(config.seed, jobs),
                        learner_unit=config.learner_unit, bot=bot,
                        deterministic=config.deterministic, tick=tick)  # fmt: skip
    return res.returns[:, 0], res.env_steps * env.num_slots


def _simulate_chunk(policy: PolicyLike, env_factory: EnvFactory, bot: BotPolicy | None,
                    design: np.ndarray, config: DesignConfig, jobs: list[tuple[int, int]],
                    tick: Callable[[int], None] | None = None) -> tuple[np.ndarray, int]:
    """Returns (len(jobs), K) and the slot-steps of ``jobs`` played as one batch."""
    env = env_factory(len(jobs))
    res = simulate_returns(env, policy, design[[g for g, _ in jobs]],
                           learner_rows=default_learner_rows(env, config.learner_unit),
                           episodes=1, bot=bot, seed=episode_seeds(config.seed, jobs),
                           deterministic=config.deterministic)  # fmt: skip
    if tick is not None:
        tick(len(jobs))
    return res.returns[:, 0], res.env_steps * len(jobs)


def simulate_points(policy: PolicyLike, env_factory: EnvFactory, design: np.ndarray,
                    points: Sequence[int], config: DesignConfig, bot: BotPolicy | None = None,
                    progress: bool = True) -> tuple[np.ndarray, int]:
    """Returns ((len(points), episodes, K)) and slot-steps of the design rows ``points``.
    Episode e of point g is seeded by (seed, g, tag, e) alone, so any split of the design
    gives the same numbers (``irl.distributed`` runs shards of it as Ray tasks).

    In an env that restarts single slots (the arena), every process plays its share of the
    episodes through one queue of ``max_slots`` slots (:mod:`irl.episode_queue`: a slot
    starts the next episode the step its learner's ends); elsewhere batches of ``max_slots``
    episodes are dealt out. ``workers`` processes play side by side."""
    jobs = _jobs(points, config)
    row = {g: i for i, g in enumerate(points)}
    returns = np.zeros((len(points), config.episodes, design.shape[1]))
    workers = process_count(config.workers, -(-len(jobs) // config.max_slots), policy,
                            env_factory, bot)  # fmt: skip
    if can_queue(env_factory(1), bot):
        fn, parts = _simulate_queue, [jobs[w::workers] for w in range(workers)]
    else:
        fn = _simulate_chunk
        parts = [jobs[i:i + config.max_slots] for i in range(0, len(jobs), config.max_slots)]
    bar = tqdm(total=len(jobs), desc="response model episodes", unit="ep",
               disable=not progress)  # fmt: skip
    env_steps = 0

    def keep(i: int, result: tuple[np.ndarray, int]) -> None:
        nonlocal env_steps
        for (g, e), r in zip(parts[i], result[0], strict=True):
            returns[row[g], e] = r
        env_steps += result[1]

    shared = (policy, env_factory, bot, design, config)
    if workers == 1:
        for i, part in enumerate(parts):
            keep(i, fn(*shared, part, tick=bar.update))
    else:  # every episode is seeded by itself: who plays it changes nothing
        map_in_processes(fn, shared, [(part,) for part in parts], workers, keep, bar.update)
    bar.close()
    return returns, int(env_steps)


def build_response(policy: PolicyLike, env_factory: EnvFactory,
                   config: DesignConfig = DesignConfig(), bot: BotPolicy | None = None,
                   progress: bool = True, simulate: Any = None) -> ResponseModel:
    """Simulate ``config.episodes`` episodes at every design point and return the model.
    Episodes are seeded one by one, so ``max_slots`` and ``workers`` change the speed, not
    the numbers.
    ``simulate`` replaces :func:`simulate_points` (same arguments), e.g. with
    ``irl.distributed.RaySimulator`` to run the design on Ray."""
    probe = env_factory(1)
    names = tuple(probe.subreward_names)
    design = design_points(len(names), config.grid)
    if config.epsilon > 0:
        policy = RandomActing(policy, config.epsilon, config.seed)
    t0 = time.perf_counter()
    returns, env_steps = (simulate or simulate_points)(policy, env_factory, design,
                                                       list(range(len(design))), config, bot,
                                                       progress)
    world = world_of(unit_layout(probe)[1], config.learner_unit, bot)
    info = {**asdict(config), "bot": None if bot is None else type(bot).__name__,
            "world": world.to_dict(), "seconds": time.perf_counter() - t0,
            "env_steps": int(env_steps)}  # fmt: skip
    return ResponseModel(design, returns, names, policy_sha256(policy), env_config_dict(probe),
                         config.degree, "poly", info)  # fmt: skip


def default_env_config(policy: ContextualPolicy) -> dict[str, Any]:
    """The env a checkpoint names (``env_config`` metadata), else the paper's Derk arena."""
    if isinstance(policy.metadata.get("env_config"), dict):
        return dict(policy.metadata["env_config"])
    from arena import PAPER, VectorArena

    return env_config_dict(VectorArena(1, PAPER))
