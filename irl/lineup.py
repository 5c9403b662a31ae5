"""Who played every unit of a match: the lineup of a demonstrations file (schema version 2).

A player's returns depend on the other units of their match as much as on their own w, so a
demonstrations file says, for every episode, who played each unit of that match, as one
token per unit:

==================  ==========================================================================
token               meaning
==================  ==========================================================================
``player:<id>``     a player of the population (an integer user id; their own episodes may
                    or may not be in the file)
``bot:<name>``      a scripted bot, its parameters in the metadata's ``bots[name]``
``policy:<sha256>`` a contextual policy (sha256 of its weights, as response models name it)
                    playing at the w in ``lineup_weights``; its description in ``policies``
``unknown``         nobody knows (a log that does not say)
==================  ==========================================================================

:func:`describe` turns a bot or policy object into its token and parameters,
:func:`lineup_problems` checks a lineup against the episodes, and :func:`world` reduces a
lineup to what a model of the player's world needs: who the other units were, seen from the
recorded unit.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from irl.response.model import policy_sha256
from selfplay.bots import BOTS

__all__ = ["UNKNOWN", "World", "check_coplayers", "describe", "lineup_problems", "player_token",
           "simulated_lineup", "stored_world", "unit_layout", "world", "world_of"]

UNKNOWN = "unknown"
_TOKEN = re.compile(r"^(player:-?\d+|bot:[A-Za-z0-9_.-]+|policy:[0-9a-f]{8,64}|unknown)$")
ARENA_UNITS = ("home_0", "home_1", "home_2", "away_0", "away_1", "away_2")


def player_token(user: int) -> str:
    return f"player:{int(user)}"


def unit_layout(env: Any) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(unit names, their teams) of one slot of a batched env: the arena's six units in two
    teams, or one unit (``"agent"``) for single-agent envs."""
    names = getattr(env, "unit_names", None)
    if names is not None:
        return tuple(names), tuple(getattr(env, "unit_teams", names))
    if env.agents_per_slot == len(ARENA_UNITS):
        return ARENA_UNITS, tuple(n.split("_")[0] for n in ARENA_UNITS)
    if env.agents_per_slot == 1:
        return ("agent",), ("agent",)
    units = tuple(f"unit_{i}" for i in range(env.agents_per_slot))
    return units, units


def describe(who: Any) -> tuple[str, dict[str, Any]]:
    """(token, parameters) of a bot or policy: ``bot:<name>`` for the scripted bots of
    :data:`selfplay.bots.BOTS` (their numeric attributes as parameters), ``policy:<sha256>``
    for a contextual policy, ``unknown`` for any other callable."""
    for name, cls in BOTS.items():
        if type(who) is cls or type(who).__name__ == f"Keyed{cls.__name__}":
            params = {k: v for k, v in sorted(vars(who).items())
                      if isinstance(v, int | float | str | bool)}  # fmt: skip
            return f"bot:{name}", params
    try:
        return f"policy:{policy_sha256(who)}", {"type": type(who).__name__}
    except ValueError:
        return UNKNOWN, {"type": type(who).__name__}


def lineup_problems(lineup: np.ndarray, weights: np.ndarray, units: np.ndarray,
                    users: np.ndarray, matches: np.ndarray, bots: dict[str, Any],
                    policies: dict[str, Any]) -> list[str]:
    """Everything wrong with a lineup (E, U) of tokens, its weights (E, U, K), the recorded
    units (E,), users (E,) and matches (E,), against the declared bots and policies."""
    out: list[str] = []
    e, n_units = lineup.shape
    if lineup.dtype.kind != "U":
        return [f"lineup must hold strings, has dtype {lineup.dtype}"]
    tokens = np.unique(lineup)
    bad = [str(t) for t in tokens if not _TOKEN.match(str(t))]
    if bad:
        out.append(f"lineup tokens {bad[:5]} are none of player:<id>, bot:<name>, "
                   "policy:<sha256>, unknown")
    for t in map(str, tokens):
        if t.startswith("bot:") and t[4:] not in bots:
            out.append(f"lineup names {t} but metadata bots has no {t[4:]!r}")
        if t.startswith("policy:") and t[7:] not in policies:
            out.append(f"lineup names {t[:19]}... but metadata policies has no such sha256")
    if units.min() < 0 or units.max() >= n_units:
        return [*out, f"units must lie in [0, {n_units}), got [{units.min()}, {units.max()}]"]
    own = lineup[np.arange(e), units]
    mismatch = np.flatnonzero(own != np.char.add("player:", users.astype(str)))
    if mismatch.size:
        i = int(mismatch[0])
        out.append(f"episode {i}: lineup[{i}, units[{i}]={units[i]}] is {own[i]!r}, expected "
                   f"'player:{users[i]}' (the recorded unit is played by its user)")
    is_policy = np.char.startswith(lineup, "policy:")
    pw = weights[is_policy]
    if pw.size and (not np.all(np.isfinite(pw)) or np.any(pw < 0)
                    or not np.allclose(pw.sum(-1), 1.0, atol=1e-6)):  # fmt: skip
        out.append("lineup_weights of policy: units must lie on the simplex")
    if not np.all(np.isnan(weights[~is_policy])):
        out.append("lineup_weights must be NaN for every unit that is not a policy:")
    out += _match_problems(lineup, weights, units, matches)
    return out


