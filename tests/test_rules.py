"""The game rules, each checked in a situation built by hand (hybrid actions, exact moves)."""

import numpy as np
import pytest
from conftest import idle, spread_positions

from arena.actions import CAST_HEAL as HEAL
from arena.actions import CAST_MELEE as MELEE
from arena.actions import FOCUS_ENEMY1, FOCUS_ENEMY_STATUE, FOCUS_OWN_STATUE
from arena.config import PAPER_SUBREWARDS
from arena.rewards import paper_subrewards
from arena.situation import Situation

FOCUS_FRIEND1 = FOCUS_OWN_STATUE + 1  # a5 = 2: the first teammate


def setup(env, hp=None, **units):
    headings = np.zeros(6)
    env.place(0, spread_positions(**units), headings, hp)


def cast(env, unit, slot, focus, steps=1):
    for _ in range(steps):
        a = idle()
        a[unit, 3], a[unit, 4] = slot, focus
        env.step(a)
        focus = 0  # keep it afterwards


def test_melee_hits_within_range_and_arc(hybrid_arena):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u3=(1.6, 0))
    cast(env, 0, MELEE, FOCUS_ENEMY1, steps=3)  # Talons fire 20 game steps = 3 env steps later
    assert env.state.hp[0, 3] == pytest.approx(70.0)
    assert env.last_events.damage_to_units[0, 0] == pytest.approx(30.0)


@pytest.mark.parametrize("target", [(2.5, 0.0), (1.2, 1.5)], ids=["out_of_range", "outside_arc"])
def test_melee_misses_out_of_range_or_arc(hybrid_arena, target):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u3=target)
    cast(env, 0, MELEE, FOCUS_ENEMY1, steps=5)
    assert env.state.focus[0, 0] == 3  # the target is focusable (in front, in range)
    assert env.state.hp[0, 3] == 100.0


def test_hand_edited_state_counts_after_refresh(hybrid_arena):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u3=(1.6, 0))
    env.step(idle())  # the step leaves what the next one reads (ready slots...) computed
    env.state.cooldown_left[0, 0, 0] = 100.0  # Talons on cooldown, edited by hand
    env.refresh()
    cast(env, 0, MELEE, FOCUS_ENEMY1, steps=1)
    assert env.state.cast_slot[0, 0] == -1 and env.state.focus[0, 0] == 3  # no cast started
    assert not env.action_mask()[0, 16]


def test_wrap_angle_is_the_float_modulo_in_its_range():
    from arena.layout import wrap_angle

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-3 * np.pi, 3 * np.pi, 100_000),
                        [-2 * np.pi, 2 * np.pi, -np.pi, np.pi, 0.0, -0.0, 1e-300, -1e-300,
                         np.nextafter(np.pi, 0), np.nextafter(-np.pi, 0),
                         np.nextafter(3 * np.pi, 0), np.nextafter(-3 * np.pi, 0)]])
    expected = (x + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_array_equal(wrap_angle(x).view(np.int64), expected.view(np.int64))


def test_cast_aborted_when_target_leaves_range(hybrid_arena):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u3=(1.6, 0))
    cast(env, 0, MELEE, FOCUS_ENEMY1, steps=1)
    assert env.state.cast_left[0, 0] > 0
    a = idle()
    a[3, 0] = -1.0  # the target backs off... it faces away from us, so it walks backwards
    env.state.heading[0, 3] = np.pi  # face the attacker: moving backwards leaves range
    env.refresh()
    env.step(a)
    env.step(a)
    assert env.state.hp[0, 3] == 100.0
    assert env.state.cast_slot[0, 0] == -1


def test_heal_restores_exactly_its_amount_and_never_above_max(hybrid_arena):
    env = hybrid_arena(unit_hp=400.0)
    setup(env, hp=[400, 50, 400, 400, 400, 400, 100, 100], u0=(0, 0), u1=(1.5, 0))
    cast(env, 0, HEAL, FOCUS_FRIEND1, steps=20)  # 120 game steps of healing, 15+ env steps
    assert env.state.hp[0, 1] == pytest.approx(170.0)

    env = hybrid_arena()
    setup(env, hp=[100, 90, 100, 100, 100, 100, 100, 100], u0=(0, 0), u1=(1.5, 0))
    healed = 0.0
    for i in range(20):
        cast(env, 0, HEAL, FOCUS_FRIEND1 if i == 0 else 0)
        healed += env.last_events.hp_healed[0, 0]
        assert env.state.hp[0, 1] <= 100.0
    assert env.state.hp[0, 1] == 100.0
    assert healed == pytest.approx(10.0)  # over-healing counts for nothing


