"""Configuration of the battle arena: the numbers of the Derk game as frozen dataclasses.

Every number is Derk's, as its public package and documentation give it, unless its
docstring says it is our choice. Times are in *game steps* at
60 Hz; one environment step is ``game_steps_per_step`` (8) game steps.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

# The 15 items Derk knows, in the order of its Has<Item> observation flags (paper B.5.1).
ITEM_NAMES: tuple[str, ...] = (
    "Talons", "BloodClaws", "Cleavers", "Crimpers", "HealingGland", "VampireGland", "FrogLegs",
    "Pistol", "Magnum", "Blaster", "ParalyzingDart", "IronBubblegum", "HeliumBubblegum", "Shell",
    "Trombone",
)
# Slot order follows the paper's casting action (1 melee/arms, 2 misc, 3 heal/tail).
SLOT_NAMES: tuple[str, ...] = ("arms", "misc", "tail")


@dataclass(frozen=True)
class ItemSpec:
    """One ability: timings in game steps, range in world units, its effect on the focus."""

    name: str
    """One of ITEM_NAMES."""
    slot: int
    """0 arms, 1 misc, 2 tail (the casting actions 1, 2, 3)."""
    cast: int
    """Game steps from the order to the effect; the unit is busy meanwhile."""
    duration: int
    """Game steps the effect lasts on the target (1 = instant)."""
    winddown: int
    """Game steps the unit stays busy after the effect starts."""
    cooldown: int
    """Game steps from the start of the cast until the slot is ready again."""
    min_range: float
    """Nearest the target may be, in world units."""
    max_range: float
    """Farthest the target may be, in world units."""
    damage: float = 0.0
    """HP taken from the target (before armour) when the effect starts."""
    heal: float = 0.0
    """HP restored to the target over the whole duration."""
    lifesteal: float = 0.0
    """HP restored to the caster when the damage lands."""
    targets: str = "enemy"
    """enemy or friend: whom the ability can be cast on."""

    def __post_init__(self) -> None:
        if self.name not in ITEM_NAMES:
            raise ValueError(f"item name: expected one of {ITEM_NAMES}, got {self.name!r}")
        if self.slot not in (0, 1, 2):
            raise ValueError(f"item {self.name}: slot must be 0, 1 or 2, got {self.slot}")
        if self.targets not in ("enemy", "friend"):
            raise ValueError(f"item {self.name}: targets must be 'enemy' or 'friend'")
        if min(self.duration, self.winddown, self.cooldown) < 0 or min(self.cast,
                                                                     self.duration) < 1:
            raise ValueError(f"item {self.name}: timings must be >= 0, and cast and duration "
                             f">= 1 (the effect fires when the cast ends), got cast {self.cast},"
                             f" duration {self.duration}, winddown {self.winddown}, cooldown "
                             f"{self.cooldown}")
        if not 0 <= self.min_range < self.max_range:
            raise ValueError(f"item {self.name}: need 0 <= min_range < max_range")


# Close range is under 2 units; ranged is 1.5 to 15 units (Derk).
ITEMS: dict[str, ItemSpec] = {
    "Talons": ItemSpec("Talons", 0, 20, 1, 30, 0, 0.0, 2.0, damage=30.0),
    "Cleavers": ItemSpec("Cleavers", 0, 40, 1, 60, 0, 0.0, 2.0, damage=60.0),
    "BloodClaws": ItemSpec("BloodClaws", 0, 20, 1, 30, 0, 0.0, 2.0, damage=20.0, lifesteal=20.0),
    "Pistol": ItemSpec("Pistol", 0, 13, 1, 17, 45, 1.5, 15.0, damage=20.0),
    # Derk heals 60 HP/s for 120 game steps. Our choice: min_range 0 rather than the 1.5 of
    # other ranged items, because the paper's r_heal rewards heals at d_f < 0.072 (2.2 units).
    "HealingGland": ItemSpec(
        "HealingGland", 2, 5, 120, 30, 240, 0.0, 15.0, heal=120.0, targets="friend"
    ),
}

# Loadout: item name per slot (arms, misc, tail); None = empty slot.
PAPER_LOADOUT: tuple[str | None, str | None, str | None] = ("Talons", None, "HealingGland")
PISTOL_LOADOUT: tuple[str | None, str | None, str | None] = ("Pistol", None, "HealingGland")

# Every sub-reward the arena computes, in this order. "dmg" and "heal" are the paper's
# equations 10 and 11 read literally; "dmg_fixed" and "heal_fixed" the readings that cannot
# be gamed (arena.rewards says how each differs); the rest are Derk-style event features of
# each step. New names go at the end, so existing indices keep their meaning.
ALL_SUBREWARDS: tuple[str, ...] = (
    "dmg", "heal",
    "damage_to_units", "damage_to_statue", "hp_healed", "kills", "deaths",
    "damage_taken", "statue_damage_taken", "time_home_territory", "time_away_territory",
    "dmg_fixed", "heal_fixed",
)
DEFAULT_SUBREWARDS: tuple[str, ...] = ("damage_to_units", "hp_healed")
"""The default game's phi: damage dealt to units and HP healed, the sub-rewards the shipped
policy learned (the paper's literal pair can be gamed: arena.rewards)."""
PAPER_SUBREWARDS: tuple[str, ...] = ("dmg", "heal")
"""The paper's equations 10 and 11 read literally."""


@dataclass(frozen=True)
class ArenaConfig:
    """All parameters of the battle arena. Defaults are Derk's numbers and the paper's set-up,
    except the sub-rewards: the default game's (``DEFAULT_SUBREWARDS``), not the paper's.

    Times are in game steps at ``game_hz``; distances in world units."""

    game_steps_per_step: int = 8
    """Game steps (60 Hz) per environment step (Derk: 8)."""
    max_steps: int = 150
    """Environment steps per episode: 150 = 20 s of game time (the paper's time limit)."""
    game_hz: float = 60.0
    """Game steps per second (Derk)."""
    half_size: float = 20.0
    """Half the side of the square field: 40 x 40 world units (Derk)."""
    statue_offset: float = 13.0
    """Statues stand at (-offset, -offset) for home and (offset, offset) for away (Derk)."""
    statue_radius: float = 1.0
    """Statue footprint (our choice: Derk's is not published)."""
    unit_radius: float = 0.5
    """Unit footprint in world units."""
    spawn_distance: tuple[float, float, float] = (7.0, 8.5, 10.0)
    """Distance of the three spawn points from the own statue towards the centre (Derk: 7-10)."""
    spawn_lateral: tuple[float, float, float] = (-2.5, 0.0, 2.5)
    """Sideways offsets of the spawn points (our choice: side by side)."""
    spawn_jitter: float = 1.0
    """Uniform jitter of every spawn coordinate, +/- this (Derk)."""
    unit_hp: float = 100.0
    """Hit points of a unit (Derk)."""
    statue_hp: float = 100.0
    """Hit points of a statue (Derk)."""
    armour: float = 1.0
    """Damage taken is divided by this (Derk: 1)."""
    statue_regen_per_episode: float = 25.0
    """HP a statue regains over an episode (Derk)."""
    move_speed: float = 12.0
    """World units per second at full move (Derk)."""
    turn_rate: float = 0.15
    """Radians per game step at full rotate (Derk)."""
    focus_range: float = 30.0
    """Only targets alive, within this distance and in front of the unit can be focused (Derk)."""
    cast_arc: float = 0.7853981633974483
    """An ability needs its target within +/- this angle of the unit's facing (Derk: 45 deg)."""
    loadout: tuple[str | None, str | None, str | None] = PAPER_LOADOUT
    """Item per slot (arms, misc, tail), None for empty; the paper: Talons and HealingGland."""
    statue_kill_points: float = 13.0
    """Points a team scores for destroying the other statue (Derk)."""
    unit_kill_points: float = 4.0
    """Points a team scores for killing an enemy unit (Derk)."""
    subrewards: tuple[str, ...] = DEFAULT_SUBREWARDS
    """Which sub-rewards make up phi (and so the reward weights w), from ALL_SUBREWARDS; the
    default game's damage_to_units, hp_healed (the paper's: dmg, heal, see PAPER)."""
    action_mode: str = "discrete"
    """discrete: the paper's MultiDiscrete([5, 5, 5, 4, 8]); hybrid: Derk's own action."""
    physics_substeps: int = 2
    """pymunk steps per environment step (our choice: 2 keeps contacts stable at 12 units/s)."""
    stuck_fraction: float = 0.25
    """Derk's Stuck sense: the unit moved less than this fraction of the commanded distance."""

    def __post_init__(self) -> None:
        problems = []
        if self.game_steps_per_step < 1 or self.max_steps < 1 or self.physics_substeps < 1:
            problems.append("game_steps_per_step, max_steps and physics_substeps must be >= 1")
        if not self.half_size > self.statue_offset + self.statue_radius:
            problems.append("half_size must leave room for the statues")
        if len(self.loadout) != 3:
            problems.append(f"loadout: expected 3 slots (arms, misc, tail), got {self.loadout}")
        for slot, name in enumerate(self.loadout):
            if name is None:
                continue
            if name not in ITEMS:
                problems.append(f"loadout: unknown item {name!r}; available: {sorted(ITEMS)}")
            elif ITEMS[name].slot != slot:
                problems.append(f"loadout: {name} belongs in slot {SLOT_NAMES[ITEMS[name].slot]}")
        unknown = [s for s in self.subrewards if s not in ALL_SUBREWARDS]
        if unknown or not self.subrewards or len(set(self.subrewards)) != len(self.subrewards):
            problems.append(
                f"subrewards: expected distinct names from {ALL_SUBREWARDS}, got {self.subrewards}"
            )
        if self.action_mode not in ("discrete", "hybrid"):
            problems.append(
                f"action_mode: expected 'discrete' or 'hybrid', got {self.action_mode!r}"
            )
        if min(self.unit_hp, self.statue_hp, self.armour, self.move_speed) <= 0:
            problems.append("unit_hp, statue_hp, armour and move_speed must be positive")
        if problems:
            raise ValueError("invalid ArenaConfig: " + "; ".join(problems))

    @property
    def step_seconds(self) -> float:
        return self.game_steps_per_step / self.game_hz

    @property
    def items(self) -> tuple[ItemSpec | None, ItemSpec | None, ItemSpec | None]:
        return tuple(ITEMS[n] if n is not None else None for n in self.loadout)  # type: ignore

    def derived(self, name: str, build: Any) -> Any:
        """``build(self)``, computed once per config object and kept beside it.

        The rules look up tables derived from the config every step; hashing a frozen
        dataclass for an lru_cache costs more than the lookup should, so the value lives in
        the instance ``__dict__`` (not a field: equality, hashing and ``to_dict`` ignore it).
        """
        cache = self.__dict__
        if name not in cache:
            cache[name] = build(self)
        return cache[name]

    def replace(self, **changes: Any) -> ArenaConfig:
        """A copy with some fields changed; unknown names raise ValueError."""
        return ArenaConfig.from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ArenaConfig:
        """Build from a plain dict (e.g. JSON); an unknown key raises ValueError naming it."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown ArenaConfig key(s) {unknown}; known keys: {sorted(known)}")
        tuples = {k: tuple(v) for k, v in values.items() if isinstance(v, list)}
        return cls(**{**values, **tuples})


DEFAULT = ArenaConfig()
"""The default game, the one the shipped policy plays: the paper's set-up (Talons +
HealingGland for everyone) with sub-rewards (damage_to_units, hp_healed)."""

PAPER = ArenaConfig(subrewards=PAPER_SUBREWARDS)
"""The paper's Derk set-up: DEFAULT with the paper's literal sub-rewards (dmg, heal)."""

PRESETS: dict[str, ArenaConfig] = {
    "default": DEFAULT,
    "derk_events": DEFAULT,
    "paper": PAPER,
    "paper_fixed": ArenaConfig(subrewards=("dmg_fixed", "heal_fixed")),
    "pistol": ArenaConfig(loadout=PISTOL_LOADOUT),
    "events": ArenaConfig(subrewards=ALL_SUBREWARDS),
}
"""Named arenas: default (= derk_events) is the default game; paper the paper's literal pair;
paper_fixed its ungameable reading; pistol the default game with Pistols; events every
sub-reward."""

__all__ = [
    "ALL_SUBREWARDS", "DEFAULT", "DEFAULT_SUBREWARDS", "ITEMS", "ITEM_NAMES", "ArenaConfig",
    "ItemSpec", "PAPER", "PAPER_LOADOUT", "PAPER_SUBREWARDS", "PISTOL_LOADOUT", "PRESETS",
    "SLOT_NAMES",
]
