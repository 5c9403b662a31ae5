"""The core of every recorder: per-unit episodes of whole matches, who played them, on disk.

A :class:`Recorder` knows the game (:class:`Game`: the env config, the 64 observation names
the policy reads, the sub-rewards, the action sizes and the units with their teams), which
units it records, and who played each unit of each match:

* ``players``: the player id (an integer ``>= 0``) of each recorded unit, a mapping ``{unit
  name: id}``, a callable ``(match id, unit name) -> id`` (so a studio can say "home_1 of
  match 17 was user 42"), or one id when one unit is recorded; default: the unit's index;
* ``user_names``: ``{id: name}`` (e.g. ``{42: "alice"}``), default the id as a string;
* ``others``: who played the units not recorded: a bot or policy object (described by
  :func:`irl.lineup.describe`), a token string (``"bot:heuristic"``, ``"player:7"``,
  ``"unknown"``), or a mapping ``{unit name: either}``; default ``"unknown"``;
* ``true_weights``: the w each recorded episode was played under, if known: ``None`` (real
  players: NaN), ``"env"`` (the env's weights of the unit: simulated players), one vector,
  ``{unit name: vector}`` or a callable ``(match id, unit name) -> vector or None``.

The views (:mod:`irl.record.wrappers`, :mod:`irl.record.batched`) buffer the steps of the
running matches in an :class:`EpisodeBuffer` and hand each finished match to
:meth:`Recorder.add_match`; :meth:`Recorder.flush` writes what finished as one durable part
(:mod:`irl.record.stream`) and :meth:`Recorder.close` merges the parts into the file.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arena.protocol import check_simplex
from irl.lineup import UNKNOWN, describe
from irl.record.stream import DemoStream
from irl.rollouts import policy_info
from irl.trajectories import Trajectories

__all__ = ["EpisodeBuffer", "Game", "Recorder"]

Players = Mapping[str, int] | Callable[[int, str], int] | int | None
Others = Any  # a bot or policy object, a token string, or {unit name: either}
TrueWeights = str | Sequence[float] | np.ndarray | Mapping[str, Any] | Callable | None
_TOKEN = re.compile(r"^(player:\d+|bot:[A-Za-z0-9_.-]+|policy:[0-9a-f]{8,64}|unknown)$")


@dataclass(frozen=True)
class Game:
    """What a recording is of: the header every part of it shares."""

    env_config: dict[str, Any]
    """The env as ``irl.trajectories.env_config_dict`` gives it (what IRL will simulate)."""
    observation_names: tuple[str, ...]
    """The features recorded, the policy's inputs without w (``arena.OBSERVATION_NAMES``)."""
    subreward_names: tuple[str, ...]
    action_nvec: tuple[int, ...]
    unit_names: tuple[str, ...]
    unit_teams: tuple[str, ...]
    action_box: dict[str, list[float]] | None = None
    """Continuous actions: ``ActionBox.to_dict()`` (``action_nvec`` is then empty)."""


