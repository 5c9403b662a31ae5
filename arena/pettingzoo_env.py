"""PettingZoo views of the battle arena: a thin adapter over one arena of :class:`VectorArena`."""

from __future__ import annotations

import functools
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from arena.actions import ACTION_NVEC, split_mask
from arena.config import ArenaConfig
from arena.core import VectorArena
from arena.observe import OBS_HIGH, OBS_LOW, OBSERVATION_NAMES
from arena.protocol import Policy, check_simplex
from arena.render import render_arena
from arena.rewards import subreward_bounds
from arena.trained import check_policy_subrewards, config_for

AGENT_NAMES = ("home_0", "home_1", "home_2", "away_0", "away_1", "away_2")
HYBRID_LOW = np.array([-1.0, -1.0, 0.0], np.float32)
HYBRID_HIGH = np.array([1.0, 1.0, 1.0], np.float32)


def make_config(config: ArenaConfig | None, overrides: dict[str, Any],
                policy: Any = None) -> ArenaConfig:
    """The config (the default game if None; the policy's arena with ``policy``) with keyword
    overrides applied; an unknown key or a config the policy disagrees with raises ValueError
    (see :func:`arena.trained.config_for`)."""
    return config_for(config, overrides, policy)


def parse_weights(weights: Any, agents: tuple[str, ...], k: int) -> dict[str, np.ndarray]:
    """Weights given as one vector for all, or {agent: vector}; validated, named on error."""
    if isinstance(weights, dict):
        unknown = sorted(set(weights) - set(agents))
        if unknown:
            raise ValueError(f"weights: unknown agent(s) {unknown}; agents are {list(agents)}")
        return {a: check_simplex(w, k, f"weights[{a!r}]") for a, w in weights.items()}
    w = check_simplex(weights, k, "weights")
    if w.ndim != 1:
        raise ValueError(f"weights: expected one vector of {k} values or a dict per agent")
    return dict.fromkeys(agents, w)


