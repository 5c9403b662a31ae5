"""A Gymnasium single-agent view of the arena: one controlled unit, five scripted ones."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import EzPickle

from arena.actions import ACTION_NVEC, split_mask
from arena.config import ArenaConfig
from arena.core import VectorArena
from arena.observe import OBS_HIGH, OBS_LOW
from arena.pettingzoo_env import AGENT_NAMES, make_config
from arena.protocol import Policy, check_simplex
from arena.render import render_arena
from arena.trained import check_policy_subrewards


class SingleAgentArena(gym.Env, EzPickle):
    """One unit of the battle arena as a Gymnasium env; the other five follow given policies.

    Observation space: ``Box(64 + K)`` float32, the unit's Derk features and its reward
    weights (as in the PettingZoo env). Action space: ``MultiDiscrete([5, 5, 5, 4, 8])``.
    Reward: ``w . phi`` of the controlled unit; ``info["subrewards"]`` holds phi and
    ``info["action_mask"]`` the allowed choices. Terminated when the unit dies; truncated at
    ``max_steps`` (150).

    Arguments:
        agent: which unit is controlled (``"home_0"`` by default).
        others: an :class:`arena.protocol.Policy` ``(obs (5, 64), w (5, K), mask) -> actions
            (5, 5)`` for the five other units at once (e.g. ``selfplay.HeuristicBot()`` or a
            trained contextual policy, which must have been trained on this arena's
            sub-rewards). By default they act uniformly at random, drawn from the env's
            seeded generator.
        policy: a trained policy whose arena this env plays (its checkpoint's
            ``arena_config``), as for ``arena.parallel_env(policy=...)``; e.g. the one that
            plays ``others``, or the one the controlled unit is compared with.
        weights: the controlled unit's reward weights (uniform by default); the others keep
            uniform weights unless ``other_weights`` (K,) is given.
        config, render_mode, and keyword overrides of ``ArenaConfig`` fields as for the
        PettingZoo env. The action format is always the discrete one.

    Copies: ``pickle`` and ``copy.deepcopy`` rebuild the env from its constructor arguments
    (``EzPickle``; ``others`` must then be picklable, as the toolkit's bots and policies are)
    and keep the weights now in force; a copy plays the same episodes for the same
    ``reset(seed=...)``, and the episode in progress is not copied. So
    ``gymnasium.vector.AsyncVectorEnv`` and SB3's ``SubprocVecEnv`` can run it in workers.

    Version history:
        v0: first release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 7.5}

    def __init__(self, agent: str = "home_0",
                 others: Policy | None = None,
                 weights: Any = None, other_weights: Any = None,
                 config: ArenaConfig | None = None, render_mode: str | None = None,
                 policy: Any = None, **overrides: Any) -> None:
        if agent not in AGENT_NAMES:
            raise ValueError(f"agent: expected one of {AGENT_NAMES}, got {agent!r}")
        self.config = make_config(config, overrides, policy)
        # A copy is rebuilt from the arena itself (see ArenaParallelEnv).
        EzPickle.__init__(self, agent=agent, others=others, weights=weights,
                          other_weights=other_weights, config=self.config,
                          render_mode=render_mode)
        if self.config.action_mode != "discrete":
            raise ValueError("SingleAgentArena supports action_mode='discrete' only")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.agent = agent
        self.index = AGENT_NAMES.index(agent)
        self.other_index = [i for i in range(6) if i != self.index]
        if others is not None and not callable(others):
            raise ValueError(f"others: expected a policy (obs, w, mask) -> actions, got "
                             f"{type(others).__name__}")
        check_policy_subrewards(others, self.config.subrewards, "others",
                                "build the env from it (SingleAgentArena(policy=...))")
        self.others = others
        k = len(self.config.subrewards)
        self.k = k
        self.core = VectorArena(1, self.config, autoreset=False)
        w = np.full((6, k), 1.0 / k)
        if other_weights is not None:
            w[:] = check_simplex(other_weights, k, "other_weights")
        if weights is not None:
            w[self.index] = check_simplex(weights, k, "weights")
        self.core.set_weights(w)
        self.observation_space = gym.spaces.Box(
            np.concatenate([OBS_LOW, np.zeros(k, np.float32)]),
            np.concatenate([OBS_HIGH, np.ones(k, np.float32)]), dtype=np.float32)
        self.action_space = gym.spaces.MultiDiscrete(ACTION_NVEC)

    def __getstate__(self) -> dict[str, Any]:
        # Constructor arguments and current weights, never the engine's pymunk objects.
        return {**EzPickle.__getstate__(self), "weights_now": self.core.weights.copy()}

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        weights = state.pop("weights_now", None)
        EzPickle.__setstate__(self, state)
        if weights is not None:
            self.core.set_weights(weights)

    def _full_obs(self, raw: np.ndarray) -> np.ndarray:
        return np.concatenate([raw, self.core.weights.astype(np.float32)], axis=1)

    def _other_actions(self) -> np.ndarray:
        if self.others is None:
            return self.np_random.integers(0, ACTION_NVEC, size=(5, len(ACTION_NVEC)))
        rows = self.other_index
        actions = self.others(self._raw[rows], self.core.weights[rows], self._mask[rows])
        return np.asarray(actions, dtype=np.int64).reshape(5, -1)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(set(options) - {"weights"})
        if unknown:  # PettingZoo's own tests pass foreign options: tell, don't fail
            warnings.warn(f"reset options: ignoring unknown key(s) {unknown}; supported: "
                          "['weights']", stacklevel=2)
        if "weights" in options:
            self.core.set_weights(check_simplex(options["weights"], self.k), rows=[self.index])
        # Each episode's spawns are seeded from the env's generator, so seed= fixes them all.
        self._raw = self.core.reset(int(self.np_random.integers(2**63 - 1)))
        self._mask = self.core.action_mask()
        obs = self._full_obs(self._raw)[self.index]
        return obs, {"action_mask": split_mask(self._mask[self.index])}

    def step(self, action: Any):
        act = np.asarray(action)
        if act.shape != (5,) or act.dtype.kind not in "iu":
            raise ValueError(f"action: expected 5 integers for MultiDiscrete"
                             f"{ACTION_NVEC.tolist()}, got {action!r}")
        rows = np.zeros((6, 5), np.int64)
        rows[self.other_index] = self._other_actions()
        rows[self.index] = act
        batch = self.core.step(rows, agent_names=list(AGENT_NAMES))
        self._raw, self._mask = batch.obs, batch.action_mask
        i = self.index
        info = {"subrewards": batch.subrewards[i].copy(),
                "action_mask": split_mask(batch.action_mask[i])}
        return (self._full_obs(batch.obs)[i], float(batch.rewards[i]), bool(batch.terminated[i]),
                bool(batch.truncated[i]), info)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_arena(self.core.state, 0, self.config)
