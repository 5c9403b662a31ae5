"""Players dealt into whole matches: every unit of every match is a player of the population.

A studio's match log is not players against bots: each unit is a player, and a player's
returns depend on who their teammates and opponents were. :func:`deal` makes the lineups of
such a log (every player plays every round; ``"random"`` deals the units anew each round,
``"teams"`` keeps every player with the same two teammates, as a party does, and deals the
teams against each other), and :func:`play_matches` plays them with the contextual policy
on every unit at its own player's w, recording every unit: a demonstrations file whose
lineup (schema v2) says exactly who played with whom.

Match m is seeded by (seed, m, :data:`irl.seeds.SeedTag.MATCH`) alone, so the recording does
not depend on how the matches are batched.
"""

from __future__ import annotations

import numpy as np

from irl.rollouts import simulate
from irl.seeds import SeedTag
from irl.trajectories import BotPolicy, EnvFactory, PolicyLike, Trajectories

__all__ = ["BOT", "LINEUPS", "deal", "play_matches"]

LINEUPS = ("random", "teams")
UNITS = 6  # units of an arena match, home_0..2 then away_0..2


BOT = -1
"""The user id :func:`deal` puts on a unit a bot plays (a seat no player filled)."""


def deal(user_ids: np.ndarray, rounds: int, lineup: str = "random", seed: int = 0,
         bots: int = 0, units: int = UNITS) -> np.ndarray:
    """(rounds * P / (U - bots), U) the user id on every unit of every match (U = ``units``,
    the arena's six by default, or the agents of another game): every player plays every
    round (P a multiple of U - bots). ``"random"``: a fresh random permutation of
    the players over the units each round; ``"teams"``: teams of three fixed once
    (consecutive ids of one permutation), each round the teams paired at random and a
    player's unit within its team shuffled. ``bots`` seats of every match (random ones, for
    ``"random"`` only) hold :data:`BOT`: a mixed log, some units bots and some players."""
    ids = np.asarray(user_ids, np.int64)
    if lineup not in LINEUPS:
        raise ValueError(f"lineup: expected one of {LINEUPS}, got {lineup!r}")
    if units < 1 or (units != UNITS and (bots or lineup != "random")):
        raise ValueError(f"units {units}: bot seats and fixed teams are the arena's ({UNITS} "
                         "units); other games take random lineups of players")
    if not 0 <= bots < units or (bots and lineup != "random"):
        raise ValueError(f"bots: expected 0..{units - 1} bot seats per match, and only with "
                         f"random lineups; got {bots} with {lineup!r}")
    seats = units - bots
    if len(ids) % seats or len(ids) == 0:
        raise ValueError(f"{len(ids)} players cannot fill matches of {seats} player seats: "
                         f"give a multiple of {seats}")
    if rounds < 1:
        raise ValueError(f"rounds: expected >= 1, got {rounds}")
    if np.any(ids < 0):
        raise ValueError("user ids must be >= 0 (negative ids mark bot seats)")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SeedTag.LINEUP,)))
    if bots:
        # The bot seats from a stream of their own, so the players' deal is bots=0's.
        seat_rng = np.random.default_rng(np.random.SeedSequence(
            seed, spawn_key=(SeedTag.LINEUP, 1)))  # fmt: skip
        out = []
        for _ in range(rounds):
            players = rng.permutation(ids).reshape(-1, seats)
            table = np.full((len(players), UNITS), BOT, np.int64)
            is_player = np.argsort(seat_rng.random((len(players), UNITS)), axis=1)[:, :seats]
            np.put_along_axis(table, np.sort(is_player, axis=1), players, axis=1)
            out.append(table)
        return np.concatenate(out)
    # Drawn for random lineups too, so the arena's random deal stays what it was.
    teams = rng.permutation(ids).reshape(-1, 3) if units == UNITS else ids
    out = []
    for _ in range(rounds):
        if lineup == "random":
            out.append(rng.permutation(ids).reshape(-1, units))
            continue
        order = rng.permutation(len(teams))
        shuffled = np.stack([rng.permutation(t) for t in teams[order]])
        out.append(shuffled.reshape(-1, UNITS))
    return np.concatenate(out)


def play_matches(policy: PolicyLike, env_factory: EnvFactory, lineups: np.ndarray,
                 weights: dict[int, np.ndarray], seed: int = 0, max_matches: int = 128,
                 deterministic: bool = False, bot: BotPolicy | None = None) -> Trajectories:
    """Play every match of ``lineups`` (M, U) with ``policy`` on every player's unit at its
    player's ``weights[user]`` and ``bot`` on every :data:`BOT` seat, ``max_matches`` arenas
    at a time, and record every player's episode (match ids 0..M-1 in ``lineups`` order; the
    lineup names the bot seats ``bot:<name>``)."""
    lineups = np.asarray(lineups, np.int64)
    if lineups.ndim != 2 or lineups.shape[1] < 1:
        raise ValueError(f"lineups: expected (matches, units) user ids, got {lineups.shape}")
    if np.any(lineups == BOT) and bot is None:
        raise ValueError("the lineups have bot seats: give the bot that plays them")
    missing = sorted(set(np.unique(lineups[lineups != BOT]).tolist()) - set(weights))
    if missing:
        raise ValueError(f"no weights for users {missing[:10]}")
    parts = []
    for start in range(0, len(lineups), max_matches):
        chunk = lineups[start:start + max_matches]
        env = env_factory(len(chunk))
        if env.agents_per_slot != lineups.shape[1]:
            raise ValueError(f"lineups of {lineups.shape[1]} units, the env has "
                             f"{env.agents_per_slot} per slot")
        flat = chunk.reshape(-1)
        rows = np.flatnonzero(flat != BOT)
        users = flat[rows]
        w = np.stack([weights[int(u)] for u in users])
        seqs = [np.random.SeedSequence(seed, spawn_key=(start + m, SeedTag.MATCH))
                for m in range(len(chunk))]  # fmt: skip
        parts.append(simulate(env, policy, w, learner_rows=rows, episodes=1, seed=seqs,
                              users=users, deterministic=deterministic, first_match=start,
                              bot=bot if len(rows) < len(flat) else None,
                              metadata={"match_seed": int(seed)}))
    traj = Trajectories.concat(parts)
    traj.metadata["user_names"] = {int(u): f"user_{int(u)}"
                                   for u in np.unique(lineups[lineups != BOT])}
    return traj
