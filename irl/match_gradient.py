"""Gradient IRL (Algorithm 2) on a match log: the other units of every simulated episode are
the policy at the co-players' current estimates.

The paper's Derk set-up simulates each user against heuristic bots. In a studio's log the
other units are players too, so here every iteration replays the user's own logged
lineups: each of the N_sim episodes copies one of the user's logged episodes, drawn at
random, and plays it again with the policy on the user's unit at the user's current w, on
every unit a player of the log had at that player's current w (a player the log names but
whose own episodes are not solved: the mean of the current estimates), and the log's bot
(:class:`irl.match_worlds.MixedWorlds`) where a bot sat. All users descend together
(:func:`irl.gradient.descend`), so the co-players' estimates move with the population's:
the fixed point of Algorithm 2 on the population itself.

Unlike :func:`irl.gradient.solve_population`, a user's result depends on who else is solved
(their co-players' estimates are part of the simulation), so a log is not split into shards.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from irl.gradient import (
    IRLConfig,
    IRLResult,
    descend,
    expert_returns_by_user,
    initial_nu,
    user_seed,
)
from irl.match_model import check_match_log
from irl.rollouts import simulate_returns
from irl.seeds import SeedTag
from irl.trajectories import EnvFactory, PolicyLike, Trajectories

__all__ = ["solve_matches"]

UNSOLVED, BOT_SEAT = -1, -2
"""Seat sources of :func:`seat_sources` besides a solved user's row."""


def seat_sources(demos: Trajectories, ids: Sequence[int]) -> np.ndarray:
    """(E, U) where every seat of every logged episode takes its w from: the row of a solved
    user in ``ids``, :data:`UNSOLVED` (a player not solved) or :data:`BOT_SEAT`."""
    tokens = demos.lineup
    is_player = np.char.startswith(tokens, "player:")
    out = np.full(tokens.shape, BOT_SEAT, np.int64)
    pid = np.where(is_player, np.char.replace(tokens, "player:", ""), "-1").astype(np.int64)
    order = np.argsort(np.asarray(ids, np.int64), kind="stable")
    sorted_ids = np.asarray(ids, np.int64)[order]
    pos = np.clip(np.searchsorted(sorted_ids, pid), 0, len(ids) - 1)
    solved = is_player & (sorted_ids[pos] == pid)
    out[is_player] = UNSOLVED
    out[solved] = order[pos[solved]]
    return out


def solve_matches(demos: Trajectories, policy: PolicyLike, env_factory: EnvFactory,
                  config: IRLConfig, seed: int = 0, user_ids: Sequence[int] | None = None,
                  progress: bool = True,
                  callback: Callable[[int, np.ndarray], None] | None = None,
                  init_weights: Mapping[int, np.ndarray] | None = None) -> IRLResult:
    """Every user's w from a match log by gradient IRL, co-players at their current
    estimates (module docstring). ``user_ids``: the users solved (default: every user);
    the others of the log play at the mean estimate. Raises ValueError for a log a match
    model cannot play (:func:`irl.match_model.check_match_log`)."""
    worlds = check_match_log(demos)
    by_user = expert_returns_by_user(demos)
    ids = [int(u) for u in (user_ids if user_ids is not None else by_user)]
    missing = [u for u in ids if u not in by_user]
    if missing or not ids:
        raise ValueError(f"users {missing[:10]} have no episodes in the log" if missing
                         else "no users to solve")
    data = [by_user[u] for u in ids]
    c, k = config, len(demos.subreward_names)
    sources = seat_sources(demos, ids)
    own = [np.flatnonzero(demos.users == u) for u in ids]
    env = env_factory(len(ids) * c.n_sim)
    units = demos.lineup.shape[1]
    if env.agents_per_slot != units or len(env.subreward_names) != k:
        raise ValueError(f"the log's matches have {units} units and {k} sub-rewards, the env "
                         f"{env.agents_per_slot} and {len(env.subreward_names)}")
    bot = None if worlds is None else worlds.bot
    slots = np.arange(len(ids) * c.n_sim)

    def simulate(it: int, w_now: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        picks = np.concatenate([
            e[np.random.default_rng(user_seed(seed, u, SeedTag.IRL_COPLAYERS, it)).integers(
                0, len(e), c.n_sim)]
            for u, e in zip(ids, own, strict=True)])  # fmt: skip
        src = sources[picks]
        w = np.where((src >= 0)[..., None], w_now[np.maximum(src, 0)], w_now.mean(axis=0))
        rows = np.flatnonzero(src.reshape(-1) != BOT_SEAT)
        seqs = [user_seed(seed, u, SeedTag.IRL_SIMULATION, it, i)
                for u in ids for i in range(c.n_sim)]
        sim = simulate_returns(env, policy, w.reshape(-1, k)[rows], learner_rows=rows,
                               episodes=1, bot=bot, seed=seqs,
                               deterministic=c.deterministic)  # fmt: skip
        focal = np.searchsorted(rows, slots * units + demos.units[picks])
        shape = (len(ids), c.n_sim)
        return (sim.returns[focal, 0].reshape(*shape, k), sim.lengths[focal, 0].reshape(shape),
                sim.env_steps)

    nu0 = initial_nu(ids, k, c, seed, init_weights)
    return descend(ids, data, c, seed, simulate, tuple(env.subreward_names), progress,
                   callback, nu0)