def test_heal_cooldown_holds(hybrid_arena):
    env = hybrid_arena()
    setup(env, hp=[100, 10, 100, 100, 100, 100, 100, 100], u0=(0, 0), u1=(1.5, 0))
    cast(env, 0, HEAL, FOCUS_FRIEND1)
    starts = []
    for step in range(1, 40):
        before = env.state.cooldown_left[0, 0, 2]
        cast(env, 0, HEAL, 0)
        if env.state.cooldown_left[0, 0, 2] > before:
            starts.append(step)
    # 240 game steps of cooldown = 30 env steps after the first cast started.
    assert starts == [30]


def test_casting_blocks_movement(hybrid_arena):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u3=(1.6, 0))
    a = idle()
    a[0] = [1.0, 1.0, 0.0, MELEE, FOCUS_ENEMY1]
    env.step(a)
    assert np.allclose(env.state.pos[0, 0], [0, 0]) and env.state.heading[0, 0] == 0.0
    a[0, 3:] = 0
    env.step(a)
    assert np.allclose(env.state.pos[0, 0], [0, 0])
    for _ in range(6):  # the cast (3 steps) and wind-down (30 game steps) end
        env.step(a)
    assert env.state.pos[0, 0, 0] != 0.0


def test_movement_speed_and_turn_rate(hybrid_arena):
    env = hybrid_arena()
    setup(env, u0=(0, 0))
    a = idle()
    a[0, 0] = 1.0
    env.step(a)
    assert env.state.pos[0, 0, 0] == pytest.approx(12.0 * 8 / 60, rel=1e-6)
    a[0] = [0.0, 1.0, 0.0, 0, 0]
    env.step(a)
    assert env.state.heading[0, 0] == pytest.approx(0.15 * 8)


@pytest.mark.parametrize("where", ["behind", "far"])
def test_focus_dropped_out_of_range_or_behind(hybrid_arena, where):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u3=(5, 0))
    cast(env, 0, 0, FOCUS_ENEMY1)
    assert env.state.focus[0, 0] == 3
    if where == "behind":
        env.state.heading[0, 0] = np.pi
        env.place(0)
    else:
        env.place(0, spread_positions(u0=(-19, -19), u3=(19, 19)))
    env.step(idle())
    assert env.state.focus[0, 0] == -1


def test_dead_unit_cannot_act(hybrid_arena):
    env = hybrid_arena()
    setup(env, hp=[100, 100, 100, 20, 100, 100, 100, 100], u0=(0, 0), u3=(1.6, 0))
    cast(env, 0, MELEE, FOCUS_ENEMY1, steps=3)
    assert not env.state.alive[0, 3]
    batch_pos = env.state.pos[0, 3].copy()
    a = idle()
    a[3] = [1.0, 1.0, 1.0, MELEE, FOCUS_ENEMY1]
    batch = env.step(a)
    assert not batch.active[3] and np.all(batch.subrewards[3] == 0)
    assert np.array_equal(env.state.pos[0, 3], batch_pos)
    assert env.state.cast_slot[0, 3] == -1 and env.state.hp[0, 0] == 100.0


def test_statue_dies_and_stays_destroyed(hybrid_arena):
    env = hybrid_arena()
    setup(env, hp=[100] * 6 + [100, 10], u0=(13 - 2.0, 13))
    cast(env, 0, MELEE, FOCUS_ENEMY_STATUE, steps=3)
    assert not env.state.alive[0, 7] and env.state.hp[0, 7] == 0.0
    assert env.state.score[0].tolist() == [13.0, 0.0]
    for _ in range(10):
        env.step(idle())
    assert not env.state.alive[0, 7] and env.state.hp[0, 7] == 0.0


def test_statue_regenerates_25_hp_per_episode(hybrid_arena):
    env = hybrid_arena()
    setup(env, hp=[100] * 6 + [50, 100])
    for _ in range(60):
        env.step(idle())
    assert env.state.hp[0, 6] == pytest.approx(50 + 25 * 60 / 150)
    assert env.state.hp[0, 7] == 100.0


# ---------------------------------------------------------------- equations 10 and 11
def paper_rewards(env, unit, cast_choice):
    st = env.state
    choice = np.zeros((1, 6), int)
    choice[0, unit] = cast_choice
    terms = paper_subrewards(st, Situation.of_state(st, env.config), env.config, choice)
    return terms.dmg[0, unit], terms.heal[0, unit]


