"""Mixed match logs: some units of a match are bots, the others players of the population.

A studio's log fills empty seats with bots, so a player's world is not the same in every
episode: two teammates who are players, or one player and one bot, against any mix of
opponents. :class:`MixedWorlds` reads those worlds from a schema-v2 lineup (one world
class per number of bot teammates and bot opponents) and says where the bots sit in the
episodes a match model simulates: every class gets an even share of the design's episodes,
so a rare world is simulated as often as a common one. Every player is then compared with
the model's episodes of their own worlds, in their own proportions
(:func:`world_mixture`), not with the log's average world.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.lineup import describe
from irl.response.model import ResponseModel
from irl.seeds import SeedTag
from irl.trajectories import BotPolicy, Trajectories
from selfplay.bots import BOTS

__all__ = ["OTHERS", "TEAMMATES", "UNITS", "MixedWorlds", "infer_per_player",
           "largest_remainders", "other_units", "world_mixture"]

UNITS = 6
TEAMMATES = np.array([[1, 2], [0, 2], [0, 1], [4, 5], [3, 5], [3, 4]])
"""The two teammates of every unit of an arena match."""
OTHERS = np.concatenate([TEAMMATES, np.array([[3, 4, 5]] * 3 + [[0, 1, 2]] * 3)], axis=1)
"""The other five units seen from every unit: its two teammates, then the three opponents."""


def other_units(units: int) -> np.ndarray:
    """(U, U - 1) the other units seen from every unit: :data:`OTHERS` in the arena (two
    teammates, then three opponents), else the others in index order."""
    if units == UNITS:
        return OTHERS
    every = np.arange(units)
    return np.stack([np.delete(every, u) for u in range(units)]).reshape(units, units - 1)


def coplayer_tokens(demos: Trajectories) -> np.ndarray:
    """(E, U - 1) the lineup tokens of every episode's other units, in :func:`other_units`
    order."""
    e = np.arange(demos.num_episodes)[:, None]
    return demos.lineup[e, other_units(demos.lineup.shape[1])[demos.units]]


@dataclass(frozen=True)
class MixedWorlds:
    """The worlds of a log whose co-players are players and one kind of bot."""

    bot_name: str
    bot_params: dict[str, Any]
    classes: np.ndarray
    """(C, 2) every world class: bot teammates (0-2), bot opponents (0-3)."""
    episode_class: np.ndarray
    """(E,) the class of every episode of the log."""

    @classmethod
    def of(cls, demos: Trajectories) -> MixedWorlds | None:
        """The log's worlds; None if every co-player is a player. ValueError for co-players
        a match model cannot play: policies, unknown units or two kinds of bot."""
        tokens = coplayer_tokens(demos)
        player = np.char.startswith(tokens, "player:")
        kinds = sorted(set(np.unique(tokens[~player]).tolist()))
        if not kinds:
            return None
        if demos.lineup.shape[1] != UNITS:
            raise ValueError(f"the log's co-players include {kinds}: a match model of a game "
                             "other than the arena plays players only")
        if len(kinds) > 1 or not kinds[0].startswith("bot:") or kinds[0][4:] not in BOTS:
            raise ValueError(f"the log's co-players include {kinds}: a match model plays "
                             f"players and one kind of bot ({', '.join(BOTS)}); for unknown "
                             "co-players use the co-player library (irl.coplayers)")
        name = kinds[0][4:]
        params = dict(demos.metadata.get("bots", {}).get(name, {}))
        default = describe(BOTS[name]())[1]  # the parameters a default bot records
        if params != default:
            raise ValueError(f"bot:{name} in the log has parameters {params}; the match model "
                             f"plays the default one ({default})")
        counts = np.stack([(~player[:, :2]).sum(axis=1), (~player[:, 2:]).sum(axis=1)], axis=1)
        classes, episode_class = np.unique(counts, axis=0, return_inverse=True)
        return cls(name, params, classes, episode_class.reshape(-1))

    @property
    def bot(self) -> BotPolicy:
        return BOTS[self.bot_name]()

    def describe(self) -> list[str]:
        return [f"{t} bot teammates, {o} bot opponents" for t, o in self.classes]

    def bot_seats(self, episode: np.ndarray, focal: np.ndarray, seed: int) -> np.ndarray:
        """(J, 6) which units are the bot in design job j (episode index ``episode[j]``, the
        player on unit ``focal[j]``): class ``episode % C``'s counts, at seats drawn once per
        episode index, so every design point plays the same worlds."""
        rng = np.random.default_rng(np.random.SeedSequence(
            seed, spawn_key=(SeedTag.COPLAYER_WEIGHTS, 2)))  # fmt: skip
        keys = rng.random((int(episode.max()) + 1, 5))[episode]
        t, o = self.classes[episode % len(self.classes)].T
        rank_t = np.argsort(np.argsort(keys[:, :2], axis=1), axis=1)
        rank_o = np.argsort(np.argsort(keys[:, 2:], axis=1), axis=1)
        rel = np.concatenate([rank_t < t[:, None], rank_o < o[:, None]], axis=1)
        seats = np.zeros((len(episode), UNITS), bool)
        np.put_along_axis(seats, OTHERS[focal], rel, axis=1)
        return seats

    def shares(self, demos: Trajectories, players: np.ndarray) -> np.ndarray:
        """(P, C) every player's share of their episodes in each class."""
        order = np.argsort(players, kind="stable")
        row = order[np.searchsorted(players[order], demos.users)]
        out = np.zeros((len(players), len(self.classes)))
        np.add.at(out, (row, self.episode_class), 1.0)
        return out / out.sum(axis=1, keepdims=True)


