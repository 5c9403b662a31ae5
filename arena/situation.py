"""What the rules derive from the state at one moment, computed once per step and shared.

The reward, the casts, the movement, the observation and the action mask of a step all read
the same derived quantities of the state they start from: the geometry of every unit against
every entity, which targets each unit can focus, who is free to act and which slots are
ready, and where each unit's focus is. :class:`Situation` holds them. The engine builds one
at the end of every step (and after every reset) and the next step reads it, because nothing
changes the state in between except the focus choice, after which :meth:`Situation.refocus`
updates what depends on the focus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arena.config import ArenaConfig
from arena.layout import Geometry, geometry
from arena.rules import focusable, free_to_act, slot_ready
from arena.state import ArenaState


@dataclass
class Situation:
    """The derived quantities of one state (shapes: A arenas, U units, E entities)."""

    geo: Geometry
    """Distances, bearings and directions of every entity as each unit sees it."""
    can_focus: np.ndarray
    """(A, U, 1 + E) bool: column 1 + e, whether the unit can focus entity e."""
    free: np.ndarray
    """(A, U) bool: alive and neither casting nor winding down."""
    ready: np.ndarray
    """(A, U, 3) bool: the slot holds an item, is off cooldown and the unit is free."""
    at_focus: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    """``geo.at(state.focus)``: distance, bearing and direction (x, y) of each unit's focus."""
    facing: tuple[np.ndarray, np.ndarray]
    """Cosines and sines of the units' headings."""

    @classmethod
    def of(cls, state: ArenaState, config: ArenaConfig, geo: Geometry, can_focus: np.ndarray,
           facing: tuple[np.ndarray, np.ndarray] | None = None) -> Situation:
        """The situation of ``state`` (``facing``: the headings' cosines and sines, when the
        step that produced the state has them already)."""
        free = free_to_act(state)
        if facing is None:
            facing = np.cos(state.heading), np.sin(state.heading)
        return cls(geo, can_focus, free, slot_ready(state, config, free), geo.at(state.focus),
                   facing)

    @classmethod
    def of_state(cls, state: ArenaState, config: ArenaConfig) -> Situation:
        """The situation of ``state`` from scratch (e.g. after editing it by hand)."""
        geo = geometry(state)
        return cls.of(state, config, geo, focusable(state, geo, config))

    def put(self, arenas: np.ndarray, part: Situation) -> None:
        """Write ``part``, the situation of the arenas ``arenas`` alone, into this one. Every
        quantity is per arena, so it is what recomputing the whole batch would give."""
        self.geo.rel[:, arenas] = part.geo.rel
        for name in ("can_focus", "free", "ready"):
            getattr(self, name)[arenas] = getattr(part, name)
        for mine, theirs in zip((*self.at_focus, *self.facing), (*part.at_focus, *part.facing),
                                strict=True):  # fmt: skip
            mine[arenas] = theirs

    def refocus(self, state: ArenaState) -> None:
        """The units chose new foci: update where each unit's focus is."""
        self.at_focus = self.geo.at(state.focus)
