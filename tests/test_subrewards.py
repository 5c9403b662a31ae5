"""The two readings of equations 10 and 11: literal ("dmg", "heal") and gaming-proof
("dmg_fixed", "heal_fixed"), case by case in hand-built situations, plus a death mid-episode
and the farming the fixed reading stops (issue 12)."""

import numpy as np
import pytest
from conftest import idle, spread_positions

from arena import VectorArena
from arena.actions import (
    CAST_HEAL,
    CAST_MELEE,
    CAST_NONE,
    FOCUS_ENEMY1,
    FOCUS_KEEP,
    FOCUS_OWN_STATUE,
    HEAL_SLOT,
)
from arena.config import ArenaConfig
from arena.layout import U
from arena.rewards import paper_subrewards, subreward_bounds
from arena.rules import castable, free_to_act, geometry, slot_ready, start_casts
from arena.situation import Situation

FOCUS_MATE1 = FOCUS_OWN_STATUE + 1  # a5 = 2: the first teammate
NAMES = ("dmg", "heal", "dmg_fixed", "heal_fixed")
UNIT1, UNIT3 = 1, 3  # entity index of the first teammate and the first enemy of unit 0


def arena(**overrides) -> VectorArena:
    env = VectorArena(1, ArenaConfig(action_mode="hybrid", subrewards=NAMES, **overrides),
                      seed=0)
    env.reset()
    return env


def place(env, hp=None, **units) -> None:
    env.place(0, spread_positions(**units), np.zeros(6), hp)


def terms_of(env, cast_choice, unit=0):
    """(dmg, heal, dmg_fixed, heal_fixed) of ``unit`` ordering ``cast_choice`` now."""
    choice = np.zeros((1, U), int)
    choice[0, unit] = cast_choice
    t = paper_subrewards(env.state, Situation.of_state(env.state, env.config), env.config,
                         choice)
    return t.dmg[0, unit], t.heal[0, unit], t.dmg_fixed[0, unit], t.heal_fixed[0, unit]


def min_enemy_distance(env, unit=0):
    d = np.linalg.norm(env.state.pos[0, 3:6] - env.state.pos[0, unit], axis=1) / 30
    return np.minimum(d, 1.0).min()


def polar(dist, bearing):
    return (dist * np.cos(bearing), dist * np.sin(bearing))


@pytest.mark.parametrize(
    "dist, bearing, cast_choice, literal, fixed",
    [
        (1.8, 0.0, CAST_MELEE, "bonus", "bonus"),  # in Talons' 2.0 and the arc: a real attack
        (1.8, 0.7, CAST_MELEE, "bonus", "bonus"),  # rho 0.223 < 0.24, 0.7 rad in the arc
        (1.8, 0.8, CAST_MELEE, "plain", "plain"),  # rho 0.255: neither
        (2.05, 0.0, CAST_MELEE, "bonus", "plain"),  # 2.0 < d <= 2.16: pressed, cannot reach
        (2.15, 0.0, CAST_MELEE, "bonus", "plain"),  # d_f 0.0717 < 0.072, out of range
        (2.2, 0.0, CAST_MELEE, "plain", "plain"),  # d_f 0.0733 >= 0.072
        (2.0, 0.0, CAST_HEAL, "penalty", "penalty"),  # heal pressed at an enemy, in the ring
        (1.5, 0.0, CAST_HEAL, "plain", "plain"),  # d_f 0.05 <= 0.06: no penalty
        (2.0, 0.0, CAST_NONE, "plain", "plain"),
    ],
)
def test_dmg_cases(dist, bearing, cast_choice, literal, fixed):
    env = arena()
    place(env, u0=(0, 0), u3=polar(dist, bearing))
    env.state.focus[0, 0] = UNIT3
    dmg, heal, dmg_fixed, heal_fixed = terms_of(env, cast_choice)
    m = min_enemy_distance(env)
    value = {"bonus": 0.1 - m, "penalty": -0.5 - m, "plain": -m}
    assert dmg == pytest.approx(value[literal], abs=1e-12)
    assert dmg_fixed == pytest.approx(value[fixed], abs=1e-12)
    assert heal == heal_fixed == 0.0


