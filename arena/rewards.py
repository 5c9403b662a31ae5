"""Sub-rewards phi of every unit: the paper's r_dmg and r_heal, and Derk-style event features.

r_dmg and r_heal are equations 10 and 11 of the paper (Appendix B.5.3), functions r(s, a) of
the action taken (its casting component) and the situation it was taken in: ``d_f`` and
``rho_f`` are the observation-scale distance (distance / 30, clipped to 1) and angle (bearing /
pi) of the unit's focus once the step's focus choice is applied, ``min(d)`` the smallest
observation-scale distance to an enemy unit (1 for a dead one), all before the step moves
anything; "using" an ability means ordering it while its slot is ready. Both matter: with
them, "using heal" close to a facing teammate is always a real heal, whereas geometry after
the move let a policy earn r_heal every step by pressing heal just outside the cast arc and
turning into the reward arc, healing nobody, and presses during a cooldown earned it too.
"Focus enemy" and "focus teammate" mean an enemy unit and a teammate unit; statues count
for neither.

The event features are raw amounts of the step: HP (after armour, no overkill, no
over-healing), counts, and seconds spent in a territory (the field split by the anti-diagonal;
each team's territory is its statue's half).
"""

from __future__ import annotations

import numpy as np

from arena.actions import CAST_HEAL, CAST_MELEE, HEAL_SLOT, MELEE_SLOT
from arena.config import ALL_SUBREWARDS, ArenaConfig
from arena.layout import (
    FOCUS_IS_ENEMY_UNIT,
    FOCUS_IS_FRIEND_UNIT,
    FOCUS_ROW,
    Geometry,
    U,
    enemy_entities,
    enemy_pairs,
)
from arena.rules import StepEvents, slot_ready
from arena.state import ArenaState

# Per-step range of every sub-reward, for reward_space (HP amounts are bounded by max HP).
_BOUNDS = {
    "dmg": (-1.5, 0.1), "heal": (-5.0, 1.0), "damage_to_units": (0.0, 100.0),
    "damage_to_statue": (0.0, 100.0), "hp_healed": (0.0, 100.0), "kills": (0.0, 1.0),
    "deaths": (0.0, 1.0), "damage_taken": (0.0, 100.0), "statue_damage_taken": (0.0, 100.0),
    "time_home_territory": (0.0, 1.0), "time_away_territory": (0.0, 1.0),
}


def subreward_bounds(config: ArenaConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 arrays of the configured sub-rewards' per-step ranges."""
    hp = max(config.unit_hp, config.statue_hp) / 100.0
    scale = {n: hp for n in _BOUNDS if _BOUNDS[n][1] == 100.0}
    low = np.array([_BOUNDS[n][0] for n in config.subrewards], np.float32)
    high = np.array([_BOUNDS[n][1] * scale.get(n, 1.0) for n in config.subrewards], np.float32)
    return low, high
_AWAY = np.arange(U) >= 3


def paper_subrewards(state: ArenaState, geo: Geometry, config: ArenaConfig,
                     cast_choice: np.ndarray, ready: np.ndarray | None = None,
                     at_focus: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(r_dmg, r_heal), each (A, U), exactly as equations 10 and 11 define them.

    ``ready`` (``slot_ready``) and ``at_focus`` (``geo.at(state.focus)``) may be passed in
    when the caller already has them for this state."""
    a = cast_choice.shape[0]
    focus = state.focus
    if at_focus is None:
        at_focus = geo.at(focus)
    d_f = np.minimum(at_focus[0] / config.focus_range, 1.0)
    rho_f = np.abs(at_focus[1] / np.pi)
    d_enemy = np.minimum(geo.dist.reshape(-1)[enemy_pairs(a)] / config.focus_range, 1.0)
    d_enemy = np.where(state.alive.reshape(-1)[enemy_entities(a)], d_enemy, 1.0)
    d_enemy = d_enemy.reshape(a, U, 3)
    min_d = np.minimum(np.minimum(d_enemy[..., 0], d_enemy[..., 1]), d_enemy[..., 2])
    # "Using" an ability is an order the unit can carry out now (slot ready, not busy): a
    # press during a cooldown or wind-down does nothing, so it earns nothing either.
    usable = slot_ready(state, config) if ready is None else ready
    melee = (cast_choice == CAST_MELEE) & usable[:, :, MELEE_SLOT]
    heal = (cast_choice == CAST_HEAL) & usable[:, :, HEAL_SLOT]
    near = d_f < 0.072
    close = near & (rho_f < 0.24)
    edge = near & (d_f > 0.06) & (rho_f < 0.2)
    kind = FOCUS_ROW + focus  # into the FOCUS_IS_* tables; no focus reads False
    focus_enemy = FOCUS_IS_ENEMY_UNIT[kind]
    r_dmg = np.where(focus_enemy & melee & close, 0.1 - min_d,
                     np.where(focus_enemy & heal & edge, -0.5 - min_d, -min_d))
    focus_mate = FOCUS_IS_FRIEND_UNIT[kind]
    r_heal = np.where(focus_mate & heal & close, 1.0,
                      np.where(focus_mate & melee & edge, -5.0, 0.0))
    return r_dmg, r_heal


def subrewards(state: ArenaState, config: ArenaConfig, paper: tuple[np.ndarray, np.ndarray],
               events: StepEvents, names: tuple[str, ...] = ALL_SUBREWARDS) -> np.ndarray:
    """(A, U, len(names)): the named sub-rewards (from ``ALL_SUBREWARDS``), in that order.

    ``paper`` is ``paper_subrewards`` of the situation the actions were taken in; the event
    features come from ``events`` and the state after the step."""
    out = np.empty(paper[0].shape + (len(names),))
    if names == ("dmg", "heal"):  # the paper's set, every step of training
        out[..., 0], out[..., 1] = paper
        return out
    team = (np.arange(U) >= 3).astype(int)
    for k, name in enumerate(names):
        if name in ("dmg", "heal"):
            out[..., k] = paper[0] if name == "dmg" else paper[1]
        elif name in ("damage_to_units", "damage_to_statue", "hp_healed", "kills"):
            out[..., k] = getattr(events, name)
        elif name == "deaths":
            out[..., k] = events.died[:, :U]
        elif name == "damage_taken":
            out[..., k] = events.damage_taken[:, :U]
        elif name == "statue_damage_taken":
            out[..., k] = events.damage_taken[:, U:][:, team]
        else:  # territories: the field split by the anti-diagonal x + y = 0
            side = state.pos[:, :U, 0] + state.pos[:, :U, 1]
            home = np.where(_AWAY, side > 0, side < 0)
            away = np.where(_AWAY, side < 0, side > 0)
            mine = home if name == "time_home_territory" else away
            out[..., k] = mine * config.step_seconds
    return out
