"""The response models of players among players, played: :func:`build_match_response`
simulates one, :func:`build_match_models` several in one batch (one start of the helper
processes, one tail of the queue); :mod:`irl.match_model` iterates them to the population's
fixed point.

Match i is episode ``je[i]`` of design point ``jg[i]``, seeded as the response models'
episodes are, its six units at ``w[i]`` but its bot seats. :func:`play_batch` plays matches
side by side to their arenas' end; :func:`play_queue`, for matches without bots, through a
queue of arenas (:mod:`irl.episode_queue`), the next match starting the step the player's
unit is done. Both give the same returns, and any split of the matches does too, so
:func:`irl.processes.map_in_processes` can deal them out.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict

import numpy as np
from tqdm import tqdm

from irl.amortised import Posterior
from irl.episode_queue import can_queue, simulate_jobs
from irl.lineup import World
from irl.match_worlds import TEAMMATES, UNITS, MixedWorlds
from irl.processes import HelperPool, process_count
from irl.response.design import DesignConfig, design_points
from irl.response.model import ResponseModel, policy_sha256
from irl.response.simulate import episode_seeds
from irl.rollouts import simulate_returns
from irl.seeds import SeedTag
from irl.trajectories import BotPolicy, EnvFactory, PolicyLike, env_config_dict

__all__ = ["MATCH_WORLD", "build_match_models", "build_match_response", "coplayer_draws",
           "play_batch", "play_queue"]

MATCH_WORLD = World(("team:player",) * 2 + ("opponent:player",) * 3)
"""Every other unit a player of the population (the world of a whole-match log)."""


def play_batch(policy: PolicyLike, env_factory: EnvFactory, bot: BotPolicy | None,
               seed: int, jg: np.ndarray, je: np.ndarray, w: np.ndarray, is_bot: np.ndarray,
               focal: np.ndarray, tick: Callable[[int], None] | None = None
               ) -> tuple[np.ndarray, int]:
    """One batch of a match model: match i is episode ``je[i]`` of design point ``jg[i]``,
    its units at ``w[i]`` (U, K) but the bot seats ``is_bot[i]``; returns the returns of
    each match's unit ``focal[i]`` (n, K) and the slot-steps played."""
    env = env_factory(len(jg))
    k = w.shape[-1]
    rows = np.flatnonzero(~is_bot.reshape(-1))
    res = simulate_returns(env, policy, w.reshape(-1, k)[rows], learner_rows=rows, episodes=1,
                           seed=episode_seeds(seed, list(zip(jg, je, strict=True))),
                           bot=bot)  # fmt: skip
    focal_rows = np.searchsorted(rows, np.arange(len(jg)) * w.shape[1] + focal)
    if tick is not None:
        tick(len(jg))
    return res.returns[focal_rows, 0], res.env_steps * len(jg)


def play_queue(policy: PolicyLike, env_factory: EnvFactory, bot: BotPolicy | None,
               seed: int, arenas: int, jg: np.ndarray, je: np.ndarray, w: np.ndarray,
               is_bot: np.ndarray, focal: np.ndarray,
               tick: Callable[[int], None] | None = None) -> tuple[np.ndarray, int]:
    """:func:`play_batch` for matches without bots, through a queue of ``arenas`` arenas."""
    env = env_factory(min(arenas, len(jg)))
    res = simulate_jobs(env, policy, w, episode_seeds(seed, list(zip(jg, je, strict=True))),
                        learner_units=range(w.shape[1]), focal=focal, tick=tick)  # fmt: skip
    return res.returns[:, 0], res.env_steps * env.num_slots


def coplayer_draws(post: Posterior | None, who: np.ndarray, z: np.ndarray, u: np.ndarray
                   ) -> np.ndarray:
    """(n, K) co-players' w from fixed random numbers: without a posterior, a uniform draw on
    the simplex (uniforms ``u`` through the exponential's quantile function); with one, player
    ``who[i]``'s posterior as a logistic normal, log(w_k / w_K) = log(m_k / m_K) + z_ik s_ik
    with s from the posterior sd (the delta method). Fixed ``who`` and ``z`` make the draws
    move smoothly with the posterior, so successive rounds differ by the population's change,
    not by new noise (common random numbers)."""
    if post is None:
        e = -np.log(np.clip(u, 1e-300, 1.0))
        return e / e.sum(axis=1, keepdims=True)
    k = post.mean.shape[1]
    m = np.clip(post.mean[who], 1e-3, 1.0)
    m = m / m.sum(axis=1, keepdims=True)
    rel = np.maximum(post.sd[who], 1e-4) / m  # sd of log w_k
    # K = 2: d log(w0 / w1) = dw0 (1 / w0 + 1 / w1) exactly; beyond, a conservative bound.
    y = np.log(m[:, :-1] / m[:, -1:]) + z[:, :k - 1] * (rel[:, :-1] + rel[:, -1:])
    full = np.concatenate([y, np.zeros((len(y), 1))], axis=1)
    full = np.exp(full - full.max(axis=1, keepdims=True))
    return full / full.sum(axis=1, keepdims=True)


