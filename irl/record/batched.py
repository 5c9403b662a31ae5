"""Recording batched envs (:class:`arena.protocol.BatchedEnv`): a hook for a loop someone else
steps, and :func:`record_policy`, which plays simulated players and records them.

:class:`BatchRecorder` records every slot of the batch: each episode of a slot is a match,
numbered in the order matches start (slots in index order). Call :meth:`BatchRecorder.after_step`
with each :class:`arena.rollout.RolloutStep` (or :meth:`BatchRecorder.record` with the
observations, actions and the ``StepBatch``) right after the step, before the weights
change for the next episode, and :meth:`BatchRecorder.begin` after every ``env.reset``. A
unit's episode ends when it stops acting (``active``) or its slot auto-resets; the finished
matches of a step are written as one durable part.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from arena.protocol import AUTORESET_MODE, BatchedEnv, StepBatch, action_box, check_simplex
from arena.rollout import Rollout, RolloutStep
from irl.lineup import unit_layout
from irl.record.recorder import EpisodeBuffer, Game, Recorder
from irl.rollouts import SlotSeededActor, row_keys
from irl.seeds import SeedTag
from irl.trajectories import env_config_dict
from selfplay.checkpoint import ContextualPolicy
from selfplay.policy import ContextualActorCritic

__all__ = ["BatchRecorder", "batched_game", "record_policy"]


def batched_game(env: BatchedEnv) -> Game:
    """The :class:`Game` of a batched env (its config, features and one slot's units)."""
    names, teams = unit_layout(env)
    box = action_box(env)
    return Game(env_config_dict(env), tuple(env.observation_names), tuple(env.subreward_names),
                tuple(int(n) for n in env.action_nvec), names, teams,
                None if box is None else box.to_dict())


class BatchRecorder:
    """Records the named units of every slot of a batched env that someone else steps.

    Args:
        env: the env (auto-resetting, as the protocol's envs are).
        out: the demonstrations file; the other keywords are the
            :class:`~irl.record.recorder.Recorder`'s (``units`` by name within a slot).
        episodes_per_slot: record at most this many matches per slot between two
            :meth:`begin` calls (None: every one).
    """

    def __init__(self, env: BatchedEnv, out: str | os.PathLike, *,
                 episodes_per_slot: int | None = None, **recorder: Any) -> None:
        self.game = batched_game(env)
        self.recorder = Recorder(out, self.game, **recorder)
        self.limit = episodes_per_slot
        self.begin(env)

    def begin(self, env: BatchedEnv | None = None) -> None:
        """The env was just reset (or ``env``, another batch of the same game, takes over):
        every slot starts a new match with its next step; unfinished matches are dropped."""
        env = self.env if env is None else env
        if env.metadata.get("autoreset_mode") != AUTORESET_MODE:
            raise ValueError(f"BatchRecorder: the env must auto-reset ({AUTORESET_MODE}), "
                             f"it declares {env.metadata.get('autoreset_mode')}")
        game = batched_game(env)
        if game != self.game:
            raise ValueError("BatchRecorder.begin: the env plays another game than the one "
                             "recorded so far")
        self.env = env
        s, per, units = env.num_slots, env.agents_per_slot, self.recorder.units
        r = units.size
        self._rows = (np.arange(s)[:, None] * per + units[None]).reshape(-1)
        self._slot, self._pos = np.repeat(np.arange(s), r), np.tile(np.arange(r), s)
        horizon = getattr(getattr(env, "config", None), "max_steps", 160)
        self._buf = EpisodeBuffer(s, r, self.game, horizon)
        self._match = np.full(s, -1, np.int64)
        self._fresh = np.ones(s, bool)
        self._count = np.zeros(s, np.int64)

    def after_step(self, step: RolloutStep) -> list[int]:
        """Record a :class:`~arena.rollout.Rollout` step; returns the matches it finished."""
        return self.record(step.obs, step.actions, step.batch)

    def record(self, obs: np.ndarray, actions: np.ndarray, batch: StepBatch) -> list[int]:
        """Record one step: ``obs`` and ``actions`` (N, .) the step was taken with, and the
        ``StepBatch`` it returned; returns the match ids it finished."""
        env, per = self.env, self.env.agents_per_slot
        room = np.ones_like(self._fresh) if self.limit is None else self._count < self.limit
        starting = np.flatnonzero(self._fresh & room)
        for s in starting:  # the weights this first step was taken under
            self._buf.start(s, env.weights[s * per:(s + 1) * per].copy())
            self._match[s] = self.recorder.next_match()
        self._fresh[:] = False
        i = np.flatnonzero(np.asarray(batch.active, bool)[self._rows]
                           & (self._match[self._slot] >= 0))
        rows = self._rows[i]
        nxt = batch.obs if batch.final_obs is None else batch.final_obs  # s' before a reset
        self._buf.add(self._slot[i], self._pos[i], np.asarray(obs)[rows],
                      np.asarray(actions)[rows], np.asarray(batch.subrewards)[rows],
                      np.asarray(nxt)[rows])
        ended = np.asarray(batch.episode_start, bool).reshape(env.num_slots, per)[:, 0]
        done = []
        for s in np.flatnonzero(ended):  # a slot's rows reset together
            if self._match[s] >= 0:
                self.recorder.add_match(int(self._match[s]), self._buf.take(s))
                done.append(int(self._match[s]))
                self._count[s] += 1
            self._match[s] = -1
            self._fresh[s] = True
        if done:
            self.recorder.flush()
        return done

    @property
    def path(self) -> Path | None:
        return self.recorder.path

    def close(self) -> Path | None:
        """Write the demonstrations file (None when no match finished)."""
        return self.recorder.close()

    def __enter__(self) -> BatchRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record_policy(env_factory: Callable[[int], BatchedEnv], out: str | os.PathLike,
                  policy: Any, weights: np.ndarray | Sequence[Sequence[float]],
                  episodes: int, *, units: Sequence[str] | None = None, others: Any = None,
                  other_weights: Sequence[float] | None = None,
                  user_ids: Sequence[int] | None = None,
                  user_names: Sequence[str] | None = None, seed: int = 0,
                  deterministic: bool = False, max_slots: int = 64, progress: bool = False,
                  metadata: dict[str, Any] | None = None) -> Path:
    """Simulated players -> a demonstrations file: player p plays ``policy`` at
    ``weights[p]`` for ``episodes`` episodes on the recorded ``units`` (default: a slot's
    first unit), ``others`` (a bot or a policy, at ``other_weights``) on every other unit.

    The recorded seats of match m are filled in order: unit j by player ``(m * R + j) % P``
    (R units, P players), so every player plays exactly ``episodes`` episodes, in
    P * episodes / R matches (a multiple of R is required, and P >= R so a player never
    plays two units of one match). Match m is seeded by ``(seed, EXPERT_EPISODE, m)`` alone
    and each unit's action noise by its match and unit, so the file does not depend on
    ``max_slots``. Every argument is checked before anything is played; ``progress`` shows a
    bar over the matches.
    """
    from tqdm.auto import tqdm

    probe = env_factory(1)
    game = batched_game(probe)
    chosen = list(game.unit_names[:1] if units is None else units)
    k, r = len(game.subreward_names), len(chosen)
    w = check_simplex(np.atleast_2d(np.asarray(weights, np.float64)), k, "weights")
    p = len(w)
    ids = np.arange(p) if user_ids is None else np.asarray(user_ids, np.int64)
    if ids.shape != (p,) or len(set(ids.tolist())) != p or (ids < 0).any():
        raise ValueError(f"user_ids: expected {p} distinct ids >= 0, got {list(ids)}")
    if episodes < 1 or (p * episodes) % r or p < r:
        raise ValueError(f"{p} players x {episodes} episodes on {r} units per match: need "
                         f"episodes >= 1, players x episodes a multiple of {r} and at least "
                         f"{r} players (a player plays one unit of a match)")
    if user_names is not None and len(user_names) != p:
        raise ValueError(f"user_names: expected {p} names, got {len(user_names)}")
    other_w = None if other_weights is None else check_simplex(other_weights, k,
                                                               "other_weights")  # fmt: skip

    def seat(match: int, j: int) -> int:  # the player of recorded unit j of a match
        return (match * r + j) % p

    rec = BatchRecorder(probe, out, units=chosen, others=others, true_weights="env",
                        players=lambda match, unit: int(ids[seat(match, chosen.index(unit))]),
                        user_names={int(i): str(n) for i, n in
                                    zip(ids, ids if user_names is None else user_names,
                                        strict=True)},
                        metadata=metadata)  # fmt: skip
    if others is None and r < len(game.unit_names):
        raise ValueError(f"units {[u for u in game.unit_names if u not in chosen]} are not "
                         "recorded: give others= (a bot or a policy) to play them")
    total = p * episodes // r
    with tqdm(total=total, unit="match", disable=not progress) as bar:
        for start in range(0, total, max_slots):
            n = min(max_slots, total - start)
            env = probe if n == 1 and start == 0 else env_factory(n)
            _play(rec, env, policy, others, w, other_w, seat, start, seed, deterministic, bar)
    return rec.close()


def _play(rec: BatchRecorder, env: BatchedEnv, policy: Any, others: Any, w: np.ndarray,
          other_w: np.ndarray | None, seat: Callable[[int, int], int], start: int, seed: int,
          deterministic: bool, bar: Any) -> None:
    """One batch of matches ``start ..``: one episode per slot, recorded."""
    n, per, units = env.num_slots, env.agents_per_slot, rec.recorder.units
    seqs = [np.random.SeedSequence(seed, spawn_key=(SeedTag.EXPERT_EPISODE, start + s))
            for s in range(n)]  # fmt: skip
    rows = (np.arange(n)[:, None] * per + units[None]).reshape(-1)
    rest = np.setdiff1d(np.arange(env.num_agents), rows)
    groups = [(rows, SlotSeededActor(policy, row_keys(seqs, rows, per), deterministic))]
    if rest.size:
        keys = row_keys(seqs, rest, per, SeedTag.BOT_ACTION_NOISE)
        if isinstance(others, ContextualPolicy | ContextualActorCritic):
            groups.append((rest, SlotSeededActor(others, keys, False)))
        else:
            groups.append((rest, others.for_rows(keys) if hasattr(others, "for_rows")
                           else others))
    rollout = Rollout(env, groups)
    rollout.reset(seqs)
    players = np.array([seat(start + s, j) for s in range(n) for j in range(units.size)])
    env.set_weights(w[players], rows)
    if other_w is not None and rest.size:
        env.set_weights(other_w, rest)
    rec.begin(env)
    rec.limit = 1
    limit = 100 * int(getattr(getattr(env, "config", None), "max_steps", 1000))
    finished = 0
    for step in rollout.play():
        got = rec.after_step(step)
        finished += len(got)
        bar.update(len(got))
        if finished >= n:
            return
        if step.t > limit:
            raise RuntimeError("record_policy: episodes never ended (check the env's auto-reset)")