def _match_problems(lineup: np.ndarray, weights: np.ndarray, units: np.ndarray,
                    matches: np.ndarray) -> list[str]:
    """Episodes of one match must agree on its lineup and record distinct units."""
    order = np.lexsort((units, matches))
    m, u = matches[order], units[order]
    same = m[1:] == m[:-1]
    if np.any(same & (u[1:] == u[:-1])):
        i = int(m[1:][same & (u[1:] == u[:-1])][0])
        return [f"match {i} records the same unit twice"]
    first = np.r_[True, ~same]
    head = np.maximum.accumulate(np.where(first, np.arange(len(m)), 0))
    lo, wo = lineup[order], weights[order]
    differs = np.any(lo != lo[head], axis=1) | np.any(
        ~((wo == wo[head]) | (np.isnan(wo) & np.isnan(wo[head]))), axis=(1, 2))  # fmt: skip
    if np.any(differs):
        return [f"match {int(m[np.argmax(differs)])}: its episodes disagree on the lineup"]
    return []


def world(lineup: np.ndarray, units: np.ndarray, unit_teams: Sequence[str],
          players_as: str = "player") -> list[tuple[str, ...]]:
    """Per episode, who the other units were as seen from the recorded unit: a tuple of
    (``"team"`` or ``"opponent"``) + ``":"`` + token, with every player id replaced by
    ``players_as`` (a model of the world knows kinds of co-players, not their names),
    teammates first, each side sorted: two episodes of the same world give the same tuple,
    whichever unit the player had."""
    teams = np.asarray(unit_teams)
    out = []
    for row, unit in zip(lineup, units, strict=True):
        own = teams[unit]
        cells = []
        for j, token in enumerate(row):
            if j == unit:
                continue
            kind = players_as if token.startswith("player:") else str(token)
            cells.append(("0team:" if teams[j] == own else "1opponent:") + kind)
        out.append(tuple(c[1:] for c in sorted(cells)))
    return out


