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
from arena.rules import NO_TARGET, OBS_ENTITIES, U, ArenaState, Geometry, pick, slot_ready, take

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
_UNIT_IDX = np.arange(U)[:, None]
_AWAY = (np.arange(U) >= 3)[None, :]


def item_flags(config: ArenaConfig) -> np.ndarray:
    """(15,) float flags of the items every unit carries."""
    return np.array([name in config.loadout for name in ITEM_NAMES], np.float32)


def observe(state: ArenaState, geo: Geometry, config: ArenaConfig) -> np.ndarray:
    """Observations of every unit, (A * 6, 64) float32, rows ordered arena-major."""
    a = state.pos.shape[0]
    obs = np.zeros((a, U, NUM_FEATURES), np.float32)
    seen_alive = state.alive[:, OBS_ENTITIES]  # (A, U, 7)
    dist = geo.dist[:, _UNIT_IDX, OBS_ENTITIES]
    bearing = geo.bearing[:, _UNIT_IDX, OBS_ENTITIES]
    obs[:, :, 2:16:2] = np.where(seen_alive, np.minimum(dist / config.focus_range, 1.0), 1.0)
    obs[:, :, 3:16:2] = np.where(seen_alive, bearing / np.pi, 0.0)

    hp_max = np.array([config.unit_hp] * U + [config.statue_hp] * 2)
    obs[:, :, 0] = state.hp[:, :U] / config.unit_hp
    ready = slot_ready(state, config)
    obs[:, :, _IDX["Ability0Ready"]] = ready[:, :, 0]
    obs[:, :, _IDX["Ability1Ready"]] = ready[:, :, 1]
    obs[:, :, _IDX["Ability2Ready"]] = ready[:, :, 2]

    focus = state.focus
    has = focus != NO_TARGET
    focus_is_unit = has & (focus < U)
    obs[:, :, _IDX["HasFocus"]] = has
    obs[:, :, _IDX["FocusRelativeRotation"]] = np.where(has, take(geo.bearing, focus) / np.pi, 0.0)
    # How squarely the focused unit faces us: cos of the angle between its facing and us.
    f_unit = np.minimum(np.maximum(focus, 0), U - 1)
    f_heading = pick(state.heading, f_unit)
    to_us = np.arctan2(-take(geo.direction[..., 1], focus), -take(geo.direction[..., 0], focus))
    obs[:, :, _IDX["FocusFacingUs"]] = np.where(focus_is_unit, np.cos(to_us - f_heading), 0.0)
    their_focus = pick(state.focus, f_unit)
    obs[:, :, _IDX["FocusFocusingBack"]] = focus_is_unit & (their_focus == np.arange(U)[None, :])
    f_hp = pick(state.hp / hp_max, focus)
    obs[:, :, _IDX["FocusHitpoints"]] = np.where(has, f_hp, 0.0)

    sign = np.where(_AWAY, -1.0, 1.0)
    obs[:, :, _IDX["PositionLeftRight"]] = sign * state.pos[:, :U, 0] / config.half_size
    obs[:, :, _IDX["PositionUpDown"]] = sign * state.pos[:, :U, 1] / config.half_size
    obs[:, :, _IDX["Stuck"]] = state.stuck
    flags = item_flags(config)
    first = _IDX[f"Has{ITEM_NAMES[0]}"]
    obs[:, :, first:first + 15] = flags
    first = _IDX[f"FocusHas{ITEM_NAMES[0]}"]
    obs[:, :, first:first + 15] = focus_is_unit[..., None] * flags
    obs[:, :, _IDX["FriendsAlive"]] = seen_alive[:, :, 1:3].sum(axis=2) / 2.0
    obs[:, :, _IDX["EnemiesAlive"]] = seen_alive[:, :, 4:7].sum(axis=2) / 3.0
    obs[:, :, _IDX["TimeLeft"]] = (1.0 - state.t / config.max_steps)[:, None]
    np.clip(obs, OBS_LOW, OBS_HIGH, out=obs)
    return obs.reshape(a * U, NUM_FEATURES)
