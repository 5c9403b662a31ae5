"""Who the learner plays against: frozen copies of itself, refreshed on a schedule.

Section 4.2.2: one learner unit per arena; the other five units are driven by a frozen copy
of the learner, copied from it every 20 updates, which samples its own weights every episode
(the trainer hands each bot row its own w). Two options beyond the paper: a pool of past
snapshots (each arena's bots play one snapshot drawn at every refresh), and parameter sharing,
where all six units are learners and no opponent is needed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch

from arena.layout import U
from selfplay.bots import FrozenPolicy

MODES = ("frozen", "pool", "shared")


@dataclass(frozen=True)
class SelfPlayConfig:
    """How self-play is arranged. Defaults follow Section 4.2.2 of the paper."""

    mode: str = "frozen"
    """frozen (the paper), pool of past snapshots, or shared (all learn)."""
    refresh_every: int = 20
    """Updates between copies of the learner into the bots (paper: 20)."""
    pool_size: int = 5
    """Snapshots kept in "pool" mode."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.refresh_every < 1 or self.pool_size < 1:
            raise ValueError("refresh_every and pool_size must be >= 1")


def learner_rows(num_arenas: int, mode: str) -> np.ndarray:
    """Rows the learner controls: every unit when sharing, else one unit per arena.

    The learner's unit rotates over the six slots from arena to arena, so it plays both teams
    and every teammate order (observations are mirrored for the away team anyway).
    """
    if mode == "shared":
        return np.arange(num_arenas * U)
    return np.arange(num_arenas) * U + np.arange(num_arenas) % U


class SelfPlayOpponent:
    """The bots' policy ``(obs, w, mask) -> actions`` for the non-learner rows of a batch.

    Rows arrive in the trainer's order (sorted opponent rows), so the arena of each row is
    known; in pool mode each arena's bots use the snapshot assigned to that arena.
    """

    def __init__(self, learner: torch.nn.Module, num_arenas: int, config: SelfPlayConfig,
                 seed: int = 0) -> None:
        self.config = config
        self.num_arenas = num_arenas
        self.rng = np.random.default_rng(seed)
        self.snapshots = [FrozenPolicy(learner, seed=seed)]
        self.assignment = np.zeros(num_arenas, np.int64)
        rows = np.setdiff1d(np.arange(num_arenas * U), learner_rows(num_arenas, config.mode))
        self.arena_of_row = rows // U
        self.refreshes = 0

    def maybe_refresh(self, learner: torch.nn.Module, update: int) -> bool:
        """Copy the learner in after every ``refresh_every``-th update; True if it did."""
        if update == 0 or update % self.config.refresh_every:
            return False
        if self.config.mode == "pool":
            if len(self.snapshots) < self.config.pool_size:
                self.snapshots.append(FrozenPolicy(learner, seed=int(self.rng.integers(2**31))))
            else:  # the oldest snapshot makes room for the newest
                self.snapshots.append(self.snapshots.pop(0))
                self.snapshots[-1].refresh(learner)
            self.assignment = self.rng.integers(0, len(self.snapshots), self.num_arenas)
        else:
            self.snapshots[0].refresh(learner)
        self.refreshes += 1
        return True

    def __call__(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None
                 ) -> np.ndarray:
        if len(self.snapshots) == 1:
            return self.snapshots[0](obs, w, mask)
        which = self.assignment[self.arena_of_row]
        out = np.empty((len(obs), 5), np.int64)
        for s in np.unique(which):
            rows = which == s
            out[rows] = self.snapshots[s](obs[rows], w[rows], None if mask is None else mask[rows])
        return out

    def state_dict(self) -> dict:
        return {
            "snapshots": [s.module.state_dict() for s in self.snapshots],
            "generators": [s.generator.get_state() for s in self.snapshots],
            "assignment": torch.from_numpy(self.assignment.copy()),
            "rng": json.dumps(self.rng.bit_generator.state),
            "refreshes": self.refreshes,
        }

    def load_state_dict(self, state: dict, learner: torch.nn.Module) -> None:
        self.snapshots = []
        for params, gen in zip(state["snapshots"], state["generators"], strict=True):
            snap = FrozenPolicy(learner)
            snap.module.load_state_dict(params)
            snap.generator.set_state(gen)
            self.snapshots.append(snap)
        self.assignment = state["assignment"].numpy().astype(np.int64)
        self.rng.bit_generator.state = json.loads(state["rng"])
        self.refreshes = int(state["refreshes"])