class ArenaParallelEnv(ParallelEnv, EzPickle):
    """A Derk-style 3v3 battle arena on pymunk physics (PettingZoo ``ParallelEnv``).

    Two teams of three units, each with a statue to defend, on a 40 x 40 field. A unit moves,
    turns, focuses a target and casts its abilities: by default Talons (melee, 30 damage) and
    a HealingGland (heals a friend 120 HP over 2 s). An episode is 150 environment steps of 8
    game steps at 60 Hz (20 s of play); a unit at 0 HP is terminated and leaves ``agents``.

    Agents: ``home_0..2`` (statue at (-13, -13)) and ``away_0..2`` (statue at (13, 13)).

    Observation space: ``Box(64 + K)`` float32 — the 64 Derk features in Derk's order (names
    in ``arena.OBSERVATION_NAMES``; see ``arena.observe`` for how dead units are reported
    inside the bounds), followed by the agent's K reward weights unless
    ``include_weights=False``.

    Action space: the paper's ``MultiDiscrete([5, 5, 5, 4, 8])`` (move, rotate, chase-focus,
    casting slot, focus; Appendix B.5.2), or with ``action_mode="hybrid"`` Derk's own
    ``Tuple(Box(3), Discrete(4), Discrete(8))``. ``infos[agent]["action_mask"]`` marks the allowed
    choices as Gymnasium's tuple of int8 arrays, one per component (``space.sample(mask)``
    takes it) (abilities off cooldown, focusable targets).

    Rewards: each step every agent gets the vector phi of the configured sub-rewards
    (``infos[agent]["subrewards"]``, its space is ``reward_space(agent)``, the MOMAland
    convention) and the scalar reward ``w . phi``. The default phi is the shipped policy's:
    ``damage_to_units`` and ``hp_healed`` (HP of damage dealt to enemy units and HP healed,
    each step); ``ArenaConfig.subrewards`` selects others from ``arena.ALL_SUBREWARDS``: the
    paper's ``dmg`` and ``heal`` (equations 10 and 11, ``arena.PAPER``), damage dealt to the
    statue, kills, deaths, damage taken, statue damage taken, time in own and enemy territory.

    How equations 10 and 11 are read (``arena.rewards`` has the details):

    - ``dmg`` and ``heal``, literally: d_f, rho_f (focus distance / 30 and bearing / pi) and
      min(d) (nearest enemy unit, 1 if dead) are those of the situation the action was taken
      in; "melee" / "heal" means pressing the ability while its slot is ready. They can be
      gamed: a dead unit earns 0 while a live one earns -min(d) <= 0, so dying early raises
      the dmg return; the +0.1 pays for pressing melee at 2.0 < d <= 2.16 units, where Talons
      cannot reach, on every ready step; the +1 pays for healing a teammate at full HP.
    - ``dmg_fixed`` and ``heal_fixed``: the same terms, except that a unit that dies is
      charged -1 (far from every enemy) for every step left, in the step it dies; the +0.1
      pays only when a melee cast starts on the focused enemy (in Talons' range and the cast
      arc); the +1 only when a heal cast starts on a teammate that is injured (the paper's
      text: "only rewarded ... close to an injured teammate"). The -0.5 and -5 penalties keep
      the literal reading: those casts can never start, so the press is what they punish.
      With a death charge, one step's ``dmg_fixed`` can reach -(max_steps - 1).

    Termination: a unit's death. Truncation: 150 steps (``max_cycles``) for everyone.

    Arguments:
        config: ``ArenaConfig`` (the default game, ``arena.DEFAULT``, by default; the paper's
            is ``arena.PAPER``); keyword overrides of its fields may also be passed directly,
            e.g. ``loadout=("Pistol", None, "HealingGland")``.
        policy: a trained policy (e.g. ``selfplay.training.load_arena_policy(path)``): the
            env is the arena stored in its checkpoint (``metadata["arena_config"]``), so its
            w means what the policy learned. With ``config`` too, the two must agree;
            keyword overrides may change any field but the sub-rewards.
        weights: reward weights, one vector for all agents or ``{agent: vector}``; uniform by
            default. ``reset(options={"weights": ...})`` changes them per episode.
        include_weights: append the weights to the observation (the paper's 66 inputs).
        render_mode: ``None`` or ``"rgb_array"``.
        max_cycles: episode length in env steps (overrides ``config.max_steps``).

    Copies: ``pickle`` and ``copy.deepcopy`` rebuild the env from its constructor arguments
    (Gymnasium's ``EzPickle``, as PettingZoo's pistonball does; the pymunk spaces themselves
    are not copied) and carry over the current weights, so a copy plays the same episode as
    the original for the same ``reset(seed=...)``. The episode in progress is not copied:
    reset the copy before stepping it. This is what SuperSuit's ``concat_vec_envs_v1`` and
    process-based vector envs need.

    Version history:
        v0: first release.
    """

    metadata = {
        "name": "derk_arena_v0", "render_modes": ["rgb_array"], "render_fps": 7.5,
        "is_parallelizable": True,
    }

    def __init__(self, config: ArenaConfig | None = None, weights: Any = None,
                 include_weights: bool = True, render_mode: str | None = None,
                 max_cycles: int | None = None, policy: Any = None, **overrides: Any) -> None:
        if max_cycles is not None:
            overrides["max_steps"] = int(max_cycles)
        self.config = make_config(config, overrides, policy)
        # A copy is rebuilt from the arena itself, so it needs neither the policy (which
        # need not pickle) nor the overrides already folded into the config.
        EzPickle.__init__(self, config=self.config, weights=weights,
                          include_weights=include_weights, render_mode=render_mode)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.include_weights = include_weights
        self.possible_agents = list(AGENT_NAMES)
        self.agents: list[str] = []
        self.core = VectorArena(1, self.config, autoreset=False)
        self.k = len(self.config.subrewards)
        uniform = parse_weights(np.full(self.k, 1.0 / self.k), AGENT_NAMES, self.k)
        given = {} if weights is None else parse_weights(weights, AGENT_NAMES, self.k)
        self._weights = {**uniform, **given}  # agents not named keep uniform weights
        self._push_weights()

    def __getstate__(self) -> dict[str, Any]:
        # The constructor's arguments and the weights now in force (reset options may have
        # changed them); never the engine, whose pymunk objects cannot be pickled.
        return {**EzPickle.__getstate__(self), "weights_now": self._weights}

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        weights = state.pop("weights_now", None)
        EzPickle.__setstate__(self, state)
        if weights is not None:
            self._weights = {a: np.array(w, np.float64) for a, w in weights.items()}
            self._push_weights()

    # ------------------------------------------------------------------ spaces
    @functools.cache  # noqa: B019 - PettingZoo wants the same object back
    def observation_space(self, agent: str) -> spaces.Box:
        low, high = OBS_LOW, OBS_HIGH
        if self.include_weights:
            low = np.concatenate([low, np.zeros(self.k, np.float32)])
            high = np.concatenate([high, np.ones(self.k, np.float32)])
        return spaces.Box(low, high, dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        if self.config.action_mode == "hybrid":
            return spaces.Tuple((spaces.Box(HYBRID_LOW, HYBRID_HIGH, dtype=np.float32),
                                 spaces.Discrete(4), spaces.Discrete(8)))
        return spaces.MultiDiscrete(ACTION_NVEC)

    @functools.cache  # noqa: B019
    def reward_space(self, agent: str) -> spaces.Box:
        low, high = subreward_bounds(self.config)
        return spaces.Box(low, high, dtype=np.float32)

    @property
    def observation_names(self) -> tuple[str, ...]:
        extra = tuple(f"w_{n}" for n in self.config.subrewards) if self.include_weights else ()
        return OBSERVATION_NAMES + extra

    @property
    def state_space(self) -> spaces.Box:
        return spaces.Box(np.tile(OBS_LOW, 6), np.tile(OBS_HIGH, 6), dtype=np.float32)

    def state(self) -> np.ndarray:
        """Every unit's 64 features side by side (a global view for centralised critics)."""
        return self.core.observe().reshape(-1)

    # ------------------------------------------------------------------ episode
    def _push_weights(self) -> None:
        self.core.set_weights(np.stack([self._weights[a] for a in AGENT_NAMES]))

    def _obs(self, raw: np.ndarray) -> dict[str, np.ndarray]:
        if self.include_weights:
            raw = np.concatenate([raw, self.core.weights.astype(np.float32)], axis=1)
        return {a: raw[i] for i, a in enumerate(AGENT_NAMES) if a in self.agents}

    def act(self, policy: Policy, observations: dict[str, np.ndarray],
            infos: dict[str, dict[str, Any]]) -> dict[str, np.ndarray]:
        """The action dict of a :class:`arena.protocol.Policy` for the live agents.

        Takes what ``reset`` and ``step`` return: splits each observation into the 64
        features and w (the weights in the info when the observation has none), joins the
        per-component masks of ``infos[agent]["action_mask"]``, and calls ``policy`` once
        on the batch of live agents, e.g. ``env.step(env.act(load_arena_policy(p), obs,
        infos))``. Discrete action mode only. A policy that names the sub-rewards it was
        trained on (``policy.subreward_names`` or ``policy.metadata["subreward_names"]``)
        must have been trained on this env's, else ValueError names both; a plain callable
        is not checked.
        """
        if self.config.action_mode != "discrete":
            raise ValueError("act: policies act in action_mode='discrete' only")
        check_policy_subrewards(policy, self.config.subrewards, "act")
        agents = [a for a in self.agents if a in observations]
        if not agents:
            return {}
        d = len(OBSERVATION_NAMES)
        raw = np.stack([np.asarray(observations[a], np.float32) for a in agents])
        w = raw[:, d:] if self.include_weights else np.stack(
            [infos[a]["weights"] for a in agents])
        mask = np.stack([np.concatenate([np.asarray(m, bool) for m in infos[a]["action_mask"]])
                         for a in agents])
        actions = np.asarray(policy(raw[:, :d], w, mask), np.int64)
        return {a: actions[i] for i, a in enumerate(agents)}

    def _mask(self, mask: np.ndarray, i: int) -> tuple:
        return split_mask(mask[i], self.config.action_mode)

    def reset(self, seed: int | None = None, options: dict | None = None):
        options = options or {}
        unknown = sorted(set(options) - {"weights"})
        if unknown:  # PettingZoo's own tests pass foreign options: tell, don't fail
            warnings.warn(f"reset options: ignoring unknown key(s) {unknown}; supported: "
                          "['weights']", stacklevel=2)
        if "weights" in options:
            new = parse_weights(options["weights"], AGENT_NAMES, self.k)
            self._weights = {**self._weights, **new}
            self._push_weights()
        raw = self.core.reset(seed)
        self.agents = list(AGENT_NAMES)
        mask = self.core.action_mask()
        infos = {a: {"action_mask": self._mask(mask, i), "weights": self._weights[a]}
                 for i, a in enumerate(AGENT_NAMES)}
        return self._obs(raw), infos

    def _action_rows(self, actions: dict[str, Any]) -> np.ndarray:
        if not isinstance(actions, dict):
            raise ValueError(
                f"actions: expected a dict keyed by agent, got {type(actions).__name__}")
        unknown = sorted(set(actions) - set(AGENT_NAMES))
        if unknown:
            raise ValueError(f"actions: unknown agent(s) {unknown}; agents are {AGENT_NAMES}")
        dead = sorted(a for a in actions if a not in self.agents)
        if dead:
            raise ValueError(f"actions: agent(s) {dead} are not alive in this episode")
        missing = sorted(set(self.agents) - set(actions))
        if missing:
            raise ValueError(f"actions: missing an action for live agent(s) {missing}")
        hybrid = self.config.action_mode == "hybrid"
        rows = np.zeros((6, 5), np.float64 if hybrid else np.int64)
        for a, act in actions.items():
            i = AGENT_NAMES.index(a)
            if hybrid:
                if not (isinstance(act, tuple | list) and len(act) == 3):
                    raise ValueError(f"actions[{a!r}]: expected (Box(3), cast, focus), got {act!r}")
                box = np.asarray(act[0], np.float64)
                if box.shape != (3,):
                    raise ValueError(f"actions[{a!r}]: expected 3 continuous values, got {box!r}")
                rows[i] = [*box, float(act[1]), float(act[2])]
                continue
            arr = np.asarray(act)
            if arr.shape != (5,) or arr.dtype.kind not in "iu":
                raise ValueError(f"actions[{a!r}]: expected 5 integers for MultiDiscrete"
                                 f"{ACTION_NVEC.tolist()}, got {act!r} ({arr.dtype})")
            rows[i] = arr
        return rows

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("the episode is over; call reset()")
        rows = self._action_rows(actions)
        batch = self.core.step(rows, agent_names=list(AGENT_NAMES))
        acting = list(self.agents)
        obs_d = self._obs(batch.obs)  # no autoreset here: this is the episode's last view
        rewards = {a: float(batch.rewards[AGENT_NAMES.index(a)]) for a in acting}
        terms = {a: bool(batch.terminated[AGENT_NAMES.index(a)]) for a in acting}
        truncs = {a: bool(batch.truncated[AGENT_NAMES.index(a)]) for a in acting}
        infos = {}
        for a in acting:
            i = AGENT_NAMES.index(a)
            infos[a] = {"subrewards": batch.subrewards[i].copy(),
                        "action_mask": self._mask(batch.action_mask, i),
                        "weights": self._weights[a]}
        self.agents = [a for a in acting if not (terms[a] or truncs[a])]
        return obs_d, rewards, terms, truncs, infos

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_arena(self.core.state, 0, self.config)

    def close(self) -> None:
        pass


def parallel_env(**kwargs: Any) -> ArenaParallelEnv:
    """The PettingZoo ParallelEnv of the battle arena (see :class:`ArenaParallelEnv`);
    ``parallel_env(policy=p)`` is the arena the trained policy ``p`` plays."""
    return ArenaParallelEnv(**kwargs)


def env(**kwargs: Any):
    """The AEC view of the battle arena, converted from the parallel env by PettingZoo (the
    same arguments as :func:`parallel_env`, ``policy=`` included)."""
    return parallel_to_aec(parallel_env(**kwargs))

