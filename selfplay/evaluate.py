"""How a contextual policy plays against the heuristic bots, at chosen reward weights.

The evidence that a policy is contextual (issue: damage dealt rises with w_dmg, healing falls):
for every w_dmg in a grid, ``episodes`` arenas where unit 0 (home_0) follows the policy with
w = (w_dmg, 1 - w_dmg) and the other five units are :class:`HeuristicBot`. All grid points run
in one batch of arenas, so the whole table costs one 150-step pass.

Any sub-rewards work: "w_dmg" is the weight of the first sub-reward (the rest share 1 - w_dmg
equally), and damage dealt and HP healed come from the engine's events
(``batch.info["events"]``), which exist whatever phi is; each row also holds the return
``r_<name>`` of every sub-reward.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from arena import DEFAULT, ArenaConfig, VectorArena
from arena.actions import HEAL_SLOT, MELEE_SLOT
from arena.layout import U
from arena.protocol import Policy
from arena.rollout import Rollout
from selfplay.bots import HeuristicBot

W_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)


def first_weight_line(w_first: np.ndarray, k: int) -> np.ndarray:
    """(len, K) weights: ``w_first`` on the first sub-reward, the rest sharing 1 - w_first
    (for K = 2, w = (w_dmg, 1 - w_dmg))."""
    w_first = np.asarray(w_first, float)
    out = np.repeat(((1 - w_first) / max(k - 1, 1))[:, None], k, axis=1)
    out[:, 0] = w_first
    return out


def evaluate_contextual(policy: Policy, w_dmg: Sequence[float] = W_GRID, episodes: int = 64,
                        seed: int = 0, config: ArenaConfig = DEFAULT) -> list[dict]:
    """One row per w_dmg: the learner's mean damage dealt, HP healed, casts, returns, wins."""
    grid = np.asarray(w_dmg, float)
    names = config.subrewards
    n = len(grid) * episodes
    env = VectorArena(n, config, seed=seed, autoreset=False)
    obs = env.reset()
    learner = np.arange(n) * U
    weights = np.full((env.num_agents, len(names)), 1.0 / len(names))
    weights[learner] = first_weight_line(np.repeat(grid, episodes), len(names))
    env.set_weights(weights)
    bots = np.setdiff1d(np.arange(env.num_agents), learner)
    rollout = Rollout(env, [(learner, policy), (bots, HeuristicBot())])
    rollout.attach(obs, env.action_mask())
    totals = {k: np.zeros(n) for k in ("damage", "healed", "heals", "melee")}
    totals.update({f"r_{name}": np.zeros(n) for name in names})
    for step in rollout.play(config.max_steps):
        batch = step.batch
        ev = batch.info["events"]
        totals["damage"] += ev.damage_dealt[:, 0]
        totals["healed"] += ev.hp_healed[:, 0]
        totals["heals"] += ev.fired[:, 0] & (ev.fired_slot[:, 0] == HEAL_SLOT)
        totals["melee"] += ev.fired[:, 0] & (ev.fired_slot[:, 0] == MELEE_SLOT)
        for k, name in enumerate(names):
            totals[f"r_{name}"] += batch.subrewards[learner, k]
    score = env.state.score
    win = score[:, 0] > score[:, 1]
    rows = []
    for i, w in enumerate(grid):
        sl = slice(i * episodes, (i + 1) * episodes)
        row = {"w_dmg": float(w), "episodes": episodes}
        row.update({k: float(v[sl].mean()) for k, v in totals.items()})
        row["win_rate"] = float(win[sl].mean())
        row["survived"] = float(env.state.alive[sl, 0].mean())
        rows.append(row)
    return rows


def win_rate(policy: Policy, w: Sequence[float] | None = None, episodes: int = 32,
             seed: int = 0, config: ArenaConfig = DEFAULT) -> float:
    """Share of episodes a team of three policy units (weights ``w``; default one-hot on the
    first sub-reward, the paper's attacker) wins against three heuristic bots, by Derk's
    score (unit kill 4, statue kill 13)."""
    env = VectorArena(episodes, config, seed=seed, autoreset=False)
    obs = env.reset()
    env.set_weights(np.eye(len(config.subrewards))[0] if w is None else np.asarray(w, float))
    home = (np.arange(env.num_agents) % U) < 3
    rollout = Rollout(env, [(np.flatnonzero(home), policy),
                            (np.flatnonzero(~home), HeuristicBot())])
    rollout.attach(obs, env.action_mask())
    for _ in rollout.play(config.max_steps):
        pass
    return float(np.mean(env.state.score[:, 0] > env.state.score[:, 1]))


def contextual_checks(rows: list[dict]) -> dict[str, bool | float]:
    """The issue's criteria: 3x ratios at the ends of the grid and monotone trends."""
    dmg = np.array([r["damage"] for r in rows])
    heal = np.array([r["healed"] for r in rows])
    tiny = 1e-9
    return {
        "damage_ratio": float(dmg[-1] / max(dmg[0], tiny)),
        "heal_ratio": float(heal[0] / max(heal[-1], tiny)),
        "damage_monotone": bool(np.all(np.diff(dmg) >= 0)),
        "heal_monotone": bool(np.all(np.diff(heal) <= 0)),
    }


def format_table(rows: list[dict]) -> str:
    head = (f"{'w_dmg':>5} {'damage dealt':>12} {'HP healed':>9} {'melee hits':>10} "
            f"{'heals cast':>10} {'win rate':>8} {'survived':>8}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['w_dmg']:>5.2f} {r['damage']:>12.1f} {r['healed']:>9.1f} "
                     f"{r['melee']:>10.2f} {r['heals']:>10.2f} {r['win_rate']:>8.2f} "
                     f"{r['survived']:>8.2f}")
    return "\n".join(lines)
