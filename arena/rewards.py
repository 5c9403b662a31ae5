"""Sub-rewards phi of every unit: the paper's r_dmg and r_heal, literal and fixed, and Derk-style
event features.

"dmg" and "heal" are equations 10 and 11 of the paper (Appendix B.5.3), read literally:
functions r(s, a) of the action taken (its casting component) and the situation it was taken
in: ``d_f`` and ``rho_f`` are the observation-scale distance (distance / 30, clipped to 1) and
angle (bearing / pi) of the unit's focus once the step's focus choice is applied, ``min(d)``
the smallest observation-scale distance to an enemy unit (1 for a dead one), all before the
step moves anything; "using" an ability means ordering it while its slot is ready. Both
matter: with them, "using heal" close to a facing teammate is always a real heal, whereas
geometry after the move let a policy earn r_heal every step by pressing heal just outside the
cast arc and turning into the reward arc, healing nobody, and presses during a cooldown earned
it too. "Focus enemy" and "focus teammate" mean an enemy unit and a teammate unit; statues
count for neither.

The literal pair can be gamed (issue 12), so "dmg_fixed" and "heal_fixed" read the same
equations so that every term pays only for what it names:

- dying cannot raise a return: a unit that dies counts as far from every enemy (min(d) = 1,
  the least a live unit is ever paid without a penalty) for every step left in the episode,
  charged at once in the step it dies (``-(max_steps - t)``). Under "dmg" a dead unit earns 0
  while a live one earns -min(d) <= 0, so dying early paid;
- the melee bonus (+0.1) pays only for a melee cast that starts this step (slot ready, focus
  an enemy unit within the item's range and the cast arc: ``cast_starts``) with d_f < 0.072
  and |rho_f| < 0.24. Talons reach 2.0 units; "dmg" also paid for pressing melee at 2.0 <
  d <= 2.16 (d_f < 0.072) on every ready step, attacking nobody;
- the heal reward (+1) pays only for a heal cast that starts on a teammate unit that is
  injured (HP below full before the step), within d_f < 0.072 and |rho_f| < 0.24: the paper's
  text ("only rewarded in case the player is sufficiently close to an injured teammate"),
  which equation 11 omits;
- the two penalties (-0.5 for pressing heal at an enemy, -5 for pressing melee at a
  teammate, in the ring 0.06 < d_f < 0.072 with |rho_f| < 0.2) keep the literal reading
  ("pressing while ready"): such casts can never start (heal targets friends, melee enemies),
  so a penalty for the press is the only one there is, and a penalty cannot be farmed.

The event features are raw amounts of the step: HP (after armour, no overkill, no
over-healing), counts, and seconds spent in a territory (the field split by the anti-diagonal;
each team's territory is its statue's half).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from arena.actions import CAST_HEAL, CAST_MELEE, HEAL_SLOT, MELEE_SLOT
from arena.config import ALL_SUBREWARDS, ArenaConfig
from arena.layout import (
    FOCUS_IS_ENEMY_UNIT,
    FOCUS_IS_FRIEND_UNIT,
    FOCUS_ROW,
    U,
    enemy_entities,
    enemy_pairs,
    pick,
)
from arena.rules import StepEvents, castable, hp_max
from arena.situation import Situation
from arena.state import ArenaState

# Per-step range of every sub-reward, for reward_space (HP amounts are bounded by max HP).
_BOUNDS = {
    "dmg": (-1.5, 0.1), "heal": (-5.0, 1.0), "dmg_fixed": (-1.5, 0.1),
    "heal_fixed": (-5.0, 1.0), "damage_to_units": (0.0, 100.0),
    "damage_to_statue": (0.0, 100.0), "hp_healed": (0.0, 100.0), "kills": (0.0, 1.0),
    "deaths": (0.0, 1.0), "damage_taken": (0.0, 100.0), "statue_damage_taken": (0.0, 100.0),
    "time_home_territory": (0.0, 1.0), "time_away_territory": (0.0, 1.0),
}


def subreward_bounds(config: ArenaConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 arrays of the configured sub-rewards' per-step ranges."""
    hp = max(config.unit_hp, config.statue_hp) / 100.0
    scale = {n: hp for n in _BOUNDS if _BOUNDS[n][1] == 100.0}
    # A death charges dmg_fixed every step left at once (at most max_steps - 1 of them).
    death = {"dmg_fixed": float(config.max_steps - 1)}
    low = np.array([_BOUNDS[n][0] - death.get(n, 0.0) for n in config.subrewards], np.float32)
    high = np.array([_BOUNDS[n][1] * scale.get(n, 1.0) for n in config.subrewards], np.float32)
    return low, high