@pytest.mark.parametrize(
    "dist, bearing, cast_choice, mate_hp, literal, fixed",
    [
        (1.5, 0.0, CAST_HEAL, 50, 1.0, 1.0),  # a heal that starts on an injured teammate
        (1.5, 0.0, CAST_HEAL, 100, 1.0, 0.0),  # full HP: the paper's text says no reward
        (2.1, 0.7, CAST_HEAL, 50, 1.0, 1.0),  # d_f 0.07, rho 0.223
        (2.1, 0.8, CAST_HEAL, 50, 0.0, 0.0),  # rho 0.255, outside the arc too
        (2.5, 0.0, CAST_HEAL, 50, 0.0, 0.0),  # the heal starts (range 15) but is not close
        (2.0, 0.0, CAST_MELEE, 50, -5.0, -5.0),  # melee pressed at a teammate, in the ring
        (2.0, 0.65, CAST_MELEE, 50, 0.0, 0.0),  # rho 0.207 >= 0.2
        (1.5, 0.0, CAST_MELEE, 50, 0.0, 0.0),  # d_f 0.05: inside the ring
    ],
)
def test_heal_cases(dist, bearing, cast_choice, mate_hp, literal, fixed):
    env = arena()
    place(env, hp=[100, mate_hp] + [100] * 6, u0=(0, 0), u1=polar(dist, bearing))
    env.state.focus[0, 0] = UNIT1
    dmg, heal, dmg_fixed, heal_fixed = terms_of(env, cast_choice)
    assert heal == literal and heal_fixed == fixed
    assert dmg == dmg_fixed == pytest.approx(-min_enemy_distance(env))


def test_busy_or_cooling_slots_and_statues_earn_no_bonus():
    env = arena()
    place(env, hp=[100, 50] + [100] * 6, u0=(0, 0), u1=(1.5, 0))
    env.state.focus[0, 0] = UNIT1
    env.state.cooldown_left[0, 0, HEAL_SLOT] = 100
    assert terms_of(env, CAST_HEAL)[1::2] == (0.0, 0.0)
    env.state.cooldown_left[0, 0, HEAL_SLOT] = 0
    env.state.winddown_left[0, 0] = 10  # busy
    assert terms_of(env, CAST_HEAL)[1::2] == (0.0, 0.0)
    env = arena()
    place(env, u0=(13 - 1.8, 13))
    env.state.focus[0, 0] = 7  # the enemy statue
    dmg, heal, dmg_fixed, heal_fixed = terms_of(env, CAST_MELEE)
    assert dmg == dmg_fixed == pytest.approx(-min_enemy_distance(env))
    assert heal == heal_fixed == 0.0


def press(env, steps, cast_choice, focus):
    """Unit 0 orders ``cast_choice`` at ``focus`` (then keeps it) every step; returns the
    per-step phi of unit 0 and the steps on which its cast started."""
    phis, starts = [], []
    for _ in range(steps):
        before = env.state.cast_left[0, 0]
        a = idle()
        a[0, 3], a[0, 4] = cast_choice, focus
        phis.append(env.step(a).subrewards[0].astype(float))
        # A heal (5 game steps) fires within the step it starts in; Talons (20) do not.
        began = env.state.cast_left[0, 0] > 0 or env.last_events.fired[0, 0]
        starts.append(before <= 0 and began)
        focus = FOCUS_KEEP
    return np.array(phis), np.array(starts)


def test_pressing_melee_just_out_of_reach_farms_only_the_literal_bonus():
    env = arena()
    place(env, u0=(0, 0), u3=(2.1, 0))
    phi, starts = press(env, 12, CAST_MELEE, FOCUS_ENEMY1)
    assert not starts.any() and env.state.hp[0, UNIT3] == 100  # nobody was hit
    k = {n: i for i, n in enumerate(NAMES)}
    assert np.allclose(phi[:, k["dmg"]] - phi[:, k["dmg_fixed"]], 0.1)  # +0.1 every step


def test_a_real_attack_earns_the_bonus_once_per_cast():
    env = arena()
    place(env, u0=(0, 0), u3=(1.6, 0))
    phi, starts = press(env, 14, CAST_MELEE, FOCUS_ENEMY1)
    k = {n: i for i, n in enumerate(NAMES)}
    bonus = np.isclose(phi[:, k["dmg_fixed"]] + min_enemy_distance(env), 0.1)
    assert 2 <= starts.sum() < 14 and np.array_equal(bonus, starts)
    assert np.allclose(phi[:, k["dmg"]], phi[:, k["dmg_fixed"]])  # the readings agree here
    assert env.state.hp[0, UNIT3] < 100


def test_healing_a_teammate_at_full_hp_pays_only_the_literal_reward():
    env = arena()
    place(env, u0=(0, 0), u1=(1.5, 0))
    phi, starts = press(env, 1, CAST_HEAL, FOCUS_MATE1)
    assert starts.all() and env.last_events.hp_healed[0, 0] == 0.0
    assert phi[0, NAMES.index("heal")] == 1.0 and phi[0, NAMES.index("heal_fixed")] == 0.0


