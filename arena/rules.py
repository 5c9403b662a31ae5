"""The game rules of the battle arena, vectorised over every arena and unit at once.

State lives in :class:`ArenaState` as arrays over (arena, unit) or (arena, entity), where the
8 entities of an arena are its 6 units (0-2 home team, 3-5 away team) and the two statues
(6 home, 7 away). Time inside an environment step is counted in game steps; one env step
advances ``G = config.game_steps_per_step`` of them at once, carrying the remainder of a timer
that runs out mid-step into the next phase so that average timings match Derk's.

Ability life cycle (times from ``ItemSpec``): the order starts a cast (the unit is busy, the
slot's cooldown starts); ``cast`` game steps later the effect fires on the target captured at
the start; the unit then stays busy for ``winddown`` game steps. Damage lands at once; a heal
runs as a buff on the target for ``duration`` game steps. A cast whose target dies or leaves
the item's range before it fires is aborted.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from arena.config import ArenaConfig
from arena.layout import (
    FOCUS_IS_ENEMY,
    FOCUS_IS_NOT_ENEMY,
    FOCUS_ROW,
    NO_TARGET,
    NOT_SELF,
    OBS_ENTITIES,
    TEAM_OF_ENTITY,
    E,
    Geometry,
    U,
    arena_base,
    focus_base,
    geometry,
    pick,
    unit_base,
    wrap_angle,
)
from arena.state import ArenaState

# Re-exported: the layout is part of what the rules module describes.
__all__ = [
    "E", "NO_TARGET", "OBS_ENTITIES", "TEAM_OF_ENTITY", "U", "ArenaState", "Geometry",
    "SlotTable", "StepEvents", "castable", "drop_casts", "focusable", "free_to_act", "geometry",
    "hp_max", "movement", "resolve", "slot_ready", "slot_table", "start_casts", "update_focus",
]


def focusable(state: ArenaState, geo: Geometry, config: ArenaConfig) -> np.ndarray:
    """(A, U, 1 + E) bool: column ``1 + e`` says whether unit u can focus entity e (both are
    alive, e is within focus range and in the front half-plane, and is not u itself); column
    0, for NO_TARGET, is False, so ``focus + 1`` reads any focus in one gather."""
    ok = state.alive[:, None, :] & (geo.dist <= config.focus_range)
    ok &= np.abs(geo.bearing) < np.pi / 2
    ok &= NOT_SELF
    ok &= state.alive[:, :U, None]
    table = np.zeros(ok.shape[:2] + (1 + E,), bool)
    table[:, :, 1:] = ok
    return table


# Entity targeted by each focus choice of each unit; choice 0 ("keep") reads a placeholder.
_FOCUS_OF_CHOICE = np.concatenate([np.full((U, 1), NO_TARGET), OBS_ENTITIES], axis=1)
_CHOICE_ROW_OFFSET = (np.arange(U) * _FOCUS_OF_CHOICE.shape[1])[None, :]


def update_focus(state: ArenaState, can_focus: np.ndarray, choice: np.ndarray | None) -> None:
    """Take the chosen focus (choice 1..7; 0 keeps), then drop every focus that is invalid
    (and every dead unit's). ``can_focus`` is ``focusable(...)`` of the current state."""
    if choice is not None:
        wanted = _FOCUS_OF_CHOICE.reshape(-1)[_CHOICE_ROW_OFFSET + choice]
        state.focus = np.where(choice > 0, wanted, state.focus)
    valid = can_focus.reshape(-1)[focus_base(state.focus.shape[0]) + state.focus]
    state.focus = np.where(valid, state.focus, NO_TARGET)


def hp_max(config: ArenaConfig) -> np.ndarray:
    """(E,) the full HP of each entity: units, then the two statues."""
    return config.derived("hp_max", lambda c: np.array([c.unit_hp] * U + [c.statue_hp] * 2,
                                                       dtype=np.float64))


def free_to_act(state: ArenaState) -> np.ndarray:
    """(A, U) bool: alive and neither casting nor winding down."""
    free = state.cast_left <= 0
    free &= state.winddown_left <= 0
    free &= state.alive[:, :U]
    return free


def slot_ready(state: ArenaState, config: ArenaConfig, free: np.ndarray) -> np.ndarray:
    """(A, U, 3) bool: the slot holds an item, is off cooldown and the unit is free to act
    (``free``: ``free_to_act(state)``)."""
    ready = state.cooldown_left <= 0
    ready &= slot_table(config).has_item[1:]
    ready &= free[:, :, None]
    return ready


@dataclass(frozen=True)
class SlotTable:
    """Item parameters as arrays indexed by casting choice (0 none, 1-3 the slots), so the
    rules gather them for every unit in one indexing operation instead of a loop per item."""

    has_item: np.ndarray
    cast: np.ndarray
    winddown: np.ndarray
    cooldown: np.ndarray
    min_range: np.ndarray
    max_range: np.ndarray
    damage: np.ndarray  # after armour
    heal_rate: np.ndarray  # HP per game step
    duration: np.ndarray
    lifesteal: np.ndarray
    on_enemy: np.ndarray
    # Rules a loadout may not need at all (the paper's has no minimum range, no lifesteal).
    any_min_range: bool
    any_lifesteal: bool


def slot_table(config: ArenaConfig) -> SlotTable:
    return config.derived("slot_table", _build_slot_table)


def _build_slot_table(config: ArenaConfig) -> SlotTable:
    cols: dict[str, list] = {f.name: [0] for f in dataclasses.fields(SlotTable)
                             if f.name not in ("any_min_range", "any_lifesteal")}
    cols["has_item"] = [False]
    cols["on_enemy"] = [False]
    for item in config.items:
        present = item is not None
        cols["has_item"].append(present)
        cols["cast"].append(item.cast if present else 0)
        cols["winddown"].append(item.winddown if present else 0)
        cols["cooldown"].append(item.cooldown if present else 0)
        cols["min_range"].append(item.min_range if present else 0.0)
        cols["max_range"].append(item.max_range if present else 0.0)
        cols["damage"].append(item.damage / config.armour if present else 0.0)
        cols["heal_rate"].append(item.heal / item.duration if present else 0.0)
        cols["duration"].append(item.duration if present else 0)
        cols["lifesteal"].append(item.lifesteal if present else 0.0)
        cols["on_enemy"].append(present and item.targets == "enemy")
    arrays = {k: np.array(v, dtype=bool if k in ("has_item", "on_enemy") else float)
              for k, v in cols.items()}
    return SlotTable(**arrays, any_min_range=bool(arrays["min_range"].any()),
                     any_lifesteal=bool(arrays["lifesteal"].any()))


def castable(state: ArenaState, config: ArenaConfig, slot_choice: np.ndarray,
             ready: np.ndarray, at_focus: tuple) -> np.ndarray:
    """(A, U) bool: the ordered cast (slot_choice 1..3, 0 none) can start now: the slot is
    ready, the focus is a target of the item's kind, in range and within the cast arc.

    ``ready`` is ``slot_ready`` and ``at_focus`` ``geo.at(state.focus)`` of this state. The
    one test of the rules for a cast; :func:`start_casts` and the sub-rewards that pay for a
    started cast both use it."""
    tbl = slot_table(config)
    a = slot_choice.shape[0]
    ordered = slot_choice > 0
    if not ordered.any():
        return ordered
    slot = np.maximum(slot_choice - 1, 0)
    go = ordered & ready.reshape(-1)[unit_base(a, 3) + slot]
    focus = FOCUS_ROW + state.focus  # into the FOCUS_IS_* tables; no focus reads False
    go &= np.where(tbl.on_enemy[slot_choice], FOCUS_IS_ENEMY[focus], FOCUS_IS_NOT_ENEMY[focus])
    d_focus = at_focus[0]
    go &= d_focus <= tbl.max_range[slot_choice]
    if tbl.any_min_range:  # distances are >= 0, so a zero minimum holds everywhere
        go &= d_focus >= tbl.min_range[slot_choice]
    go &= np.abs(at_focus[1]) <= config.cast_arc
    return go


def start_casts(state: ArenaState, config: ArenaConfig, slot_choice: np.ndarray,
                ready: np.ndarray, at_focus: tuple) -> np.ndarray:
    """Start the ordered casts that :func:`castable` allows; return them, (A, U) bool."""
    go = castable(state, config, slot_choice, ready, at_focus)
    if go.any():
        tbl = slot_table(config)
        slot = np.maximum(slot_choice - 1, 0)
        slot_index = unit_base(slot_choice.shape[0], 3) + slot  # into the (A, U, 3) slots
        state.cast_slot = np.where(go, slot, state.cast_slot)
        state.cast_target = np.where(go, state.focus, state.cast_target)
        state.cast_left = np.where(go, tbl.cast[slot_choice], state.cast_left)
        np.put(state.cooldown_left, slot_index[go], tbl.cooldown[slot_choice[go]])
    return go


def movement(state: ArenaState, config: ArenaConfig, move: np.ndarray, rotate: np.ndarray,
             chase: np.ndarray, at_focus: tuple, can_act: np.ndarray
             ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Turn units; return their velocities (A, U, 2) for this env step and the cosines and
    sines of their new headings (each (A, U), which the observation reuses).

    Chase-focus blends the commanded move/turn with going straight for the focus; it does
    nothing without a focus. Busy and dead units stand still. ``at_focus`` is
    ``geo.at(state.focus)``, ``can_act`` who is free to act once this step's casts started.
    """
    g = config.game_steps_per_step
    max_turn = config.turn_rate * g
    d_focus, to_focus, dx_focus, dy_focus = at_focus
    c = np.where(state.focus != NO_TARGET, chase, 0.0)
    own = 1 - c  # the share of the commanded move and turn
    turn = own * rotate * max_turn + c * np.minimum(np.maximum(to_focus, -max_turn), max_turn)
    turn = np.where(can_act, turn, 0.0)
    state.heading = wrap_angle(state.heading + turn)
    # Chasing stops at contact instead of pushing into the target every step.
    radius = np.where(state.focus >= U, config.statue_radius, config.unit_radius)
    gap = d_focus - config.unit_radius - radius
    chase_speed = np.minimum(np.maximum(gap / config.step_seconds, 0.0), config.move_speed)
    chase_speed *= c
    speed = own * move * config.move_speed
    vel = np.empty(state.heading.shape + (2,))
    cos_h, sin_h = np.cos(state.heading), np.sin(state.heading)
    vel[..., 0] = speed * cos_h + chase_speed * dx_focus
    vel[..., 1] = speed * sin_h + chase_speed * dy_focus
    vel *= can_act[..., None]
    return vel, (cos_h, sin_h)


@dataclass
class StepEvents:
    """What happened in one env step, per acting unit (A, U) unless noted."""

    fired: np.ndarray  # bool: an ability's effect started this step
    fired_slot: np.ndarray  # slot of that ability (-1 where none)
    fired_target: np.ndarray  # entity it hit or healed
    aborted: np.ndarray  # bool: a cast was aborted (target dead or out of range)
    damage_dealt: np.ndarray  # HP taken from enemies (units or statue), after armour, no overkill
    hp_healed: np.ndarray  # HP restored to friends and the own statue (over-healing excluded)
    kills: np.ndarray  # enemy units and statue destroyed (shared by all who hit it that step)
    died: np.ndarray  # (A, E) bool: entity reached 0 HP this step
    damage_taken: np.ndarray  # (A, E) HP lost

    @property
    def damage_to_units(self) -> np.ndarray:
        """HP taken from enemy units (``damage_dealt`` where the target is a unit)."""
        return np.where(self.fired_target >= U, 0.0, self.damage_dealt)

    @property
    def damage_to_statue(self) -> np.ndarray:
        """HP taken from the enemy statue."""
        return np.where(self.fired_target >= U, self.damage_dealt, 0.0)


_TINY = np.finfo(np.float64).tiny


def _credit(amount: np.ndarray, target: np.ndarray, capacity: np.ndarray) -> tuple:
    """Apply per-unit requests ``amount`` (A, U) on entities ``target`` with room ``capacity``
    (A, E). Returns (applied per entity (A, E), credited per unit (A, U)); requests that
    exceed the room are scaled down in proportion so nothing is counted twice."""
    a = amount.shape[0]
    if not amount.any():
        return np.zeros((a, E)), np.zeros((a, U))
    flat = (arena_base(a, E) + np.maximum(target, 0)).ravel()
    total = np.bincount(flat, weights=amount.ravel(), minlength=a * E).reshape(a, E)
    if (total <= capacity).all():  # the usual case: everything fits, nothing to scale
        return total, amount
    applied = np.minimum(total, capacity)
    # Where nothing is requested, applied is 0 too: dividing by the smallest normal float
    # gives the 0 a masked division would, at half the cost (requests are never subnormal).
    scale = applied / np.maximum(total, _TINY)
    credited = amount * scale.reshape(-1)[flat].reshape(a, U)
    return applied, credited


def drop_casts(state: ArenaState, units: np.ndarray) -> None:
    """Units (A, U) bool lose their cast and wind-down: what death does to them."""
    state.cast_left[units] = 0.0
    state.cast_slot[units] = -1
    state.winddown_left[units] = 0.0


@dataclass(frozen=True)
class _Fired:
    """The casts whose effect starts this step, from :func:`_advance_casts`."""

    fired: np.ndarray  # (A, U) bool
    aborted: np.ndarray  # (A, U) bool: target died or left range first
    slot: np.ndarray  # (A, U) slot fired, -1 where none
    target: np.ndarray  # (A, U) entity, NO_TARGET where none
    choice: np.ndarray  # (A, U) slot + 1: index into the slot table (0 where none)
    overshoot: np.ndarray  # (A, U) game steps of this env step left after the effect started


def resolve(state: ArenaState, geo: Geometry, config: ArenaConfig) -> StepEvents:
    """Advance casts, buffs, cooldowns and HP by one env step, after movement."""
    g = float(config.game_steps_per_step)
    f = _advance_casts(state, geo, config, g)
    heal_req, heal_target = _run_heal_buffs(state, config, f, g)
    dealt, dmg_credit, died, kills, heal_credit = _apply_hp(state, config, f, heal_req,
                                                             heal_target)
    # Statues regenerate over the episode.
    regen = config.statue_regen_per_episode / config.max_steps
    state.hp[:, U:] = np.where(state.alive[:, U:],
                               np.minimum(state.hp[:, U:] + regen, config.statue_hp), 0.0)
    state.cooldown_left = np.maximum(state.cooldown_left - g, 0.0)
    return StepEvents(
        fired=f.fired, fired_slot=f.slot, fired_target=f.target, aborted=f.aborted,
        damage_dealt=dmg_credit, hp_healed=heal_credit, kills=kills, died=died,
        damage_taken=dealt,
    )


def _advance_casts(state: ArenaState, geo: Geometry, config: ArenaConfig, g: float) -> _Fired:
    """Casts in flight: abort when the target died or left range, else count down and fire."""
    a = state.hp.shape[0]
    tbl = slot_table(config)
    choice = state.cast_slot + 1  # index into the slot table; 0 where nothing is cast
    casting = state.cast_left > 0
    target = np.maximum(state.cast_target, 0)  # NO_TARGET reads entity 0; masked by casting
    d_target = geo.dist.reshape(-1)[unit_base(a) + target]
    keep = state.alive.reshape(-1)[arena_base(a, E) + target]  # the target is alive ...
    keep &= d_target <= tbl.max_range[choice]  # ... and in range,
    if tbl.any_min_range:
        keep &= d_target >= tbl.min_range[choice]
    keep &= state.alive[:, :U]  # and so is the caster
    aborted = casting & ~keep
    casting &= keep
    state.cast_left = np.where(casting, state.cast_left - g, 0.0)
    fired = casting & (state.cast_left <= 0)
    overshoot = np.where(fired, -state.cast_left, 0.0)
    fired_slot = np.where(fired, state.cast_slot, -1)
    fired_target = np.where(fired, state.cast_target, NO_TARGET)
    fired_choice = fired_slot + 1
    winddown = tbl.winddown[fired_choice]
    state.winddown_left = np.where(fired, np.maximum(winddown - overshoot, 0.0),
                                   np.maximum(state.winddown_left - g, 0.0))
    done = fired | aborted
    state.cast_slot = np.where(done, -1, state.cast_slot)
    state.cast_target = np.where(done, NO_TARGET, state.cast_target)
    return _Fired(fired, aborted, fired_slot, fired_target, fired_choice, overshoot)


def _run_heal_buffs(state: ArenaState, config: ArenaConfig, f: _Fired, g: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """New heal buffs start running for the rest of this step; running ones tick on.
    Returns the HP each buff would restore this step and to whom."""
    tbl = slot_table(config)
    heal_rate, heal_duration = tbl.heal_rate[f.choice], tbl.duration[f.choice]
    new_buff = heal_rate > 0
    state.buff_target = np.where(new_buff, f.target, state.buff_target)
    state.buff_rate = np.where(new_buff, heal_rate, state.buff_rate)
    ticks = np.where(new_buff, np.minimum(f.overshoot, heal_duration),
                     np.minimum(state.buff_left, g))
    state.buff_left = np.where(new_buff, heal_duration, state.buff_left) - ticks
    heal_req = np.where(state.buff_target != NO_TARGET, ticks * state.buff_rate, 0.0)
    heal_target = state.buff_target
    state.buff_target = np.where(state.buff_left > 0, heal_target, NO_TARGET)
    return heal_req, heal_target


def _apply_hp(state: ArenaState, config: ArenaConfig, f: _Fired, heal_req: np.ndarray,
              heal_target: np.ndarray) -> tuple[np.ndarray, ...]:
    """Damage first (against the HP at the start of the step), deaths, then heals on the
    survivors and lifesteal. Returns (damage taken, damage credit, died, kills, heal credit)."""
    tbl = slot_table(config)
    full_hp = hp_max(config)
    damage = tbl.damage[f.choice]
    dealt, dmg_credit = _credit(damage, f.target, state.hp)
    state.hp -= dealt
    died = state.alive & (state.hp <= 0)
    if died.any():
        state.alive &= ~died
        state.hp = np.where(state.alive, state.hp, 0.0)
        killed = (damage > 0) & (f.target != NO_TARGET) & pick(died, f.target)
        kills = killed.astype(np.float64)
        drop_casts(state, died[:, :U])
    else:
        kills = np.zeros(f.fired.shape)
    room = np.where(state.alive, full_hp - state.hp, 0.0)
    healed, heal_credit = _credit(heal_req, heal_target, room)
    state.hp += healed
    if tbl.any_lifesteal:
        alive_u = state.alive[:, :U]
        room_u = np.where(alive_u, full_hp[:U] - state.hp[:, :U], 0.0)
        steal = np.minimum(tbl.lifesteal[f.choice], room_u)
        state.hp[:, :U] += np.where(state.alive[:, :U], steal, 0.0)
    return dealt, dmg_credit, died, kills, heal_credit
