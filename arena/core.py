"""The batched core: many Derk-style arenas stepped at once, numpy arrays in and out.

This is the engine. The PettingZoo, AEC and Gymnasium views are thin adapters over it, and it
implements the :class:`arena.protocol.BatchedEnv` interface that trainers and IRL use.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
from gymnasium.vector import AutoresetMode

from arena.actions import ACTION_NVEC, Commands, action_mask, decode, validate
from arena.config import DEFAULT, ArenaConfig
from arena.observe import NUM_FEATURES, OBSERVATION_NAMES, observe
from arena.physics import PhysicsWorld
from arena.protocol import AUTORESET_MODE, StepBatch, check_simplex, check_slot_seeds
from arena.rewards import paper_subrewards, subrewards
from arena.rules import (
    TEAM_OF_ENTITY,
    ArenaState,
    Geometry,
    StepEvents,
    U,
    drop_casts,
    focusable,
    geometry,
    hp_max,
    movement,
    resolve,
    start_casts,
    update_focus,
)
from arena.situation import Situation


class VectorArena:
    """``num_arenas`` independent 3v3 arenas; rows are units, ``num_arenas * 6`` of them.

    Row ``6 * i + u`` is unit ``u`` of arena ``i``; units 0-2 play for the home team (statue
    at (-13, -13)), 3-5 for the away team. Each arena draws its spawns from its own generator,
    child ``i`` of ``np.random.SeedSequence(seed)``, so arena ``i`` of a batch plays exactly the
    episode that a batch of one would play with that child seed, and the same seed gives the
    same episodes bit for bit in a fresh process.

    :attr:`state` holds every array of the game; what the rules derive from it (geometry,
    focusable targets, ready slots) is computed once at the end of each step and reused by
    the next, so after editing ``state`` by hand call :meth:`refresh` (or use :meth:`place`).

    ``StepBatch.info`` carries ``"events"`` (the step's :class:`arena.rules.StepEvents`:
    casts fired, damage dealt, HP healed, deaths) and, on a step that ended an episode,
    ``"final_state"``: the whole :class:`ArenaState` before the reset.

    Args:
        num_arenas: arenas stepped together.
        config: an :class:`ArenaConfig` (the default game, ``arena.DEFAULT``, if None;
            the paper's is ``arena.PAPER``).
        seed: seed of the arenas' generators; ``reset(seed)`` replaces it.
        weights: reward weights, (K,) for every row or (num_arenas * 6, K); uniform if None.
        autoreset: reset an arena inside ``step`` when its episode ends (the protocol's
            behaviour). Adapters that must show the last step set it False.
    """

    def __init__(self, num_arenas: int = 1, config: ArenaConfig | None = None,
                 seed: int | None = None, weights: np.ndarray | None = None,
                 autoreset: bool = True) -> None:
        if int(num_arenas) != num_arenas or num_arenas < 1:
            raise ValueError(f"num_arenas: expected a positive integer, got {num_arenas!r}")
        if config is not None and not isinstance(config, ArenaConfig):
            raise ValueError(f"config: expected an ArenaConfig, got {type(config).__name__}")
        self.config = config or DEFAULT
        self.metadata = {"autoreset_mode": AUTORESET_MODE if autoreset else AutoresetMode.DISABLED}
        self.num_arenas = self.num_slots = int(num_arenas)
        self.agents_per_slot = U
        self.num_agents = self.num_arenas * U
        self.observation_size = NUM_FEATURES
        self.observation_names = tuple(OBSERVATION_NAMES)
        self.action_nvec = ACTION_NVEC.copy()
        self.subreward_names = tuple(self.config.subrewards)
        self.autoreset = autoreset
        k = len(self.subreward_names)
        self.weights = np.full((self.num_agents, k), 1.0 / k)
        if weights is not None:
            self.set_weights(weights)
        self.physics = PhysicsWorld(self.num_arenas, self.config)
        self.state = ArenaState.empty(self.num_arenas)
        self._seed = seed
        self._rngs: list[np.random.Generator] | None = None
        self._sit: Situation | None = None  # of the current state, read by the next step
        self._ended = np.zeros(self.num_arenas, bool)
        self.last_events: StepEvents | None = None

    # ----------------------------------------------------------------- weights and resets
    def set_weights(self, weights: np.ndarray, rows: np.ndarray | None = None) -> None:
        k = len(self.subreward_names)
        w = check_simplex(weights, k)
        if rows is None:
            self.weights[:] = np.broadcast_to(w, self.weights.shape)
            return
        rows = np.asarray(rows)
        if rows.dtype == bool:
            rows = np.flatnonzero(rows)
        if rows.size and (rows.min() < 0 or rows.max() >= self.num_agents):
            raise ValueError(f"rows: expected indices in [0, {self.num_agents}), got {rows}")
        self.weights[rows] = np.broadcast_to(w, (rows.size, k))

    def reset(self, seed: int | np.random.SeedSequence | list | None = None) -> np.ndarray:
        """Reset every arena; with ``seed``, re-seed them first. Returns obs (N, 64).

        ``seed`` is an int (arena i gets child i of ``SeedSequence(seed)``), a SeedSequence
        (its children likewise), or a list of one SeedSequence per arena, so that any slot of
        any batch can replay the episodes of a given seed.
        """
        if seed is not None:
            self._seed = seed
        if seed is not None or self._rngs is None:
            self._rngs = [np.random.default_rng(c) for c in self._arena_seeds(self._seed)]
        self.reset_arenas(np.arange(self.num_arenas))
        return self.observe()

    def _arena_seeds(self, seed) -> list:
        if isinstance(seed, list | tuple):
            if len(seed) != self.num_arenas or not all(
                    isinstance(s, np.random.SeedSequence) for s in seed):
                raise ValueError(f"seed: expected {self.num_arenas} SeedSequences (one per "
                                 f"arena), got {len(seed)} items")
            return list(seed)
        if not isinstance(seed, np.random.SeedSequence):
            if seed is not None and (isinstance(seed, bool) or int(seed) != seed):
                raise ValueError(f"seed: expected an int, a SeedSequence or a list, got {seed!r}")
            seed = np.random.SeedSequence(None if seed is None else int(seed))
        return seed.spawn(self.num_arenas)

    def reset_arenas(self, arenas: np.ndarray) -> None:
        """Start a new episode in the given arenas (their generators continue)."""
        self._start_episodes(np.asarray(arenas, dtype=np.int64))

    def _start_episodes(self, idx: np.ndarray) -> tuple[ArenaState, Situation] | None:
        """:meth:`reset_arenas`; returns :meth:`_refresh_arenas`'s part."""
        if self._rngs is None:
            raise RuntimeError("call reset() before reset_arenas()")
        cfg, st = self.config, self.state
        units = np.stack([self._spawn(self._rngs[i]) for i in idx]) if idx.size else None
        st.pos[idx, :U] = units
        st.pos[idx, U:] = [[-cfg.statue_offset] * 2, [cfg.statue_offset] * 2]
        st.heading[idx] = [np.pi / 4] * 3 + [-3 * np.pi / 4] * 3
        st.hp[idx] = hp_max(cfg)
        st.alive[idx] = True
        for name in ("focus", "cast_slot", "cast_target", "buff_target"):
            getattr(st, name)[idx] = -1
        for name in ("cast_left", "winddown_left", "buff_left", "buff_rate", "cooldown_left",
                     "stuck", "t", "score"):
            getattr(st, name)[idx] = 0
        for k, i in enumerate(idx):
            self.physics.reset_arena(int(i), units[k])
        self._ended[idx] = False
        return self._refresh_arenas(idx)

    def _refresh_arenas(self, idx: np.ndarray) -> tuple[ArenaState, Situation] | None:
        """The situation of the arenas ``idx`` after they changed, the others' kept; returns
        their state and situation alone (None when ``idx`` is every arena)."""
        if self._sit is None or idx.size == self.num_arenas:
            self._refresh_geometry()
            return None
        st, cfg = self.state, self.config
        part = st.take(idx)
        geo = geometry(part)
        can_focus = focusable(part, geo, cfg)
        update_focus(part, can_focus, None)
        st.focus[idx] = part.focus
        sit = Situation.of(part, cfg, geo, can_focus)
        self._sit.put(idx, sit)
        return part, sit

    def _rows_of(self, arenas: np.ndarray) -> np.ndarray:
        return (arenas[:, None] * U + np.arange(U)).reshape(-1)

    def reset_slots(self, slots: np.ndarray, seeds: Sequence[np.random.SeedSequence]
                    ) -> tuple[np.ndarray, np.ndarray]:
        """A new episode in arenas ``slots`` only, arena ``slots[i]`` seeded by ``seeds[i]``
        as ``reset`` seeds it (the same episode bit for bit); returns the observations
        (len(slots) * 6, 64) and action masks of their rows, arena by arena."""
        if self._rngs is None:
            raise RuntimeError("call reset() before reset_slots()")
        idx = check_slot_seeds(slots, seeds, self.num_arenas)
        for i, q in zip(idx.tolist(), seeds, strict=True):
            self._rngs[i] = np.random.default_rng(q)
        part = self._start_episodes(idx)
        if part is None:
            return observe(self.state, self._sit, self.config), action_mask(self.state, self._sit)
        return observe(*part, self.config), action_mask(*part)

    def place(self, arena: int, positions: np.ndarray | None = None,
              headings: np.ndarray | None = None, hp: np.ndarray | None = None) -> None:
        """Set up a situation by hand: unit positions (6, 2), headings (6,), entity HP (8,).

        For scenarios, tutorials and tests; the physics of the arena is rebuilt so contacts
        start fresh, and units at 0 HP are dead.
        """
        st = self.state
        if positions is not None:
            st.pos[arena, :U] = np.asarray(positions, np.float64).reshape(U, 2)
        if headings is not None:
            st.heading[arena] = np.asarray(headings, np.float64).reshape(U)
        if hp is not None:
            st.hp[arena] = np.asarray(hp, np.float64).reshape(-1)
            st.alive[arena] = st.hp[arena] > 0
            dead = np.zeros(st.focus.shape, bool)
            dead[arena] = ~st.alive[arena, :U]
            drop_casts(st, dead)
        self.physics.reset_arena(int(arena), st.pos[arena, :U])
        for u in np.flatnonzero(~st.alive[arena, :U]):
            self.physics.remove_unit(int(arena), int(u))
        self._refresh_geometry()

    def state_dict(self) -> dict:
        """Everything that determines future episodes, for checkpoint-and-resume.

        Only available at an episode boundary (every arena at step 0), where the physics is
        a fresh space built from the unit positions, so restoring it is exact. Training
        scripts checkpoint between rollouts of whole episodes.
        """
        if self._rngs is None or np.any(self.state.t != 0):
            raise ValueError("VectorArena.state_dict: only available right after a reset or an "
                             "episode end (every arena at step 0)")
        return {
            "num_arenas": self.num_arenas,
            "config": json.dumps(self.config.to_dict()),
            "rngs": json.dumps([g.bit_generator.state for g in self._rngs]),
            "weights": self.weights.copy(),
            "arrays": {k: v.copy() for k, v in self.state.__dict__.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; a state from another batch size or config is refused."""
        if int(state["num_arenas"]) != self.num_arenas:
            raise ValueError(f"state is for {state['num_arenas']} arenas, env has "
                             f"{self.num_arenas}")
        if json.loads(state["config"]) != json.loads(json.dumps(self.config.to_dict())):
            raise ValueError("state was saved with a different ArenaConfig")
        rngs = []
        for s in json.loads(state["rngs"]):
            g = np.random.default_rng()
            g.bit_generator.state = s
            rngs.append(g)
        self._rngs = rngs
        self.weights = np.asarray(state["weights"], np.float64).copy()
        for k, v in state["arrays"].items():
            setattr(self.state, k, np.asarray(v, dtype=getattr(self.state, k).dtype).copy())
        for i in range(self.num_arenas):
            self.physics.reset_arena(i, self.state.pos[i, :U])
        self._ended[:] = False
        self._refresh_geometry()

    def refresh(self) -> None:
        """Recompute what the next step reads from :attr:`state` besides the state itself (the
        geometry, what each unit can focus, which slots are ready). Steps, resets and
        :meth:`place` do it; call it after editing ``state`` by hand."""
        self._refresh_geometry()

    def _refresh_geometry(self, geo: Geometry | None = None,
                          facing: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Derive the :class:`Situation` of the current state, dropping foci that became
        invalid (``geo`` and ``facing``: the step's, when it has them for this state)."""
        st = self.state
        geo = geometry(st) if geo is None else geo
        can_focus = focusable(st, geo, self.config)
        update_focus(st, can_focus, None)
        self._sit = Situation.of(st, self.config, geo, can_focus, facing)

    def _spawn(self, rng: np.random.Generator) -> np.ndarray:
        """Home units 7-10 units from their statue towards the centre; away team mirrored."""
        cfg = self.config
        base = cfg.derived("spawn_base", _spawn_base)
        jitter = rng.uniform(-cfg.spawn_jitter, cfg.spawn_jitter, size=(2, 3, 2))
        return np.concatenate([base + jitter[0], -base + jitter[1]])

    # ----------------------------------------------------------------- stepping
    def observe(self) -> np.ndarray:
        """Observations of the current state (N, 64), edits by hand included."""
        return observe(self.state, self._fresh_situation(), self.config)

    def action_mask(self) -> np.ndarray:
        """Allowed choices in the current state (N, 27), edits by hand included."""
        return action_mask(self.state, self._fresh_situation())

    def _fresh_situation(self) -> Situation:
        return Situation.of_state(self.state, self.config)

    def config_dict(self) -> dict:
        """The configuration as a JSON-able dict, tagged ``"env": "VectorArena"``."""
        return {"env": type(self).__name__, **self.config.to_dict()}

    @property
    def ended(self) -> np.ndarray:
        """(A,) bool: arenas whose episode has ended and waits for ``reset_arenas`` (only
        with ``autoreset=False``; otherwise a step starts the next episode itself)."""
        return self._ended.copy()

    @property
    def alive(self) -> np.ndarray:
        """(N,) bool: which rows' units are alive."""
        return self.state.alive[:, :U].reshape(-1).copy()

    def step(self, actions: np.ndarray, agent_names: list[str] | None = None) -> StepBatch:
        """Advance every arena by one env step (8 game steps). See ``arena.protocol``."""
        if self._sit is None:
            raise RuntimeError("call reset() before step()")
        if self._ended.any():
            raise RuntimeError(
                f"arenas {np.flatnonzero(self._ended).tolist()} have ended; call reset()"
            )
        cfg, st, sit = self.config, self.state, self._sit
        cmd = decode(validate(actions, self.num_agents, cfg.action_mode, agent_names),
                     cfg.action_mode, self.num_arenas)
        # Dead units' commands need no masking: every rule checks that the unit is alive.
        active = st.alive[:, :U].copy()
        update_focus(st, sit.can_focus, cmd.focus)
        sit.refocus(st)
        paper = paper_subrewards(st, sit, cfg, cmd.cast)  # r(s, a)
        facing = self._act(cmd, sit)
        events = self._resolve(facing)
        phi, rewards = self._subrewards(paper, events, active)
        return self._finish(events, active, phi, rewards)

    def _act(self, cmd: Commands, sit: Situation) -> tuple[np.ndarray, np.ndarray]:
        """Start the ordered casts, turn and move every unit through the physics; returns
        the cosines and sines of the new headings."""
        cfg, st = self.config, self.state
        started = start_casts(st, cfg, cmd.cast, sit.ready, sit.at_focus)
        # Every cast lasts at least a game step, so a unit that starts one is busy now.
        velocity, facing = movement(st, cfg, cmd.move, cmd.rotate, cmd.chase, sit.at_focus,
                                    can_act=sit.free & ~started)
        old = st.pos[:, :U].copy()
        new = self.physics.step(velocity)
        limit = cfg.half_size - cfg.unit_radius
        outside = np.abs(new) > limit  # pushed past the walls' inner face by a contact
        if outside.any():
            new = np.minimum(np.maximum(new, -limit), limit)  # np.clip is slower
            moved = np.flatnonzero(outside.any(axis=(1, 2)))
            self.physics.set_positions(moved, new[moved])
        st.pos[:, :U] = new
        vx, vy = velocity[..., 0], velocity[..., 1]
        commanded = np.sqrt(vx * vx + vy * vy) * cfg.step_seconds
        step = new - old
        sx, sy = step[..., 0], step[..., 1]
        moved = np.sqrt(sx * sx + sy * sy)
        st.stuck = (commanded > 1e-6) & (moved < cfg.stuck_fraction * commanded)
        return facing

    def _resolve(self, facing: tuple[np.ndarray, np.ndarray]) -> StepEvents:
        """Casts, heals, damage and deaths at the new positions; the new situation."""
        st = self.state
        geo = geometry(st)
        events = resolve(st, geo, self.config)
        self._someone_died = self._apply_deaths(events)
        st.t += 1
        self._refresh_geometry(geo, facing)
        self.last_events = events
        return events

    def _subrewards(self, paper: tuple, events: StepEvents, active: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """phi (N, K) of the step (zero for units that did not act) and w . phi (N,)."""
        phi = subrewards(self.state, self.config, paper, events, self.subreward_names)
        phi = np.where(active[..., None], phi, 0.0).reshape(self.num_agents, -1)
        rewards = phi[:, 0] * self.weights[:, 0]  # w . phi; einsum costs more at these sizes
        for k in range(1, phi.shape[1]):
            rewards += phi[:, k] * self.weights[:, k]
        return phi, rewards

    def _finish(self, events: StepEvents, active: np.ndarray, phi: np.ndarray,
                rewards: np.ndarray) -> StepBatch:
        """Terminations, truncations, the next observation and mask, and the auto-reset."""
        st, n = self.state, self.num_agents
        ended = st.t >= self.config.max_steps
        any_ended = bool(ended.any())
        terminated = np.zeros(n, bool)
        if self._someone_died:
            terminated = (events.died[:, :U] & active).reshape(-1)
        truncated = np.zeros(n, bool)
        if any_ended:
            truncated = (np.repeat(ended, U) & active.reshape(-1)) & ~terminated
        info: dict = {"events": events}
        obs, mask = observe(st, self._sit, self.config), action_mask(st, self._sit)
        final_obs = None
        episode_start = np.zeros(n, bool)
        if any_ended:
            # The episode's last observation and state (positions, HP, scores) before the
            # reset, so learners bootstrap from it and recorders draw the last frame.
            final_obs = obs.copy()
            info["final_state"] = st.copy()
            if self.autoreset:
                idx = np.flatnonzero(ended)
                part = self._start_episodes(idx)
                if part is None:
                    obs, mask = observe(st, self._sit, self.config), action_mask(st, self._sit)
                else:  # only the arenas that reset see anything new
                    rows = self._rows_of(idx)
                    obs[rows], mask[rows] = observe(*part, self.config), action_mask(*part)
                episode_start = np.repeat(ended, U)
            else:
                self._ended |= ended
        return StepBatch(
            obs=obs, subrewards=phi.astype(np.float32), rewards=rewards.astype(np.float32),
            terminated=terminated, truncated=truncated, active=active.reshape(-1),
            episode_start=episode_start, action_mask=mask, final_obs=final_obs, info=info,
        )

    def _apply_deaths(self, events: StepEvents) -> bool:
        """Take the dead out of the physics and score them; return whether anyone died."""
        died = events.died
        if not died.any():
            return False
        for i, u in np.argwhere(died[:, :U]):
            self.physics.remove_unit(int(i), int(u))
        # A death scores for the other team: 4 per unit, 13 per statue (Derk).
        points = np.where(np.arange(died.shape[1]) < U, self.config.unit_kill_points,
                          self.config.statue_kill_points)
        for team in (0, 1):
            lost = died & (team == TEAM_OF_ENTITY)[None, :]
            self.state.score[:, 1 - team] += (lost * points).sum(axis=1)
        return True

    def outcome(self) -> np.ndarray:
        """(A,) +1 home win, -1 away win, 0 tie, by the score so far."""
        s = self.state.score
        return np.sign(s[:, 0] - s[:, 1]).astype(np.int64)


def _spawn_base(cfg: ArenaConfig) -> np.ndarray:
    """(3, 2) the home team's spawn points before jitter."""
    towards = np.array([1.0, 1.0]) / np.sqrt(2.0)
    side = np.array([-1.0, 1.0]) / np.sqrt(2.0)
    statue = np.array([-cfg.statue_offset] * 2)
    return np.array([statue + d * towards + s * side
                     for d, s in zip(cfg.spawn_distance, cfg.spawn_lateral, strict=True)])
