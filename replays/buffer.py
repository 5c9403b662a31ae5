"""One episode of one arena, buffered as numpy arrays while it is played.

:class:`EpisodeBuffer` is what the recorders fill after every step and what
``write_recording`` turns into a file. Filling it is a few row copies per step and nothing
else (the event log's text is written from the event arrays when the file is), so recording
costs a simulation loop as little as possible.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from arena.actions import HEAL_SLOT
from arena.config import ArenaConfig
from arena.layout import E, U
from arena.pettingzoo_env import AGENT_NAMES
from arena.rules import StepEvents
from arena.state import ArenaState

ENTITY_NAMES: tuple[str, ...] = (*AGENT_NAMES, "home_statue", "away_statue")


def jsonable(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as lists and numbers, mappings as dicts."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


class EpisodeBuffer:
    """The states, rewards and events of one episode of one arena, as numpy arrays.

    ``add`` is called after every env step with the state *after* the step (row ``i`` holds
    env step ``step[i]``, 1-based) and the step's events, sub-rewards (6, K), rewards (6,) and
    the weights the step was taken under (6, K). ``info`` holds the episode's properties
    (seed, episode index, policy metadata, ...), written with the recording; :attr:`events`
    is the episode's event log.
    """

    _ARRAYS = ("step", "pos", "heading", "hp", "alive", "focus", "score", "subrewards",
               "rewards", "weights", "fired", "aborted", "died", "fired_slot", "fired_target",
               "damage", "kills")

    def __init__(self, config: ArenaConfig, info: Mapping[str, Any] | None = None) -> None:
        self.config = config
        self.subreward_names = tuple(config.subrewards)
        self.info: dict[str, Any] = dict(info or {})
        self._alloc(config.max_steps)
        self.n = 0

    def _alloc(self, cap: int) -> None:
        k = len(self.subreward_names)
        self.step = np.zeros(cap, np.int64)
        self.pos = np.zeros((cap, E, 2), np.float32)
        self.heading = np.zeros((cap, U), np.float32)
        self.hp = np.zeros((cap, E), np.float32)
        self.alive = np.zeros((cap, E), bool)
        self.focus = np.zeros((cap, U), np.int16)
        self.score = np.zeros((cap, 2), np.float32)
        self.subrewards = np.zeros((cap, U, k), np.float32)
        self.rewards = np.zeros((cap, U), np.float32)
        self.weights = np.zeros((cap, U, k), np.float32)
        # The step's events, as in arena.rules.StepEvents: per unit, deaths per entity.
        self.fired = np.zeros((cap, U), bool)
        self.aborted = np.zeros((cap, U), bool)
        self.died = np.zeros((cap, E), bool)
        self.fired_slot = np.zeros((cap, U), np.int8)
        self.fired_target = np.zeros((cap, U), np.int8)
        self.damage = np.zeros((cap, U), np.float32)  # to units and statues
        self.kills = np.zeros((cap, U), np.float32)

    def _grow(self) -> None:
        old = {k: getattr(self, k) for k in self._ARRAYS}
        self._alloc(2 * len(self.step))
        for k, v in old.items():
            getattr(self, k)[: len(v)] = v

    def clear(self, info: Mapping[str, Any] | None = None) -> None:
        """Start over (arrays are reused, so recording many episodes allocates nothing)."""
        self.n = 0
        self.info = dict(info or {})
        for flags in (self.fired, self.aborted, self.died):  # add() writes only event rows
            flags[:] = False

    def add(self, state: ArenaState, arena: int, events: StepEvents | None,
            subrewards: np.ndarray, rewards: np.ndarray, weights: np.ndarray) -> None:
        """Append the state of ``arena`` after a step, and what happened in that step."""
        if self.n == len(self.step):
            self._grow()
        i, a = self.n, arena
        self.step[i] = state.t[a]
        self.pos[i] = state.pos[a]
        self.heading[i] = state.heading[a]
        self.hp[i] = state.hp[a]
        self.alive[i] = state.alive[a]
        self.focus[i] = state.focus[a]
        self.score[i] = state.score[a]
        self.subrewards[i] = subrewards
        self.rewards[i] = rewards
        self.weights[i] = weights
        if events is not None and (events.fired[a].any() or events.aborted[a].any()
                                   or events.died[a].any()):
            self.fired[i] = events.fired[a]
            self.aborted[i] = events.aborted[a]
            self.died[i] = events.died[a]
            self.fired_slot[i] = events.fired_slot[a]
            self.fired_target[i] = events.fired_target[a]
            self.damage[i] = events.damage_dealt[a]
            self.kills[i] = events.kills[a]
        self.n += 1

    @property
    def events(self) -> list[tuple[int, str, str]]:
        """The event log, (step, level, text) in order: one line per attack, heal, aborted
        cast, kill and death."""
        n, names, out = self.n, ENTITY_NAMES, []
        rows = np.flatnonzero(self.fired[:n].any(1) | self.aborted[:n].any(1)
                              | self.died[:n].any(1))
        for i in rows.tolist():
            step = int(self.step[i])
            fired = np.flatnonzero(self.fired[i]).tolist()
            for u in fired:
                slot, target = int(self.fired_slot[i, u]), int(self.fired_target[i, u])
                who, whom = names[u], names[target] if target >= 0 else "nobody"
                if slot == HEAL_SLOT:
                    out.append((step, "INFO", f"HEAL {who} heals {whom}"))
                else:
                    out.append((step, "INFO", f"ATTACK {who} hits {whom} for "
                                              f"{float(self.damage[i, u]):.0f} HP"))
            for u in np.flatnonzero(self.aborted[i]).tolist():
                out.append((step, "DEBUG", f"ABORT {names[u]}'s cast was aborted"))
            for e in np.flatnonzero(self.died[i]).tolist():
                killers = [names[u] for u in fired
                           if self.fired_target[i, u] == e and self.kills[i, u] > 0]
                if killers:
                    out.append((step, "WARN", f"KILL {' and '.join(killers)} killed "
                                              f"{names[e]}"))
                out.append((step, "WARN", f"DEATH {names[e]} died"))
        return out

    def outcome(self) -> str:
        """'home', 'away' or 'tie', by the final score."""
        if self.n == 0:
            return "tie"
        home, away = self.score[self.n - 1]
        return "home" if home > away else "away" if away > home else "tie"

    def to_bytes(self) -> bytes:
        """The episode as one blob for the writer process: a JSON header (config, info, and
        each array's dtype and shape) and the arrays' raw bytes. Plain data: nothing in it
        needs unpickling."""
        arrays = [np.ascontiguousarray(getattr(self, k)[:self.n]) for k in self._ARRAYS]
        meta = {"config": self.config.to_dict(), "info": jsonable(self.info), "n": self.n,
                "arrays": [[a.dtype.str, a.shape] for a in arrays]}
        header = json.dumps(meta, default=str).encode()
        return b"".join([len(header).to_bytes(8, "little"), header, *(a.data for a in arrays)])

    @classmethod
    def from_bytes(cls, blob: bytes) -> EpisodeBuffer:
        """The inverse of :meth:`to_bytes`."""
        size = int.from_bytes(blob[:8], "little")
        meta = json.loads(blob[8:8 + size])
        buf = cls(ArenaConfig.from_dict(meta["config"]), meta["info"])
        n = int(meta["n"])
        while len(buf.step) < n:
            buf._grow()
        offset = 8 + size
        for k, (dtype, shape) in zip(cls._ARRAYS, meta["arrays"], strict=True):
            count = int(np.prod(shape))
            data = np.frombuffer(blob, np.dtype(dtype), count, offset)
            getattr(buf, k)[:n] = data.reshape(shape)
            offset += data.nbytes
        if offset != len(blob):
            raise ValueError(f"EpisodeBuffer.from_bytes: {len(blob) - offset} bytes left over")
        buf.n = n
        return buf