class EpisodeBuffer:
    """The running episodes of ``slots`` matches x ``units`` recorded units, in arrays that
    double their horizon when an episode outgrows it (so memory is bounded by the matches in
    progress, whatever the session's length)."""

    def __init__(self, slots: int, units: int, game: Game, horizon: int = 160) -> None:
        box = game.action_box
        d, k = len(game.observation_names), len(game.subreward_names)
        a = len(game.action_nvec) if box is None else len(box["low"])
        s, r, t = int(slots), int(units), max(int(horizon), 1)
        self.obs = np.zeros((s, r, t, d), np.float32)
        self.actions = np.zeros((s, r, t, a), np.int64 if box is None else np.float32)
        self.subrewards = np.zeros((s, r, t, k), np.float32)
        self.final_obs = np.zeros((s, r, d), np.float32)
        self.lengths = np.zeros((s, r), np.int64)
        self.weights = np.full((s, len(game.unit_names), k), np.nan)  # w at the match's start
        self.started = np.zeros(s, bool)

    def start(self, slot: int, weights: np.ndarray | None) -> None:
        """Slot ``slot`` begins a match whose units play at ``weights`` (U, K), if known."""
        self.clear(slot)
        self.started[slot] = True
        if weights is not None:
            self.weights[slot] = weights

    def add(self, slot: np.ndarray, unit: np.ndarray, obs: np.ndarray, actions: np.ndarray,
            subrewards: np.ndarray, next_obs: np.ndarray) -> None:
        """One step of the (slot, recorded unit) pairs given, vectorised over them."""
        t = self.lengths[slot, unit]
        if t.size and t.max() >= self.obs.shape[2]:
            self._grow()
        self.obs[slot, unit, t] = obs
        self.actions[slot, unit, t] = actions
        self.subrewards[slot, unit, t] = subrewards
        self.final_obs[slot, unit] = next_obs
        self.lengths[slot, unit] = t + 1

    def _grow(self) -> None:
        for name in ("obs", "actions", "subrewards"):
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.zeros_like(a)], axis=2))

    def take(self, slot: int) -> dict[str, np.ndarray]:
        """The finished match of ``slot`` (copies, trimmed to its longest episode); the
        slot is empty afterwards."""
        t = max(int(self.lengths[slot].max()), 1)
        out = {"obs": self.obs[slot, :, :t].copy(), "actions": self.actions[slot, :, :t].copy(),
               "subrewards": self.subrewards[slot, :, :t].copy(),
               "final_obs": self.final_obs[slot].copy(), "lengths": self.lengths[slot].copy(),
               "weights": self.weights[slot].copy()}  # fmt: skip
        self.clear(slot)
        return out

    def clear(self, slot: int) -> None:
        t = int(self.lengths[slot].max()) if self.lengths.shape[1] else 0
        for a in (self.obs, self.actions, self.subrewards):
            a[slot, :, :t] = 0  # padding must be zeros, and only the used steps are dirty
        self.lengths[slot] = 0
        self.weights[slot] = np.nan
        self.started[slot] = False