def build_match_response(policy: PolicyLike, env_factory: EnvFactory, design: DesignConfig,
                         coplayers: Posterior | None, seed: int = 0, progress: bool = True,
                         label: str = "", teammates: np.ndarray | None = None,
                         worlds: MixedWorlds | None = None, pool: HelperPool | None = None
                         ) -> ResponseModel:
    """A response model whose five other units are the policy at co-players' w drawn from
    ``coplayers`` (:func:`coplayer_draws`), the player's unit drawn evenly over the six;
    with ``teammates`` (K,) the player's two teammates play at that w instead (a slice of
    the response over the teammates' w, :func:`teammate_slices`). With ``worlds`` (a mixed
    log's), episode e is played in world class ``e % C`` of :class:`MixedWorlds`: that many
    teammates and opponents, at random seats, are the log's bot. ``pool``: helper processes
    to play on (default: started for this model, one per usable CPU)."""
    return build_match_models(policy, env_factory, design, coplayers, seed, progress, label,
                         [teammates], worlds, pool)[0]  # fmt: skip


def build_match_models(policy: PolicyLike, env_factory: EnvFactory, design: DesignConfig,
                  coplayers: Posterior | None, seed: int, progress: bool, label: str,
                  teammates: list[np.ndarray | None], worlds: MixedWorlds | None = None,
                  pool: HelperPool | None = None) -> list[ResponseModel]:
    """:func:`build_match_response` for every entry of ``teammates`` at once: the models'
    matches are played as one batch (one start of the helper processes, one tail of the
    queue), each model's exactly as if played alone. A model's ``seconds`` is its share of
    the batch's time by its matches."""
    probe = env_factory(1)
    units = probe.agents_per_slot
    if units < 2:
        raise ValueError("a match model needs a game of several units per slot")
    if (any(t is not None for t in teammates) or worlds is not None) and units != UNITS:
        raise ValueError(f"teammate slices and mixed logs need the arena's {UNITS} units per "
                         f"slot, not {units}")
    k = len(probe.subreward_names)
    grid = design_points(k, design.grid)
    seq = np.random.SeedSequence(seed, spawn_key=(SeedTag.COPLAYER_WEIGHTS,))
    rng = np.random.default_rng(seq)
    # Job j is episode je[j] of design point jg[j]; the player's unit cycles over the six.
    jg, je = np.divmod(np.arange(len(grid) * design.episodes), design.episodes)
    focal = je % units
    n = len(jg) * units
    who = rng.integers(0, 2**31, size=n) % (1 if coplayers is None else len(coplayers))
    z, u = rng.standard_normal((n, k)), rng.random((n, k))
    others = coplayer_draws(coplayers, who, z, u).reshape(len(jg), units, k)
    is_bot = np.zeros((len(jg), units), bool)
    if worlds is not None:
        is_bot = worlds.bot_seats(je, focal, seed)
    jobs = np.arange(len(jg))
    w = []  # every match's six units' w, model by model
    for mates in teammates:
        wm = others.copy()
        if mates is not None:
            wm[jobs[:, None], TEAMMATES[focal]] = mates
        wm[jobs, focal] = grid[jg]
        w.append(wm)
    m = len(teammates)
    jg_all, je_all = np.tile(jg, m), np.tile(je, m)
    focal_all, is_bot_all = np.tile(focal, m), np.tile(is_bot, (m, 1))
    w_all = np.concatenate(w)
    returns = np.zeros((m * len(jg), k))
    t0, env_steps = time.perf_counter(), 0
    bar = tqdm(total=len(returns), desc=f"match model {label}".strip(), unit="ep",
               disable=not progress)  # fmt: skip
    per = max(1, design.max_slots // units)  # arenas side by side
    bot = None if worlds is None else worlds.bot
    shared = (policy, env_factory, bot, design.seed)
    own = pool is None
    if pool is None:
        pool = HelperPool(process_count(design.workers, -(-len(returns) // per), *shared))
    workers = pool.workers
    every = np.arange(len(returns))
    if worlds is None and can_queue(probe, None):  # a match ends for us when the player's does
        fn, shared = play_queue, (*shared, per)
        parts = [every[i::workers] for i in range(workers)]
    else:
        fn, parts = play_batch, [every[i:i + per] for i in range(0, len(returns), per)]
    calls = [(jg_all[i], je_all[i], w_all[i], is_bot_all[i], focal_all[i]) for i in parts]

    def keep(i: int, result: tuple[np.ndarray, int]) -> None:
        nonlocal env_steps
        returns[parts[i]] = result[0]
        env_steps += result[1]

    try:  # every match is seeded by itself: who plays it changes nothing
        pool.map(fn, shared, calls, keep, bar.update)
    finally:
        if own:
            pool.close()
    bar.close()
    where = ({"world": MATCH_WORLD.to_dict()} if worlds is None
             else {"world_classes": worlds.describe(), "bots": worlds.bot_params})
    info = {**asdict(design), "bot": None, **where,
            "coplayers": "uniform prior" if coplayers is None else "population posterior",
            "seconds": (time.perf_counter() - t0) / m, "env_steps": int(env_steps) // m}
    if m > 1:
        info["played_with"] = f"{m} models in one batch; seconds and env_steps are shares"
    per_model = returns.reshape(m, len(grid), design.episodes, k)
    return [ResponseModel(grid, r, tuple(probe.subreward_names), policy_sha256(policy),
                          env_config_dict(probe), design.degree, "poly", dict(info))
            for r in per_model]  # fmt: skip
