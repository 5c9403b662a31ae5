"""Every mutable array of a batch of arenas, in one dataclass the rules, observations and
sub-rewards read and write."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arena.layout import NO_TARGET, E, U


@dataclass
class ArenaState:
    """Every mutable array of a batch of arenas. Shapes: A arenas, U units, E entities."""

    pos: np.ndarray  # (A, E, 2) world positions; statues fixed
    heading: np.ndarray  # (A, U) radians
    hp: np.ndarray  # (A, E)
    alive: np.ndarray  # (A, E) bool
    focus: np.ndarray  # (A, U) entity index or NO_TARGET
    cast_slot: np.ndarray  # (A, U) slot being cast or -1
    cast_target: np.ndarray  # (A, U) entity captured when the cast started
    cast_left: np.ndarray  # (A, U) game steps until the cast fires (> 0 while casting)
    winddown_left: np.ndarray  # (A, U) game steps of wind-down left
    cooldown_left: np.ndarray  # (A, U, 3) game steps until each slot is ready
    buff_target: np.ndarray  # (A, U) entity healed by this unit's running heal buff
    buff_left: np.ndarray  # (A, U) game steps the heal buff still runs
    buff_rate: np.ndarray  # (A, U) HP per game step of that buff
    stuck: np.ndarray  # (A, U) bool, moved much less than commanded last step
    t: np.ndarray  # (A,) env steps taken in the current episode
    score: np.ndarray  # (A, 2) points of each team (unit kill 4, statue kill 13)

    @classmethod
    def empty(cls, num_arenas: int) -> ArenaState:
        a = num_arenas
        return cls(
            pos=np.zeros((a, E, 2)), heading=np.zeros((a, U)), hp=np.zeros((a, E)),
            alive=np.zeros((a, E), bool), focus=np.full((a, U), NO_TARGET),
            cast_slot=np.full((a, U), -1), cast_target=np.full((a, U), NO_TARGET),
            cast_left=np.zeros((a, U)), winddown_left=np.zeros((a, U)),
            cooldown_left=np.zeros((a, U, 3)), buff_target=np.full((a, U), NO_TARGET),
            buff_left=np.zeros((a, U)), buff_rate=np.zeros((a, U)),
            stuck=np.zeros((a, U), bool), t=np.zeros(a, np.int64), score=np.zeros((a, 2)),
        )

    def copy(self) -> ArenaState:
        return ArenaState(**{k: v.copy() for k, v in self.__dict__.items()})

    def take(self, arenas: np.ndarray) -> ArenaState:
        """A copy of the arenas ``arenas`` only (in that order)."""
        return ArenaState(**{k: v[arenas] for k, v in self.__dict__.items()})