def world_mixture(model: ResponseModel, worlds: MixedWorlds, share: np.ndarray
                  ) -> ResponseModel:
    """The model of a player whose episodes fall in each world class with ``share`` (C,):
    at every design point, the model's episodes of each class (episode e is class e % C) in
    proportion (largest remainders; a class with fewer episodes than its share is cycled)."""
    n, c = model.episodes, len(worlds.classes)
    count = largest_remainders(share, n)
    labels = np.arange(n) % c
    idx = np.concatenate([np.flatnonzero(labels == j)[np.arange(count[j])
                                                      % max(1, (labels == j).sum())]
                          for j in range(c)])  # fmt: skip
    return replace(model, returns=model.returns[:, idx],
                   info={**model.info, "world_share": np.round(share, 6).tolist()})


def largest_remainders(share: np.ndarray, n: int) -> np.ndarray:
    raw = np.asarray(share, np.float64) * n
    count = np.floor(raw).astype(int)
    count[np.argsort(count - raw, kind="stable")[: n - count.sum()]] += 1
    return count


def infer_per_player(demos: Trajectories, players: np.ndarray, share: np.ndarray,
                     make_model: Callable[[np.ndarray], ResponseModel],
                     config: AmortisedConfig, episodes: int,
                     extra_error: np.ndarray | None = None) -> Posterior:
    """Every player's posterior against ``make_model(share[i])`` (with ``extra_error[i]``
    (D, D) added to its model error, if given); players whose shares round to the same
    episode counts (of ``episodes``) and who share the extra error share one estimator."""
    key = np.round(share * episodes).astype(int)
    parts, cache = [], {}
    for i, u in enumerate(players):
        extra = None if extra_error is None else extra_error[i]
        k = (tuple(key[i]), None if extra is None else extra.tobytes())
        if k not in cache:
            cache[k] = AmortisedEstimator(make_model(share[i]), config, extra_error=extra)
        parts.append(cache[k].infer_demos(demos, [int(u)]))
    return _joined(parts)


def _joined(parts: Sequence[Posterior]) -> Posterior:
    return replace(Posterior.concat(parts), levels=parts[0].levels,
                   subreward_names=parts[0].subreward_names)
