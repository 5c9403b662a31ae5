"""Same seed, same episode, bit for bit, in fresh processes."""

import hashlib
import subprocess
import sys

import numpy as np

from arena import VectorArena

SCRIPT = """
import hashlib, numpy as np
from arena import VectorArena
env = VectorArena(4, seed=123)
h = hashlib.sha256(env.reset().tobytes())
rng = np.random.default_rng(9)
for _ in range(300):
    b = env.step(rng.integers(0, env.action_nvec, size=(env.num_agents, 5)))
    for arr in (b.obs, b.subrewards, b.rewards, b.terminated, b.truncated, env.state.pos):
        h.update(arr.tobytes())
print(h.hexdigest())
"""


def digest_in_fresh_process() -> str:
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         check=True)
    return out.stdout.strip()


def test_two_fresh_processes_produce_identical_episodes():
    first, second = digest_in_fresh_process(), digest_in_fresh_process()
    assert len(first) == 64 and first == second


def test_different_seeds_differ():
    def digest(seed):
        env = VectorArena(1, seed=seed)
        return hashlib.sha256(env.reset().tobytes()).hexdigest()

    assert digest(1) != digest(2)


def test_reset_with_seed_replays_the_episode():
    env = VectorArena(2, seed=0)
    rng = np.random.default_rng(0)
    acts = rng.integers(0, env.action_nvec, size=(20, env.num_agents, 5))
    runs = []
    for _ in range(2):
        obs = [env.reset(seed=77)]
        obs += [env.step(a).obs for a in acts]
        runs.append(np.stack(obs))
    assert np.array_equal(runs[0], runs[1])


def test_state_dict_resumes_bit_for_bit():
    env = VectorArena(3, seed=5)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(150):  # play one whole episode: state_dict needs an episode boundary
        env.step(rng.integers(0, env.action_nvec, size=(18, 5)))
    saved = env.state_dict()
    acts = rng.integers(0, env.action_nvec, size=(160, 18, 5))
    first = [env.step(a).obs for a in acts]
    other = VectorArena(3, seed=99)
    other.reset()
    other.load_state_dict(saved)
    assert all(np.array_equal(a, other.step(x).obs) for a, x in zip(first, acts, strict=True))


def test_state_dict_refused_mid_episode():
    env = VectorArena(1, seed=0)
    env.reset()
    env.step(np.zeros((6, 5), np.int64))
    import pytest

    with pytest.raises(ValueError, match="step 0"):
        env.state_dict()
