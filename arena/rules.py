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

from dataclasses import dataclass

import numpy as np

from arena.config import ArenaConfig

U = 6  # units per arena
E = 8  # entities per arena: 6 units + 2 statues
TEAM_OF_ENTITY = np.array([0, 0, 0, 1, 1, 1, 0, 1])
# Observation slot order per unit: own statue, friend 1, friend 2, enemy statue, enemies 1-3.
# Focus choice f in 1..7 targets OBS_ENTITIES[u, f - 1] (the paper's a5 and Derk's focus).
OBS_ENTITIES = np.array([
    [6, 1, 2, 7, 3, 4, 5],
    [6, 0, 2, 7, 3, 4, 5],
    [6, 0, 1, 7, 3, 4, 5],
    [7, 4, 5, 6, 0, 1, 2],
    [7, 3, 5, 6, 0, 1, 2],
    [7, 3, 4, 6, 0, 1, 2],
])
IS_ENEMY = TEAM_OF_ENTITY[None, :] != TEAM_OF_ENTITY[:U, None]  # (U, E)
IS_FRIEND_UNIT = (~IS_ENEMY) & (np.arange(E)[None, :] < U) & ~np.eye(U, E, dtype=bool)
IS_ENEMY_UNIT = IS_ENEMY & (np.arange(E)[None, :] < U)
NO_TARGET = -1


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


@dataclass
class Geometry:
    """Where every entity is seen from every unit: distances and signed bearings."""

    dist: np.ndarray  # (A, U, E) centre-to-centre distance
    bearing: np.ndarray  # (A, U, E) angle of the entity relative to the unit's facing, [-pi, pi)
    direction: np.ndarray  # (A, U, E, 2) unit vectors from unit to entity


def wrap_angle(x: np.ndarray) -> np.ndarray:
    return (x + np.pi) % (2 * np.pi) - np.pi


def geometry(state: ArenaState) -> Geometry:
    rel = state.pos[:, None, :, :] - state.pos[:, :U, None, :]
    dist = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2)
    angle = np.arctan2(rel[..., 1], rel[..., 0])
    bearing = wrap_angle(angle - state.heading[:, :, None])
    direction = rel / np.maximum(dist, 1e-9)[..., None]
    return Geometry(dist, bearing, direction)