class Recorder:
    """Whole matches of ``game`` -> a demonstrations file ``out`` (schema 2), streamed.

    Args:
        out: the file to write (``.npz``); parts go to ``<out>.parts/`` until :meth:`close`.
        game: what is recorded (:class:`Game`).
        units: names of the units to record (default: every unit).
        players, user_names, others, true_weights: see the module docstring.
        metadata: JSON-able extras for the file's ``extra`` (policy, seeds, session...).

    Every argument is checked here, before anything is played or written.
    """

    def __init__(self, out: str | os.PathLike, game: Game, *, units: Sequence[str] | None = None,
                 players: Players = None, user_names: Mapping[int, str] | None = None,
                 others: Others = None, true_weights: TrueWeights = None,
                 metadata: Mapping[str, Any] | None = None) -> None:
        self.game = game
        names = list(game.unit_names)
        chosen = list(names if units is None else ([units] if isinstance(units, str) else units))
        unknown = [u for u in chosen if u not in names]
        if unknown or not chosen or len(set(chosen)) != len(chosen):
            raise ValueError(f"units: expected distinct unit names among {names}, got {chosen}")
        self.units = np.array([names.index(u) for u in chosen], np.int64)
        self.unit_names = chosen
        self._players = self._check_players(players)
        self.user_names = {int(k): str(v) for k, v in (user_names or {}).items()}
        self._true = self._check_true_weights(true_weights)
        self._others = self._describe_others(others)
        self.extra = {"recorded_with": "irl.record", "units": chosen, **dict(metadata or {})}
        self.stream = DemoStream(out)
        self._pending: list[Trajectories] = []
        self._next_id = 0
        self.matches = 0  # matches finished and kept
        self.path: Path | None = None

    # ------------------------------------------------------------------ arguments
    def _check_players(self, players: Players) -> Callable[[int, str], int]:
        recorded = self.unit_names
        if players is None:
            return lambda match, unit: self.game.unit_names.index(unit)
        if isinstance(players, int | np.integer) and not isinstance(players, bool):
            if len(recorded) != 1:
                raise ValueError(f"players: one id for {len(recorded)} recorded units; give "
                                 "{unit name: id} or a callable (match, unit) -> id")
            _user_id(players, "players")
            return lambda match, unit: int(players)
        if isinstance(players, Mapping):
            missing = [u for u in recorded if u not in players]
            extra = sorted(set(players) - set(self.game.unit_names))
            if missing or extra:
                what = [f"no id for the recorded unit(s) {missing}"] if missing else []
                what += [f"unknown unit(s) {extra}"] if extra else []
                raise ValueError(f"players: {'; '.join(what)} (units: "
                                 f"{list(self.game.unit_names)})")
            ids = {u: _user_id(players[u], f"players[{u!r}]") for u in players}
            return lambda match, unit: ids[unit]
        if callable(players):
            return players
        raise ValueError(f"players: expected {{unit name: id}}, a callable (match, unit) -> id "
                         f"or an id, got {type(players).__name__}")

    def _check_true_weights(self, spec: TrueWeights) -> Callable[[int, str, np.ndarray | None],
                                                                  np.ndarray | None]:
        k = len(self.game.subreward_names)
        if spec is None:
            return lambda match, unit, env_w: None
        if isinstance(spec, str):
            if spec != "env":
                raise ValueError(f"true_weights: expected None, 'env', a vector, a mapping or a "
                                 f"callable, got {spec!r}")
            return lambda match, unit, env_w: env_w
        if isinstance(spec, Mapping):
            extra = sorted(set(spec) - set(self.unit_names))
            if extra:
                raise ValueError(f"true_weights: {extra} are not recorded units "
                                 f"{self.unit_names}")
            table = {u: check_simplex(w, k, f"true_weights[{u!r}]") for u, w in spec.items()}
            return lambda match, unit, env_w: table.get(unit)
        if callable(spec):
            return lambda match, unit, env_w: spec(match, unit)
        w = check_simplex(spec, k, "true_weights")
        return lambda match, unit, env_w: w

    def _describe_others(self, others: Others) -> dict[int, tuple[str, dict[str, Any]]]:
        """Token and parameters of every unit not recorded."""
        names = self.game.unit_names
        rest = [u for u in range(len(names)) if u not in self.units]
        if isinstance(others, Mapping):
            unknown = sorted(set(others) - set(names))
            recorded = sorted(set(others) & set(self.unit_names))
            if unknown or recorded:
                raise ValueError(f"others: {unknown or recorded} are "
                                 f"{'not units' if unknown else 'recorded units'} (units not "
                                 f"recorded: {[names[u] for u in rest]})")
            return {u: _token(others.get(names[u]), names[u]) for u in rest}
        return {u: _token(others, names[u]) for u in rest}

    # ------------------------------------------------------------------ matches
    def next_match(self) -> int:
        """A fresh match id (the views number matches in the order they start)."""
        self._next_id += 1
        return self._next_id - 1

    def lineup(self, match: int, env_weights: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray, dict[str, Any], dict[str, Any]]:
        """Who played every unit of ``match``: tokens (U,), w of policy units (U, K), and the
        bots and policies named."""
        u, k = len(self.game.unit_names), len(self.game.subreward_names)
        tokens = np.full(u, UNKNOWN, dtype="<U80")
        weights = np.full((u, k), np.nan)
        bots: dict[str, Any] = {}
        policies: dict[str, Any] = {}
        for j, name in zip(self.units, self.unit_names, strict=True):
            tokens[j] = f"player:{self.user(match, name)}"
        for j, (token, params) in self._others.items():
            tokens[j] = token
            if token.startswith("bot:"):
                bots[token[4:]] = params
            elif token.startswith("policy:"):
                policies[token[7:]] = params
                if env_weights is None or not np.all(np.isfinite(env_weights[j])):
                    raise ValueError(f"match {match}: unit {self.game.unit_names[j]} is played "
                                     f"by {token[:19]}... at unknown weights")
                weights[j] = env_weights[j]
        return tokens, weights, bots, policies

    def user(self, match: int, unit: str) -> int:
        return _user_id(self._players(match, unit), f"the player of {unit} in match {match}")

    def add_match(self, match: int, episodes: Mapping[str, np.ndarray]) -> None:
        """A finished match: ``episodes`` as :meth:`EpisodeBuffer.take` gives it (one row per
        recorded unit); units that never acted are left out. Written at :meth:`flush`."""
        keep = np.flatnonzero(episodes["lengths"] > 0)
        if keep.size == 0:
            return
        env_w = episodes.get("weights")
        env_w = None if env_w is None or np.isnan(env_w).all() else env_w
        tokens, lw, bots, policies = self.lineup(match, env_w)
        users = np.array([self.user(match, self.unit_names[r]) for r in keep], np.int64)
        if len(set(users.tolist())) != users.size:
            raise ValueError(f"match {match}: one player on two units ({users.tolist()}, units "
                             f"{[self.unit_names[r] for r in keep]})")
        k = len(self.game.subreward_names)
        true = np.full((keep.size, k), np.nan)
        for i, r in enumerate(keep):
            unit = self.units[r]
            w = self._true(match, self.unit_names[r], None if env_w is None else env_w[unit])
            if w is not None:
                true[i] = check_simplex(w, k, f"true weights of {self.unit_names[r]} in match "
                                              f"{match}")  # fmt: skip
        n = keep.size
        meta = {"env_config": self.game.env_config, "action_nvec": list(self.game.action_nvec),
                "unit_names": list(self.game.unit_names),
                "unit_teams": list(self.game.unit_teams), "bots": bots, "policies": policies,
                "extra": self.extra}  # fmt: skip
        if self.game.action_box is not None:
            meta["action_box"] = self.game.action_box
        self._pending.append(Trajectories(
            obs=episodes["obs"][keep], actions=episodes["actions"][keep],
            subrewards=episodes["subrewards"][keep], lengths=episodes["lengths"][keep],
            final_obs=episodes["final_obs"][keep], weights=true, users=users,
            subreward_names=self.game.subreward_names,
            observation_names=self.game.observation_names, metadata=meta,
            matches=np.full(n, match), units=self.units[keep],
            lineup=np.repeat(tokens[None], n, axis=0),
            lineup_weights=np.repeat(lw[None], n, axis=0)))
        self.matches += 1

    def flush(self) -> Path | None:
        """Write the matches finished since the last flush as one durable part."""
        if not self._pending:
            return None
        parts, self._pending = self._pending, []
        traj = Trajectories.concat(parts)
        traj.metadata["bots"] = {k: v for p in parts for k, v in p.metadata["bots"].items()}
        traj.metadata["policies"] = {k: v for p in parts
                                     for k, v in p.metadata["policies"].items()}  # fmt: skip
        names = {int(u): self.user_names.get(int(u), str(int(u))) for u in traj.user_ids()}
        return self.stream.append(traj, names)

    def close(self) -> Path | None:
        """Flush, merge every part into the file and return its path (None if no match was
        finished: nothing is written)."""
        self.flush()
        self.path = self.stream.close()
        return self.path

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _user_id(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{what}: expected a player id (an integer >= 0), got {value!r}")
    return int(value)


def _token(who: Any, unit: str) -> tuple[str, dict[str, Any]]:
    """The lineup token and parameters of whoever plays ``unit`` (None: unknown)."""
    if who is None:
        return UNKNOWN, {}
    if isinstance(who, str):
        if not _TOKEN.match(who):
            raise ValueError(f"others[{unit!r}]: {who!r} is none of player:<id>, bot:<name>, "
                             "policy:<sha256>, unknown")
        return who, {}
    if not callable(who):
        raise ValueError(f"others[{unit!r}]: expected a bot, a policy or a token, got "
                         f"{type(who).__name__}")
    token, params = describe(who)
    if token.startswith("policy:"):
        params = {**params, **policy_info(who)}
    return token, params