def test_a_death_mid_episode_charges_every_step_left_as_far_from_the_enemy():
    """Unit 3 idles 10 steps next to unit 0, then dies to its Talons. Literally its dmg return
    stops at the few -min(d) it earned; the fixed return adds -1 for each step left, as if
    it had stood far from every enemy to the end, so dying cannot raise it."""
    env = arena()
    place(env, hp=[100] * 3 + [20] + [100] * 4, u0=(0, 0), u3=(1.6, 0))
    rows = []
    for _ in range(10):
        rows.append(env.step(idle()).subrewards[UNIT3].astype(float))
    a = idle()
    a[0, 3], a[0, 4] = CAST_MELEE, FOCUS_ENEMY1
    batch = None
    for step in range(11, 40):  # noqa: B007 (the step it dies on is read below)
        batch = env.step(a)
        a[0, 4] = FOCUS_KEEP
        rows.append(batch.subrewards[UNIT3].astype(float))
        if batch.terminated[UNIT3]:
            break
    t_death = step
    assert batch.terminated[UNIT3] and 11 < t_death < 20
    after = env.step(idle())
    assert not after.active[UNIT3] and np.all(after.subrewards[UNIT3] == 0)
    phi = np.array(rows)
    dmg, dmg_fixed = phi[:, NAMES.index("dmg")], phi[:, NAMES.index("dmg_fixed")]
    left = env.config.max_steps - t_death
    assert np.allclose(dmg_fixed[:-1], dmg[:-1])
    assert dmg_fixed[-1] == pytest.approx(dmg[-1] - left)
    # Alive, idle where it stood, the unit would have earned -min(d) = -1.6 / 30 each step:
    alive_return = dmg.sum() + left * (-1.6 / 30)
    assert dmg.sum() > alive_return  # the literal reading pays for dying...
    assert dmg_fixed.sum() < alive_return  # ...the fixed one does not
    assert dmg_fixed.sum() == pytest.approx(dmg.sum() - left)  # dead = far (min(d) = 1)


def test_a_unit_alive_at_the_time_limit_is_charged_nothing():
    env = arena(max_steps=5)
    place(env, u0=(0, 0), u3=(1.6, 0))
    for _ in range(5):
        batch = env.step(idle())
    k = NAMES.index
    assert batch.truncated[0]
    assert np.allclose(batch.subrewards[:, k("dmg")], batch.subrewards[:, k("dmg_fixed")])


@pytest.mark.parametrize("loadout", [("Talons", None, "HealingGland"),
                                     ("Pistol", None, "HealingGland"),
                                     ("BloodClaws", None, "HealingGland")])
def test_castable_predicts_the_casts_the_rules_start(loadout):
    """``castable`` (what the fixed sub-rewards pay for) predicts exactly the casts
    ``rules.start_casts`` starts, in random situations of random play (every cast choice,
    every loadout's ranges)."""
    cfg = ArenaConfig(loadout=loadout, subrewards=NAMES)
    env = VectorArena(16, cfg, seed=3)
    env.reset()
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(120):
        st = env.state
        geo = geometry(st)
        choice = rng.integers(0, 4, size=(16, U))
        ready, at_focus = slot_ready(st, cfg, free_to_act(st)), geo.at(st.focus)
        predicted = castable(st, cfg, choice, ready, at_focus)
        started = start_casts(st.copy(), cfg, choice, ready, at_focus)
        assert np.array_equal(predicted, started)
        checked += int(started.sum())
        env.step(rng.integers(0, env.action_nvec, size=(env.num_agents, 5)))
    assert checked > 50  # the comparison saw many real starts, not only refusals


def test_random_play_stays_within_the_reward_space():
    cfg = ArenaConfig(subrewards=NAMES)
    env = VectorArena(16, cfg, seed=1)
    env.reset()
    low, high = subreward_bounds(cfg)
    rng = np.random.default_rng(1)
    for i in range(16):  # both teams in a 2-unit knot, low on HP: fights, heals and deaths
        pos = rng.uniform(-1.0, 1.0, size=(6, 2))
        env.place(i, pos, rng.uniform(-np.pi, np.pi, 6), [20.0] * 6 + [100.0, 100.0])
    died = 0
    for _ in range(300):
        b = env.step(rng.integers(0, env.action_nvec, size=(env.num_agents, 5)))
        assert np.all(b.subrewards >= low) and np.all(b.subrewards <= high)
        died += int(b.terminated.sum())
    assert died > 0
