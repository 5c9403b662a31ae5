"""The 64 Derk observation features, computed for every unit of every arena at once.

Order and names follow Derk (paper Appendix B.5.1). Distances are distance / 30 clipped to
[0, 1]; angles are the signed bearing relative to the unit's facing divided by pi. Unlike
Derk, which reports a dead unit at distance 2 (outside its own bounds), every value here stays
inside the declared Box: a dead unit or destroyed statue reads distance 1 and angle 0, exactly
like something beyond sensing range, and three slots Derk leaves unused carry what that hides:
``FriendsAlive`` (slot 31), ``EnemiesAlive`` (62) and ``TimeLeft`` (63). Positions are seen
from the unit's own side (the away team's view is the point reflection of the field), so one
policy can play either team. Height senses are 0 (the field is flat); dazing and crippling
items are not modelled, so those senses are 0.
"""

from __future__ import annotations

import numpy as np

from arena.config import ITEM_NAMES, ArenaConfig
from arena.layout import NO_TARGET, E, U, arena_base, slot_entities, slot_pairs
from arena.rules import hp_max
from arena.situation import Situation
from arena.state import ArenaState

OBSERVATION_NAMES: tuple[str, ...] = (
    "Hitpoints", "Ability0Ready",
    "FriendStatueDistance", "FriendStatueAngle", "Friend1Distance", "Friend1Angle",
    "Friend2Distance", "Friend2Angle", "EnemyStatueDistance", "EnemyStatueAngle",
    "Enemy1Distance", "Enemy1Angle", "Enemy2Distance", "Enemy2Angle", "Enemy3Distance",
    "Enemy3Angle",
    "HasFocus", "FocusRelativeRotation", "FocusFacingUs", "FocusFocusingBack", "FocusHitpoints",
    "Ability1Ready", "Ability2Ready", "FocusDazed", "FocusCrippled",
    "HeightFront1", "HeightFront5", "HeightBack2", "PositionLeftRight", "PositionUpDown",
    "Stuck", "FriendsAlive",
    *(f"Has{name}" for name in ITEM_NAMES),
    *(f"FocusHas{name}" for name in ITEM_NAMES),
    "EnemiesAlive", "TimeLeft",
)
NUM_FEATURES = len(OBSERVATION_NAMES)
assert NUM_FEATURES == 64

_SIGNED = {
    "FriendStatueAngle", "Friend1Angle", "Friend2Angle", "EnemyStatueAngle", "Enemy1Angle",
    "Enemy2Angle", "Enemy3Angle", "FocusRelativeRotation", "FocusFacingUs",
    "PositionLeftRight", "PositionUpDown",
}
OBS_LOW = np.array([-1.0 if n in _SIGNED else 0.0 for n in OBSERVATION_NAMES], np.float32)
OBS_HIGH = np.ones(NUM_FEATURES, np.float32)
_IDX = {name: i for i, name in enumerate(OBSERVATION_NAMES)}
_UNITS = np.arange(U)[None, :]
_SIGN = np.where(np.arange(U) >= 3, -1.0, 1.0)[None, :, None]  # the away team's view
_READY0, _READY12 = _IDX["Ability0Ready"], slice(_IDX["Ability1Ready"], _IDX["Ability2Ready"] + 1)
_POSITION = slice(_IDX["PositionLeftRight"], _IDX["PositionUpDown"] + 1)
_FOCUS_HAS = slice(_IDX["FocusHasTalons"], _IDX["FocusHasTalons"] + 15)


def item_flags(config: ArenaConfig) -> np.ndarray:
    """(15,) float flags of the items every unit carries."""
    return config.derived("item_flags", lambda c: np.array(
        [name in c.loadout for name in ITEM_NAMES], np.float32))


def _position_scale(config: ArenaConfig) -> np.ndarray:
    """(1, U, 1): field position to PositionLeftRight/UpDown, seen from the unit's side."""
    return config.derived("obs_position_scale", lambda c: _SIGN * (1 / c.half_size))


def _focus_item_columns(config: ArenaConfig) -> tuple[int, ...]:
    """Columns of FocusHas<item> for the items every unit carries (the focus' loadout)."""
    return config.derived("obs_focus_item_columns", lambda c: tuple(
        _FOCUS_HAS.start + int(i) for i in np.flatnonzero(item_flags(c))))


def _template(config: ArenaConfig) -> np.ndarray:
    return config.derived("obs_template", _build_template)


def _build_template(config: ArenaConfig) -> np.ndarray:
    row = np.zeros(NUM_FEATURES)
    first = _IDX["HasTalons"]
    row[first:first + 15] = item_flags(config)
    return row


