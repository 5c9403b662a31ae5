import numpy as np
import pytest
import torch

from arena import ArenaConfig, VectorArena

FAR = 18.0  # a corner far from the action, where bystanders wait


@pytest.fixture
def hybrid_arena():
    """One arena taking Derk's hybrid actions, so tests can command exact moves."""

    def make(**overrides) -> VectorArena:
        env = VectorArena(1, ArenaConfig(action_mode="hybrid", **overrides), seed=0)
        env.reset()
        return env

    return make


def idle(n: int = 6) -> np.ndarray:
    """Hybrid actions that do nothing: no move, no turn, no chase, no cast, keep focus."""
    return np.zeros((n, 5))


def spread_positions(**units) -> np.ndarray:
    """Unit positions with the named units placed and the rest parked far apart."""
    pos = np.array([[-FAR, FAR], [-FAR, FAR - 3], [-FAR, FAR - 6],
                    [FAR, -FAR], [FAR, -FAR + 3], [FAR, -FAR + 6]], float)
    for u, p in units.items():
        pos[int(u[1:])] = p
    return pos


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """The policies' batches are small: one torch thread is many times faster on a shared
    2-core machine than two that wait on each other."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
