"""The options of ``python -m irl.record``, declared once as a frozen dataclass (every field
is one command-line option through :func:`arena.cli.add_dataclass_arguments`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from arena.cli import option, positive_int
from irl.shipped import DEFAULT_POLICY
from selfplay.bots import BOTS

__all__ = ["RecordOptions"]


def _vector(text: str, what: str) -> tuple[float, ...]:
    try:
        w = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{what} {text!r}: expected comma-separated numbers, e.g. 0.8,0.2"
                         ) from None
    if not all(math.isfinite(x) and x >= 0 for x in w) or abs(sum(w) - 1.0) > 1e-6:
        raise ValueError(f"{what} {text!r}: expected non-negative weights summing to 1")
    return w


@dataclass(frozen=True)
class RecordOptions:
    """One run of ``python -m irl.record``: simulated players -> a demonstrations file."""

    out: str
    """Demonstrations file to write (.npz; finished matches stream to OUT.parts/ meanwhile)."""
    weights: tuple[str, ...] = field(metadata=option(nargs="+", metavar="W"))
    """Every simulated player's reward weights, one comma-separated vector per player, e.g.
    --weights 0.8,0.2 0.3,0.7 (two players; the order of the policy's sub-rewards)."""
    policy: str = str(DEFAULT_POLICY)
    """Contextual policy checkpoint the players play (default: the shipped policy); the
    game recorded is the one it was trained in."""
    episodes: int = 16
    """Episodes per player."""
    units: tuple[str, ...] = field(default=(), metadata=option(nargs="+", metavar="UNIT"))
    """Units the players play and that are recorded, e.g. --units home_0 home_1 (default:
    the first unit, home_0); seats are filled by the players in turn."""
    bot: str = field(default="heuristic", metadata=option(choices=tuple(sorted(BOTS))))
    """Bot on every unit not recorded (the arena; the lineup names it with its parameters)."""
    co_policy: str | None = None
    """A contextual policy checkpoint on every unit not recorded instead of the bot (it
    must play the same game); the lineup names it by sha256 with its weights."""
    co_weights: str | None = None
    """The co-policy's weights (default: uniform)."""
    user_ids: tuple[int, ...] = field(default=(), metadata=option(nargs="+", metavar="ID"))
    """Player id of each --weights vector (default: 0, 1, ...)."""
    user_names: tuple[str, ...] = field(default=(), metadata=option(nargs="+",
                                                                    metavar="NAME"))
    """Name of each player (default: the id)."""
    seed: int = 0
    """Root seed: match m is seeded by (seed, m) alone, whatever --max-slots is."""
    deterministic: bool = False
    """Players take the policy's most likely action instead of sampling."""
    max_slots: int = 64
    """Matches played side by side in one batched rollout (bounds memory)."""
    threads: int = 1
    """Torch CPU threads."""
    no_progress: bool = False
    """Hide the progress bar."""

    def __post_init__(self) -> None:
        for name in ("episodes", "max_slots", "threads"):
            positive_int("RecordOptions", name, getattr(self, name))
        self.weight_vectors()
        self.co_weight_vector()
        for name in ("user_ids", "user_names"):
            given = getattr(self, name)
            if given and len(given) != len(self.weights):
                raise ValueError(f"--{name.replace('_', '-')}: {len(given)} given for "
                                 f"{len(self.weights)} players (--weights)")
        if len(set(self.units)) != len(self.units):
            raise ValueError(f"--units lists a unit twice: {list(self.units)}")

    def weight_vectors(self) -> tuple[tuple[float, ...], ...]:
        """The players' w, checked to be on the simplex (their length is checked against
        the policy's sub-rewards once it is loaded)."""
        vectors = tuple(_vector(w, "--weights") for w in self.weights)
        if len({len(v) for v in vectors}) > 1:
            raise ValueError(f"--weights: vectors of different lengths {list(self.weights)}")
        return vectors

    def co_weight_vector(self) -> tuple[float, ...] | None:
        return None if self.co_weights is None else _vector(self.co_weights, "--co-weights")