def _time_left(config: ArenaConfig) -> np.ndarray:
    """(max_steps + 1,) TimeLeft at every step of the episode."""
    return config.derived("obs_time_left",
                          lambda c: 1.0 - np.arange(c.max_steps + 1) / c.max_steps)


_DISTANCES, _ANGLES = slice(2, 16, 2), slice(3, 16, 2)
_FRIENDS_ALIVE, _ENEMIES_ALIVE = _IDX["FriendsAlive"], _IDX["EnemiesAlive"]


def observe(state: ArenaState, sit: Situation, config: ArenaConfig) -> np.ndarray:
    """Observations of every unit, (A * 6, 64) float32, rows ordered arena-major.

    ``sit`` is the :class:`Situation` of ``state``. Features are computed in float64, written
    into their columns in
    one call each where possible: at training batch sizes the cost of a step is mostly the
    number of numpy calls."""
    a = state.pos.shape[0]
    geo, ready, at_focus, facing = sit.geo, sit.ready, sit.at_focus, sit.facing
    # Built in float64 and cast once at the end: writes into float32 columns would each go
    # through numpy's buffered casting path, which costs more than the one cast.
    obs = np.empty((a, U, NUM_FEATURES))
    obs[:] = _template(config)  # constants (own items, unused senses) in one copy
    seen_alive = state.alive.reshape(-1)[slot_entities(a)].reshape(a, U, 7)
    pairs = slot_pairs(a)
    seen_dist = geo.dist.reshape(-1)[pairs].reshape(a, U, 7)
    seen_bearing = geo.bearing.reshape(-1)[pairs].reshape(a, U, 7)
    # (a masked ufunc, out=... where=..., would cost twice this)
    obs[:, :, _DISTANCES] = np.where(seen_alive, np.minimum(seen_dist * (1 / config.focus_range),
                                                            1.0), 1.0)
    np.multiply(seen_bearing, seen_alive * (1 / np.pi), out=obs[:, :, _ANGLES])

    np.multiply(state.hp[:, :U], 1 / config.unit_hp, out=obs[:, :, 0])
    obs[:, :, _READY0] = ready[:, :, 0]
    obs[:, :, _READY12] = ready[:, :, 1:]

    focus = state.focus
    has = focus != NO_TARGET
    focus_is_unit = has & (focus < U)
    obs[:, :, _IDX["HasFocus"]] = has
    np.multiply(at_focus[1], has * (1 / np.pi), out=obs[:, :, _IDX["FocusRelativeRotation"]])
    # How squarely the focused unit faces us: its facing against the direction to us.
    focused = np.maximum(focus, 0)  # the focused entity; NO_TARGET reads 0, masked by has
    f_unit = arena_base(a, U) + np.minimum(focused, U - 1)  # into (A, U)
    f_cos, f_sin = facing[0].reshape(-1)[f_unit], facing[1].reshape(-1)[f_unit]
    facing_us = -(f_cos * at_focus[2] + f_sin * at_focus[3])
    np.multiply(facing_us, focus_is_unit, out=obs[:, :, _IDX["FocusFacingUs"]])
    their_focus = state.focus.reshape(-1)[f_unit]
    obs[:, :, _IDX["FocusFocusingBack"]] = focus_is_unit & (their_focus == _UNITS)
    f_entity = arena_base(a, E) + focused  # into (A, E)
    np.multiply((state.hp / hp_max(config)).reshape(-1)[f_entity], has,
                out=obs[:, :, _IDX["FocusHitpoints"]])

    np.multiply(state.pos[:, :U], _position_scale(config), out=obs[:, :, _POSITION])
    obs[:, :, _IDX["Stuck"]] = state.stuck
    for column in _focus_item_columns(config):  # the template holds 0 in the others
        obs[:, :, column] = focus_is_unit
    counts = seen_alive.view(np.uint8)  # bools added as small integers
    obs[:, :, _FRIENDS_ALIVE] = (counts[:, :, 1] + counts[:, :, 2]) * 0.5
    enemies = counts[:, :, 4] + counts[:, :, 5] + counts[:, :, 6]
    obs[:, :, _ENEMIES_ALIVE] = enemies * (1 / 3)
    obs[:, :, _IDX["TimeLeft"]] = _time_left(config)[state.t][:, None]
    # Every feature is inside [OBS_LOW, OBS_HIGH] by construction: ratios of bounded amounts
    # (HP, time left, positions inside the field), distances clipped at 1, bearings in
    # [-pi, pi] over pi and dot products of unit vectors, whose float64 rounding (an ulp or
    # two past 1) the float32 cast removes. The fuzz test checks it on random play.
    return obs.astype(np.float32).reshape(a * U, NUM_FEATURES)
