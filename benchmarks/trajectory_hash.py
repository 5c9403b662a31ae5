"""A fingerprint of the engine's behaviour, for refactors that must not change any number.

    python benchmarks/trajectory_hash.py

Plays 400 random steps (autoreset included) in 8 arenas of each configuration below and
prints the SHA-256 of everything the engine produced: observations, sub-rewards, rewards,
terminations, truncations, masks, the whole state and the step's events. Run it before and
after a change on the same machine: equal hashes mean bit-identical episodes. (Across
machines the hash may differ: libm's transcendental functions are not bit-reproducible.)
"""

from __future__ import annotations

import hashlib

import numpy as np

from arena import VectorArena
from arena.config import PAPER

# The "all sub-rewards" configuration is pinned to the 11 names ALL_SUBREWARDS held when the
# fingerprint was first taken: names added since (dmg_fixed, heal_fixed: issue 12) would
# change the hash without any engine change. NEW_SUBREWARDS fingerprints them separately
# (``--new``), so the printed default compares like with like.
ALL_SUBREWARDS_V1 = (
    "dmg", "heal",
    "damage_to_units", "damage_to_statue", "hp_healed", "kills", "deaths",
    "damage_taken", "statue_damage_taken", "time_home_territory", "time_away_territory",
)
NEW_SUBREWARDS = ("dmg_fixed", "heal_fixed")
CONFIGS = {
    "paper": PAPER,
    "pistol": PAPER.replace(loadout=("Pistol", None, "HealingGland")),
    "all sub-rewards": PAPER.replace(subrewards=ALL_SUBREWARDS_V1),
    "hybrid actions": PAPER.replace(action_mode="hybrid"),
    "lifesteal": PAPER.replace(loadout=("BloodClaws", None, "HealingGland")),
}
EVENTS = ("fired", "fired_slot", "fired_target", "aborted", "damage_to_units",
          "damage_to_statue", "hp_healed", "kills", "died", "damage_taken")


def fingerprint(steps: int = 400, num_arenas: int = 8, configs: dict | None = None) -> str:
    digest = hashlib.sha256()

    def feed(*arrays: np.ndarray) -> None:
        for x in arrays:
            digest.update(np.ascontiguousarray(x).tobytes())

    for k, config in enumerate((CONFIGS if configs is None else configs).values()):
        env = VectorArena(num_arenas, config=config, seed=k)
        rng = np.random.default_rng(k)
        feed(env.reset())
        n = env.num_agents
        for _ in range(steps):
            if config.action_mode == "discrete":
                actions = rng.integers(0, env.action_nvec, size=(n, 5))
            else:
                actions = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(0, 1, n),
                                           rng.integers(0, 4, n), rng.integers(0, 8, n)])
            b = env.step(actions)
            feed(b.obs, b.subrewards, b.rewards, b.terminated, b.truncated, b.active,
                 b.episode_start, b.action_mask)
            feed(*(v for _, v in sorted(env.state.__dict__.items())))
            feed(*(getattr(env.last_events, name) for name in EVENTS))
    return digest.hexdigest()


if __name__ == "__main__":
    import sys

    if "--new" in sys.argv[1:]:  # the sub-rewards added since the fingerprint was first taken
        print(fingerprint(configs={"new sub-rewards": PAPER.replace(subrewards=NEW_SUBREWARDS)}))
    else:
        print(fingerprint())