def min_enemy_distance(env, unit=0):
    d = np.linalg.norm(env.state.pos[0, 3:6] - env.state.pos[0, unit], axis=1) / 30
    return np.minimum(d, 1.0).min()


@pytest.mark.parametrize(
    "dist, bearing, cast_choice, expect",
    [
        (1.8, 0.0, MELEE, "bonus"),  # d_f 0.06 < 0.072, rho 0 < 0.24
        (1.8, 0.7, MELEE, "bonus"),  # rho = 0.7/pi = 0.223 < 0.24
        (1.8, 0.8, MELEE, "plain"),  # rho 0.255 >= 0.24
        (2.3, 0.0, MELEE, "plain"),  # d_f 0.0767 >= 0.072
        (2.0, 0.0, HEAL, "penalty"),  # 0.06 < 0.0667 < 0.072 and rho < 0.2
        (1.5, 0.0, HEAL, "plain"),  # d_f 0.05 <= 0.06: no penalty
        (2.0, 0.0, 0, "plain"),
    ],
)
def test_r_dmg_cases(hybrid_arena, dist, bearing, cast_choice, expect):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u3=(dist * np.cos(bearing), dist * np.sin(bearing)))
    env.state.focus[0, 0] = 3
    r_dmg, r_heal = paper_rewards(env, 0, cast_choice)
    m = min_enemy_distance(env)
    value = {"bonus": 0.1 - m, "penalty": -0.5 - m, "plain": -m}[expect]
    assert r_dmg == pytest.approx(value, abs=1e-9)
    assert r_heal == 0.0


@pytest.mark.parametrize(
    "dist, bearing, cast_choice, value",
    [
        (1.5, 0.0, HEAL, 1.0),
        (2.1, 0.7, HEAL, 1.0),  # d_f 0.07, rho 0.223
        (2.1, 0.8, HEAL, 0.0),  # rho 0.255
        (2.0, 0.0, MELEE, -5.0),  # 0.06 < d_f < 0.072, rho < 0.2
        (2.0, 0.65, MELEE, 0.0),  # rho 0.207 >= 0.2
        (1.5, 0.0, MELEE, 0.0),  # d_f 0.05
        (2.5, 0.0, HEAL, 0.0),
    ],
)
def test_r_heal_cases(hybrid_arena, dist, bearing, cast_choice, value):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u1=(dist * np.cos(bearing), dist * np.sin(bearing)))
    env.state.focus[0, 0] = 1
    r_dmg, r_heal = paper_rewards(env, 0, cast_choice)
    assert r_heal == pytest.approx(value)
    assert r_dmg == pytest.approx(-min_enemy_distance(env))  # no enemy focused: plain


def test_focus_on_statue_earns_neither_bonus(hybrid_arena):
    env = hybrid_arena()
    setup(env, u0=(13 - 1.8, 13))
    env.state.focus[0, 0] = 7
    r_dmg, r_heal = paper_rewards(env, 0, MELEE)
    assert r_dmg == pytest.approx(-min_enemy_distance(env)) and r_heal == 0.0


def test_presses_while_busy_or_on_cooldown_earn_nothing(hybrid_arena):
    env = hybrid_arena()
    setup(env, u0=(0, 0), u1=(1.5, 0))
    env.state.focus[0, 0] = 1
    assert paper_rewards(env, 0, HEAL)[1] == 1.0
    env.state.cooldown_left[0, 0, 2] = 100
    assert paper_rewards(env, 0, HEAL)[1] == 0.0
    env.state.cooldown_left[0, 0, 2] = 0
    env.state.winddown_left[0, 0] = 10  # busy
    assert paper_rewards(env, 0, HEAL)[1] == 0.0


def test_reward_is_judged_where_the_action_was_taken(hybrid_arena):
    """A heal pressed facing a teammate at 2 units earns r_heal on that step, even though the
    unit's chase then moves it; and it really heals (the cast starts)."""
    env = hybrid_arena(subrewards=PAPER_SUBREWARDS)  # the paper's r_heal, equation 11
    setup(env, hp=[100, 50, 100, 100, 100, 100, 100, 100], u0=(0, 0), u1=(2.0, 0))
    a = idle()
    a[0] = [0.0, 0.0, 1.0, HEAL, FOCUS_FRIEND1]
    batch = env.step(a)
    assert batch.subrewards[0, 1] == 1.0
    assert env.state.cooldown_left[0, 0, 2] > 0