FIXED = ("dmg_fixed", "heal_fixed")
"""The gaming-proof readings of equations 10 and 11 (see the module docstring)."""


class SituationTerms(NamedTuple):
    """The sub-rewards that depend on the situation an action was taken in, each (A, U):
    ``dmg`` and ``heal`` literally (equations 10 and 11), and the fixed readings before the
    death charge (None unless the config asks for them, so the paper's set costs nothing)."""

    dmg: np.ndarray
    heal: np.ndarray
    dmg_fixed: np.ndarray | None = None
    heal_fixed: np.ndarray | None = None


def _wants_fixed(config: ArenaConfig) -> bool:
    return config.derived("wants_fixed", lambda c: any(n in FIXED for n in c.subrewards))
_AWAY = np.arange(U) >= 3


def paper_subrewards(state: ArenaState, sit: Situation, config: ArenaConfig,
                     cast_choice: np.ndarray) -> SituationTerms:
    """r_dmg and r_heal, each (A, U), exactly as equations 10 and 11 define them, and their
    fixed readings when ``config.subrewards`` names them (see the module docstring).

    ``sit`` is the :class:`Situation` of ``state`` with this step's foci."""
    a = cast_choice.shape[0]
    focus = state.focus
    geo, at_focus = sit.geo, sit.at_focus
    d_f = np.minimum(at_focus[0] / config.focus_range, 1.0)
    rho_f = np.abs(at_focus[1] / np.pi)
    d_enemy = np.minimum(geo.dist.reshape(-1)[enemy_pairs(a)] / config.focus_range, 1.0)
    d_enemy = np.where(state.alive.reshape(-1)[enemy_entities(a)], d_enemy, 1.0)
    d_enemy = d_enemy.reshape(a, U, 3)
    min_d = np.minimum(np.minimum(d_enemy[..., 0], d_enemy[..., 1]), d_enemy[..., 2])
    # "Using" an ability is an order the unit can carry out now (slot ready, not busy): a
    # press during a cooldown or wind-down does nothing, so it earns nothing either.
    usable = sit.ready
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
    if not _wants_fixed(config):
        return SituationTerms(r_dmg, r_heal)
    starts = castable(state, config, cast_choice, usable, at_focus)
    # A cast that starts is in range and in the arc already; ``close`` keeps the paper's
    # tighter angle (0.24 pi < the 45 degree arc) and, for heals, its 2.16-unit proximity.
    strike = focus_enemy & (cast_choice == CAST_MELEE) & starts & close
    dmg_fixed = np.where(strike, 0.1 - min_d, np.where(focus_enemy & heal & edge,
                                                       -0.5 - min_d, -min_d))
    hp_focus = pick(state.hp, focus)  # NO_TARGET reads entity 0; focus_mate is False there
    injured = hp_focus < hp_max(config)[np.maximum(focus, 0)]
    mend = focus_mate & (cast_choice == CAST_HEAL) & starts & close & injured
    heal_fixed = np.where(mend, 1.0, np.where(focus_mate & melee & edge, -5.0, 0.0))
    return SituationTerms(r_dmg, r_heal, dmg_fixed, heal_fixed)



def subrewards(state: ArenaState, config: ArenaConfig, paper: SituationTerms,
               events: StepEvents, names: tuple[str, ...] = ALL_SUBREWARDS) -> np.ndarray:
    """(A, U, len(names)): the named sub-rewards (from ``ALL_SUBREWARDS``), in that order.

    ``paper`` is ``paper_subrewards`` of the situation the actions were taken in; the event
    features and the death charge come from ``events`` and the state after the step."""
    out = np.empty(paper.dmg.shape + (len(names),))
    if names == ("dmg", "heal"):  # the paper's set, every step of training
        out[..., 0], out[..., 1] = paper.dmg, paper.heal
        return out
    team = (np.arange(U) >= 3).astype(int)
    for k, name in enumerate(names):
        if name in ("dmg", "heal"):
            out[..., k] = paper.dmg if name == "dmg" else paper.heal
        elif name == "dmg_fixed":
            # The step's term, then every step the dead unit will not live charged at -1
            # (state.t already counts this step, so max_steps - t steps are left).
            left = (config.max_steps - state.t)[:, None]
            out[..., k] = paper.dmg_fixed - np.where(events.died[:, :U], left, 0)
        elif name == "heal_fixed":
            out[..., k] = paper.heal_fixed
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