def take(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """values (A, U, E[, ...]) gathered at entity index (A, U); NO_TARGET reads entity 0."""
    a = index.shape[0]
    flat = values.reshape(a * U, E, *values.shape[3:])
    return flat[_rows(a), np.maximum(index, 0).ravel()].reshape(a, U, *values.shape[3:])


def pick(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """values (A, X) gathered at index (A, U) along X; negative indices read element 0."""
    return values[np.arange(values.shape[0])[:, None], np.maximum(index, 0)]


_ROWS: dict[int, np.ndarray] = {}


def _rows(n: int) -> np.ndarray:
    """Cached arange(n * U), the row index of every (arena, unit) pair."""
    if n not in _ROWS:
        _ROWS[n] = np.arange(n * U)
    return _ROWS[n]


def focusable(state: ArenaState, geo: Geometry, config: ArenaConfig) -> np.ndarray:
    """(A, U, E) bool: alive, within focus range, in the front half-plane, and not oneself."""
    ok = state.alive[:, None, :] & (geo.dist <= config.focus_range)
    ok &= np.abs(geo.bearing) < np.pi / 2
    ok[:, np.arange(U), np.arange(U)] = False
    return ok


def update_focus(state: ArenaState, geo: Geometry, config: ArenaConfig,
                 choice: np.ndarray | None) -> None:
    """Take the chosen focus (choice 1..7; 0 keeps), then drop every focus that is invalid."""
    if choice is not None:
        wanted = OBS_ENTITIES[np.arange(U)[None, :], np.maximum(choice - 1, 0)]
        state.focus = np.where(choice > 0, wanted, state.focus)
    valid = take(focusable(state, geo, config), state.focus) & (state.focus != NO_TARGET)
    state.focus = np.where(valid & state.alive[:, :U], state.focus, NO_TARGET)


def busy(state: ArenaState) -> np.ndarray:
    return (state.cast_left > 0) | (state.winddown_left > 0)


def slot_ready(state: ArenaState, config: ArenaConfig) -> np.ndarray:
    """(A, U, 3) bool: the slot holds an item, is off cooldown and the unit is free to act."""
    has_item = np.array([item is not None for item in config.items])
    free = state.alive[:, :U] & ~busy(state)
    return has_item[None, None, :] & (state.cooldown_left <= 0) & free[:, :, None]


def start_casts(state: ArenaState, geo: Geometry, config: ArenaConfig, slot_choice: np.ndarray
                ) -> np.ndarray:
    """Start the ordered casts (slot_choice 1..3, 0 none) that are possible; return (A, U) bool."""
    started = np.zeros(slot_choice.shape, dtype=bool)
    ready = slot_ready(state, config)
    d_focus = take(geo.dist, state.focus)
    b_focus = np.abs(take(geo.bearing, state.focus))
    enemy_focus = IS_ENEMY[np.arange(U)[None, :], np.maximum(state.focus, 0)]
    for slot, item in enumerate(config.items):
        if item is None:
            continue
        target_ok = enemy_focus if item.targets == "enemy" else ~enemy_focus
        go = (slot_choice == slot + 1) & ready[:, :, slot] & (state.focus != NO_TARGET)
        go &= target_ok & (d_focus >= item.min_range) & (d_focus <= item.max_range)
        go &= b_focus <= config.cast_arc
        state.cast_slot = np.where(go, slot, state.cast_slot)
        state.cast_target = np.where(go, state.focus, state.cast_target)
        state.cast_left = np.where(go, float(item.cast), state.cast_left)
        state.cooldown_left[:, :, slot] = np.where(go, item.cooldown, state.cooldown_left[:, :, slot])
        started |= go
    return started


def movement(state: ArenaState, geo: Geometry, config: ArenaConfig, move: np.ndarray,
             rotate: np.ndarray, chase: np.ndarray) -> np.ndarray:
    """Turn units and return their velocities (A, U, 2) for this env step.

    Chase-focus blends the commanded move/turn with going straight for the focus; it does
    nothing without a focus. Busy and dead units stand still.
    """
    g = config.game_steps_per_step
    max_turn = config.turn_rate * g
    can_act = state.alive[:, :U] & ~busy(state)
    has_focus = state.focus != NO_TARGET
    c = np.where(has_focus, chase, 0.0)
    to_focus = take(geo.bearing, state.focus)
    turn = (1 - c) * rotate * max_turn + c * np.clip(to_focus, -max_turn, max_turn)
    turn = np.where(can_act, turn, 0.0)
    state.heading = wrap_angle(state.heading + turn)
    facing = np.stack([np.cos(state.heading), np.sin(state.heading)], axis=-1)
    # Chasing stops at contact instead of pushing into the target every step.
    radius = np.where(state.focus >= U, config.statue_radius, config.unit_radius)
    gap = take(geo.dist, state.focus) - config.unit_radius - radius
    chase_speed = np.clip(gap / config.step_seconds, 0.0, config.move_speed)
    dir_focus = take(geo.direction, state.focus)
    vel = ((1 - c) * move * config.move_speed)[..., None] * facing
    vel += (c * chase_speed)[..., None] * dir_focus
    return np.where(can_act[..., None], vel, 0.0)


@dataclass
class StepEvents:
    """What happened in one env step, per acting unit (A, U) unless noted."""

    fired: np.ndarray  # bool: an ability's effect started this step
    fired_slot: np.ndarray  # slot of that ability (-1 where none)
    fired_target: np.ndarray  # entity it hit or healed
    aborted: np.ndarray  # bool: a cast was aborted (target dead or out of range)
    damage_to_units: np.ndarray  # HP taken from enemy units, after armour, no overkill
    damage_to_statue: np.ndarray  # HP taken from the enemy statue
    hp_healed: np.ndarray  # HP restored to friends and the own statue (over-healing excluded)
    kills: np.ndarray  # enemy units and statue destroyed (shared by all who hit it that step)
    died: np.ndarray  # (A, E) bool: entity reached 0 HP this step
    damage_taken: np.ndarray  # (A, E) HP lost


def _credit(amount: np.ndarray, target: np.ndarray, capacity: np.ndarray) -> tuple:
    """Apply per-unit requests ``amount`` (A, U) on entities ``target`` with room ``capacity``
    (A, E). Returns (applied per entity (A, E), credited per unit (A, U)); requests that
    exceed the room are scaled down in proportion so nothing is counted twice."""
    a = amount.shape[0]
    total = np.zeros((a, E))
    rows = np.repeat(np.arange(a), U)
    tgt = np.maximum(target, 0).ravel()
    np.add.at(total, (rows, tgt), amount.ravel())
    applied = np.minimum(total, capacity)
    scale = np.divide(applied, total, out=np.zeros_like(total), where=total > 0)
    credited = amount * pick(scale, target)
    return applied, credited


def resolve(state: ArenaState, geo: Geometry, config: ArenaConfig) -> StepEvents:
    """Advance casts, buffs, cooldowns and HP by one env step, after movement."""
    g = float(config.game_steps_per_step)
    a = state.pos.shape[0]
    alive_u = state.alive[:, :U]
    items = config.items
    hp_max = np.array([config.unit_hp] * U + [config.statue_hp] * 2)

    # Casts in flight: abort when the target died or left range, else count down and fire.
    casting = state.cast_left > 0
    d_target = take(geo.dist, state.cast_target)
    max_r = np.zeros_like(d_target)
    min_r = np.zeros_like(d_target)
    for slot, item in enumerate(items):
        if item is not None:
            max_r = np.where(state.cast_slot == slot, item.max_range, max_r)
            min_r = np.where(state.cast_slot == slot, item.min_range, min_r)
    target_alive = pick(state.alive, state.cast_target)
    in_range = (d_target >= min_r) & (d_target <= max_r)
    aborted = casting & ~(target_alive & in_range & alive_u)
    casting &= ~aborted
    state.winddown_left = np.maximum(state.winddown_left - g, 0.0)
    state.cast_left = np.where(casting, state.cast_left - g, 0.0)
    fired = casting & (state.cast_left <= 0)
    overshoot = np.where(fired, -state.cast_left, 0.0)  # game steps of this step after firing
    fired_slot = np.where(fired, state.cast_slot, -1)
    fired_target = np.where(fired, state.cast_target, NO_TARGET)

    damage = np.zeros((a, U))
    lifesteal = np.zeros((a, U))
    heal_rate = np.zeros((a, U))
    heal_duration = np.zeros((a, U))
    winddown = np.zeros((a, U))
    for slot, item in enumerate(items):
        if item is None:
            continue
        this = fired & (fired_slot == slot)
        damage = np.where(this, item.damage / config.armour, damage)
        lifesteal = np.where(this, item.lifesteal, lifesteal)
        heal_rate = np.where(this & (item.heal > 0), item.heal / item.duration, heal_rate)
        heal_duration = np.where(this & (item.heal > 0), item.duration, heal_duration)
        winddown = np.where(this, item.winddown, winddown)
    state.winddown_left = np.where(fired, np.maximum(winddown - overshoot, 0.0), state.winddown_left)
    state.cast_slot = np.where(fired | aborted, -1, state.cast_slot)
    state.cast_target = np.where(fired | aborted, NO_TARGET, state.cast_target)

    # New heal buffs start running for the rest of this step; running ones tick on.
    new_buff = heal_rate > 0
    state.buff_target = np.where(new_buff, fired_target, state.buff_target)
    state.buff_rate = np.where(new_buff, heal_rate, state.buff_rate)
    ticks = np.where(new_buff, np.minimum(overshoot, heal_duration),
                     np.minimum(state.buff_left, g))
    state.buff_left = np.where(new_buff, heal_duration, state.buff_left) - ticks
    heal_req = np.where(state.buff_target != NO_TARGET, ticks * state.buff_rate, 0.0)
    heal_target = state.buff_target
    state.buff_target = np.where(state.buff_left > 0, heal_target, NO_TARGET)

    # Damage first (against the HP at the start of the step), then heals on the survivors.
    dealt, dmg_credit = _credit(damage, fired_target, state.hp)
    state.hp -= dealt
    died = state.alive & (state.hp <= 0)
    state.alive &= ~died
    state.hp = np.where(state.alive, state.hp, 0.0)
    hit = (damage > 0)[:, :, None] & (fired_target[:, :, None] == np.arange(E)[None, None, :])
    kills = (hit & died[:, None, :]).sum(axis=2).astype(np.float64)
    room = np.where(state.alive, hp_max - state.hp, 0.0)
    healed, heal_credit = _credit(heal_req, heal_target, room)
    state.hp += healed
    steal = np.minimum(lifesteal, np.where(alive_u, hp_max[:U] - state.hp[:, :U], 0.0))
    state.hp[:, :U] += np.where(state.alive[:, :U], steal, 0.0)

    # Statues regenerate over the episode; dead units drop their casts and focus.
    regen = config.statue_regen_per_episode / config.max_steps
    state.hp[:, U:] = np.where(state.alive[:, U:],
                               np.minimum(state.hp[:, U:] + regen, config.statue_hp), 0.0)
    dead_u = ~state.alive[:, :U]
    state.cast_left[dead_u] = 0.0
    state.cast_slot[dead_u] = -1
    state.winddown_left[dead_u] = 0.0
    state.cooldown_left = np.maximum(state.cooldown_left - g, 0.0)

    to_statue = fired_target >= U
    return StepEvents(
        fired=fired, fired_slot=fired_slot, fired_target=fired_target, aborted=aborted,
        damage_to_units=np.where(to_statue, 0.0, dmg_credit),
        damage_to_statue=np.where(to_statue, dmg_credit, 0.0),
        hp_healed=heal_credit, kills=kills, died=died,
        damage_taken=dealt,
    )
