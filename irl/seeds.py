"""Every purpose a random stream of the IRL tools serves, as one table of spawn-key tags.

A stream is ``SeedSequence(seed, spawn_key=(...))``: per user it is ``(user_id, tag, ...)``
(:func:`irl.gradient.user_seed`), for a whole run ``(tag,)``. Two purposes sharing a tag
would share random numbers, so every tag is declared here and nowhere else.
"""

from __future__ import annotations

from enum import IntEnum


class SeedTag(IntEnum):
    """Spawn-key tags of the IRL tools' random streams (values are part of every result)."""

    IRL_INIT = 0  # a user's initial nu of gradient IRL
    IRL_EXPERT_BATCH = 1  # which expert episodes a gradient-IRL iteration averages
    IRL_SIMULATION = 2  # the episodes gradient IRL simulates per iteration
    EXPERT_EPISODE = 3  # a simulated player's demonstration episodes
    REGRET_EPISODE = 4  # navigation: episodes that score the recovered weights
    RESPONSE_EPISODE = 5  # the episodes a response model is estimated from
    AIRL = 7  # the AIRL baseline's own generator (per run)
    RANDOM_ACTIONS = 11  # epsilon-random players: which steps act at random, and how (per run)
    SIMPLEX_GRID = 12  # amortised IRL: the random design points of a K > 3 posterior grid
    MATCH = 15  # a match of players (irl.matches): per match, (match, tag)
    LINEUP = 16  # who is dealt into which match and unit (per run)
    COPLAYER_WEIGHTS = 17  # a population response model's draws of co-players' w (per run)
    IRL_COPLAYERS = 18  # which logged lineup a match-log gradient-IRL episode replays
    POPULATION_WEIGHTS = 2**31  # the true weights drawn for a simulated population (per run)
    # Per slot, appended to the slot's own spawn key: (..., tag, unit in the slot).
    LEARNER_ACTION_NOISE = 13  # the simulated player's sampled actions
    BOT_ACTION_NOISE = 14  # the bots' random draws on the slot's other units
