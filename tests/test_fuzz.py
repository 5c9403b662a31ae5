"""Thousands of random steps: HP in range, units inside the field, observations in bounds."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from arena import ArenaConfig, VectorArena
from arena.observe import OBS_HIGH, OBS_LOW


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), action_seed=st.integers(0, 2**32 - 1),
       loadout=st.sampled_from([("Talons", None, "HealingGland"),
                                ("Pistol", None, "HealingGland"),
                                ("Cleavers", None, None)]),
       bias=st.integers(0, 4))
def test_random_play_keeps_every_invariant(seed, action_seed, loadout, bias):
    env = VectorArena(4, ArenaConfig(loadout=loadout), seed=seed)
    obs = env.reset()
    rng = np.random.default_rng(action_seed)
    limit = env.config.half_size - env.config.unit_radius + 1e-9
    for _ in range(160):
        acts = rng.integers(0, env.action_nvec, size=(env.num_agents, 5))
        acts[:, 0] = np.maximum(acts[:, 0], bias)  # some runs charge forward hard
        b = env.step(acts)
        st_ = env.state
        assert np.all((st_.hp >= 0) & (st_.hp <= 100))
        assert np.all(np.abs(st_.pos[:, :6]) <= limit)
        for arr in (b.obs, b.subrewards, b.rewards):
            assert np.all(np.isfinite(arr))
        assert np.all(b.obs >= OBS_LOW) and np.all(b.obs <= OBS_HIGH)
        assert np.all(b.action_mask.reshape(-1, 27)[:, [0, 5, 10, 15, 19]])
    assert obs.dtype == np.float32