def simulated_lineup(env: Any, rows: np.ndarray, users: np.ndarray, bot: Any, episodes: int,
                     first_match: int = 0) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The lineup fields and metadata of a rollout's recorded episodes, ordered row by row
    (row i's ``episodes`` episodes): learner row i is ``player:<users[i]>``, every other
    unit of its slot ``bot``. Episode e of slot s is match ``first_match + s * episodes +
    e`` (the rows of one slot end their episodes together, with their arena)."""
    names, teams = unit_layout(env)
    per, k = env.agents_per_slot, len(env.subreward_names)
    slots, units = rows // per, rows % per
    token, params = describe(bot) if bot is not None else (UNKNOWN, {})
    table = np.full((env.num_slots, per), token, dtype=f"<U{max(72, len(token))}")
    table[slots, units] = np.char.add("player:", np.asarray(users).astype(str))
    env_w = getattr(env, "weights", None)
    w = np.full((env.num_slots, per, k), np.nan)
    if token.startswith("policy:") and env_w is not None:
        w[:] = np.asarray(env_w, np.float64).reshape(env.num_slots, per, k)
        w[slots, units] = np.nan
    e = np.arange(episodes)
    fields = {
        "matches": (first_match + slots[:, None] * episodes + e[None]).reshape(-1),
        "units": np.repeat(units, episodes),
        "lineup": np.repeat(table[slots], episodes, axis=0),
        "lineup_weights": np.repeat(w[slots], episodes, axis=0),
    }
    meta = {"unit_names": list(names), "unit_teams": list(teams), "bots": {}, "policies": {}}
    if token.startswith("bot:"):
        meta["bots"][token[4:]] = params
    elif token.startswith("policy:"):
        meta["policies"][token[7:]] = params
    return fields, meta


# ---- the world a model assumes ------------------------------------------------------------
@dataclass(frozen=True)
class World:
    """Who the units other than the player's are, seen from the player's unit: what a
    response model, a gradient-IRL run or any simulation assumes, and what a demonstrations
    file's lineup says. Player ids are replaced by ``player`` (a model knows kinds of
    co-players, not their names)."""

    cells: tuple[str, ...]
    """``team:<token>`` or ``opponent:<token>`` per other unit, in unit order."""
    bots: dict[str, Any] = field(default_factory=dict)
    """Parameters of the bots the cells name."""

    def summary(self) -> str:
        """e.g. ``teammates 2 x bot:heuristic; opponents 3 x bot:heuristic``."""
        parts = []
        for side, label in (("team:", "teammates"), ("opponent:", "opponents")):
            kinds = [c[len(side):] for c in self.cells if c.startswith(side)]
            if kinds:
                counts = {k: kinds.count(k) for k in dict.fromkeys(kinds)}
                parts.append(f"{label} " + ", ".join(f"{n} x {k}" for k, n in counts.items()))
        return "; ".join(parts) or "no other units"

    def to_dict(self) -> dict[str, Any]:
        return {"cells": list(self.cells), "bots": dict(self.bots)}


def world_of(unit_teams: Sequence[str], learner_unit: int, bot: Any) -> World:
    """The world of a simulation: the player on ``learner_unit`` of a slot whose units are
    in ``unit_teams`` (:func:`unit_layout`), ``bot`` on every other unit."""
    token, params = describe(bot) if bot is not None else (UNKNOWN, {})
    row = np.full(len(unit_teams), token, dtype=f"<U{max(72, len(token))}")
    row[learner_unit] = "player:0"
    (cells,) = world(row[None], np.array([learner_unit]), unit_teams)
    return World(cells, {token[4:]: params} if token.startswith("bot:") else {})


def stored_world(info: dict[str, Any], env_config: dict[str, Any]) -> World | None:
    """The world recorded in a response model's or a run's ``info`` (``world``), or, for a
    file made before worlds were recorded, the one its ``bot`` and ``learner_unit`` imply
    with that bot's default parameters; None if neither is known."""
    if isinstance(info.get("world"), dict):
        return World(tuple(info["world"]["cells"]), dict(info["world"].get("bots", {})))
    if env_config.get("env", "VectorArena") != "VectorArena":
        return World(())  # single-agent envs: nobody else plays
    name = {cls.__name__: key for key, cls in BOTS.items()}.get(str(info.get("bot")))
    if name is None:
        return None
    teams = tuple(n.split("_")[0] for n in ARENA_UNITS)
    return world_of(teams, int(info.get("learner_unit", 0)), BOTS[name]())


def check_coplayers(demos: Any, assumed: World | None, override: bool = False,
                    where: str = "the model") -> list[str]:
    """Compare the worlds of a demonstrations file's episodes with the one ``where``
    assumes. A difference raises ValueError naming both sides, unless ``override``; returns
    the notes to show the user (what could not be checked, what was overridden)."""
    if assumed is None:
        return [f"{where} does not record who played the other units; it was not checked "
                "against the demonstrations"]
    if not demos.has_lineup:
        return [f"the demonstrations (schema version 1) do not say who played the other "
                f"units; {where} assumes {assumed.summary()}"]
    meta = demos.metadata
    seen = world(demos.lineup, demos.units, meta["unit_teams"])
    kinds = {w: seen.count(w) for w in dict.fromkeys(seen)}
    notes, problems = [], []
    for cells, count in kinds.items():
        if any(c.endswith(":unknown") for c in cells):
            notes.append(f"{count} episodes do not say who played some other units; {where} "
                         f"assumes {assumed.summary()}")
        elif cells != assumed.cells:
            problems.append(f"{count} episodes with {World(cells).summary()}")
    for name, params in meta["bots"].items():
        if name in assumed.bots and assumed.bots[name] != params:
            problems.append(f"bot:{name} with parameters {params} (assumed {assumed.bots[name]})")
    if problems:
        text = (f"the demonstrations' co-players differ from those {where} assumes "
                f"({assumed.summary()}): " + "; ".join(problems))
        if not override:
            players = any(c.endswith(":player") for w in kinds for c in w)
            hint = ("; their co-players are players of the population: --match-model "
                    "simulates them as such" if players else "")
            raise ValueError(text + ". Simulate a model of their world, or override the check "
                             f"(--ignore-coplayers; the results then say so){hint}")
        notes.append("overridden: " + text)
    return notes
