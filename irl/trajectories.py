"""The toolkit's one trajectory type, and the env helpers every rollout shares.

:class:`Trajectories` holds E episodes padded to a common horizon T: observations, actions,
sub-reward vectors phi, the number of valid steps of each episode, the weights w the episode
was played under (NaN for real players whose w is unknown), the user it belongs to and, in
demonstrations of schema 2, who played every unit of its match (:mod:`irl.lineup`). IRL
only ever needs the per-episode sums of phi (:meth:`Trajectories.returns`).

The rollouts that fill it live in :mod:`irl.rollouts`. They are *slot-seeded*: an env is a
set of independent episode streams ("slots": an arena of :class:`arena.VectorArena`, a task
of :class:`arena.navigation.VectorNavigation`), every slot gets its own
``np.random.SeedSequence`` (:func:`slot_seeds`) and the policy's action noise of a learner
row is a counter-based hash of its slot seed and the step. A row's episode therefore depends
only on its slot seed and its w, never on which other users share the batch, which is what
lets the population IRL be split into shards that reproduce the whole-population run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from arena.protocol import BatchedEnv, Policy
from selfplay.checkpoint import ContextualPolicy
from selfplay.policy import ContextualActorCritic

BotPolicy = Policy
PolicyLike = ContextualActorCritic | ContextualPolicy | Policy
EnvFactory = Callable[[int], BatchedEnv]
"""``env_factory(num_slots) -> env`` with that many independent slots (arenas or tasks)."""


@dataclass(frozen=True)
class Trajectories:
    """E episodes padded to horizon T (steps at and past ``lengths[e]`` are zeros)."""

    obs: np.ndarray  # (E, T, D) float32, observation the action was chosen on
    actions: np.ndarray  # (E, T, A) int64, or float32 for continuous actions
    subrewards: np.ndarray  # (E, T, K) float32, phi of each step
    lengths: np.ndarray  # (E,) int64, valid steps (a unit's episode ends at its death)
    weights: np.ndarray  # (E, K) float64, w the episode was played under; NaN rows = unknown
    users: np.ndarray  # (E,) int64, user index
    subreward_names: tuple[str, ...]
    observation_names: tuple[str, ...]
    metadata: dict[str, Any] = field(default_factory=dict)
    final_obs: np.ndarray | None = None  # (E, D) float32, the observation after each
    # episode's last valid step (s' of its last transition); None where it was not recorded
    # Who played with whom (irl.lineup; all four or none, None for data that does not say):
    matches: np.ndarray | None = None  # (E,) int64, the match each episode was played in
    units: np.ndarray | None = None  # (E,) int64, the recorded unit (index in unit_names)
    lineup: np.ndarray | None = None  # (E, U) str, who played every unit of that match
    lineup_weights: np.ndarray | None = None  # (E, U, K) float64, w of policy: units, else NaN

    LINEUP = ("matches", "units", "lineup", "lineup_weights")

    def __post_init__(self) -> None:
        continuous = np.asarray(self.actions).dtype.kind == "f"
        conv = {"obs": np.float32, "actions": np.float32 if continuous else np.int64,
                "subrewards": np.float32,
                "lengths": np.int64, "weights": np.float64, "users": np.int64}  # fmt: skip
        for name, dtype in conv.items():
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=dtype))
        if self.final_obs is not None:
            object.__setattr__(self, "final_obs", np.asarray(self.final_obs, np.float32))
        for name, dtype in zip(self.LINEUP, (np.int64, np.int64, str, np.float64), strict=True):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=dtype))
        object.__setattr__(self, "subreward_names", tuple(str(s) for s in self.subreward_names))
        object.__setattr__(
            self, "observation_names", tuple(str(s) for s in self.observation_names)
        )
        problems = consistency_problems(self)
        if problems:
            raise ValueError("inconsistent Trajectories: " + "; ".join(problems))

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.obs.shape[1])

    def valid(self) -> np.ndarray:
        """(E, T) bool: which steps are real."""
        return np.arange(self.horizon)[None, :] < self.lengths[:, None]

    def returns(self) -> np.ndarray:
        """(E, K) float64: undiscounted sums of phi over each episode's valid steps."""
        phi = self.subrewards.astype(np.float64) * self.valid()[..., None]
        return phi.sum(axis=1)

    def next_obs(self, episode: int) -> np.ndarray:
        """(L, D) s' of every valid step of one episode: the next step's observation, and
        ``final_obs`` after the last one (ValueError if it was not recorded)."""
        if self.final_obs is None:
            raise ValueError("these Trajectories have no final_obs (recorded before it was "
                             "kept?): s' of the last step is unknown")
        n = int(self.lengths[episode])
        return np.concatenate([self.obs[episode, 1:n], self.final_obs[episode, None]])

    def user_ids(self) -> np.ndarray:
        """Sorted distinct user indices."""
        return np.unique(self.users)

    @property
    def has_lineup(self) -> bool:
        """Whether the episodes say who played every unit of their match."""
        return self.lineup is not None

    def select(self, index: np.ndarray) -> Trajectories:
        """The episodes at ``index`` (indices or a boolean mask), same metadata."""
        i = np.asarray(index)
        per_episode = ("obs", "actions", "subrewards", "lengths", "weights", "users",
                       "final_obs", *self.LINEUP)  # fmt: skip
        return dataclasses.replace(self, **{
            n: None if getattr(self, n) is None else getattr(self, n)[i] for n in per_episode})

    def for_user(self, user: int) -> Trajectories:
        """Episodes of one user (possibly none)."""
        return self.select(self.users == int(user))

    @staticmethod
    def concat(parts: Sequence[Trajectories]) -> Trajectories:
        """Episodes of several batches, padded to the longest horizon; names must agree.

        Metadata comes from the first part (merged keys of later parts are ignored).
        """
        if not parts:
            raise ValueError("concat: need at least one Trajectories")
        first = parts[0]
        for p in parts[1:]:
            if p.subreward_names != first.subreward_names:
                raise ValueError(
                    f"concat: sub-reward names differ: {first.subreward_names} vs "
                    f"{p.subreward_names}"
                )
            if p.observation_names != first.observation_names:
                raise ValueError("concat: observation names differ")
        t = max(p.horizon for p in parts)

        def pad(x: np.ndarray) -> np.ndarray:
            return np.pad(x, [(0, 0), (0, t - x.shape[1])] + [(0, 0)] * (x.ndim - 2))

        return Trajectories(
            obs=np.concatenate([pad(p.obs) for p in parts]),
            actions=np.concatenate([pad(p.actions) for p in parts]),
            subrewards=np.concatenate([pad(p.subrewards) for p in parts]),
            lengths=np.concatenate([p.lengths for p in parts]),
            weights=np.concatenate([p.weights for p in parts]),
            users=np.concatenate([p.users for p in parts]),
            subreward_names=first.subreward_names,
            observation_names=first.observation_names,
            metadata=dict(first.metadata),
            final_obs=None if any(p.final_obs is None for p in parts)
            else np.concatenate([p.final_obs for p in parts]),
            **_concat_lineups(parts),
        )


def _concat_lineups(parts: Sequence[Trajectories]) -> dict[str, np.ndarray | None]:
    """The lineup fields of ``parts`` joined (None unless every part has them; the parts'
    match ids must already be distinct, as one recording's are)."""
    if not all(p.has_lineup for p in parts):
        return dict.fromkeys(Trajectories.LINEUP)
    return {n: np.concatenate([getattr(p, n) for p in parts]) for n in Trajectories.LINEUP}


def consistency_problems(tr: Trajectories) -> list[str]:
    """Everything wrong with the arrays' shapes and values (empty list: consistent)."""
    out: list[str] = []
    for name, nd in (("obs", 3), ("actions", 3), ("subrewards", 3), ("lengths", 1),
                     ("weights", 2), ("users", 1)):  # fmt: skip
        if getattr(tr, name).ndim != nd:
            out.append(f"{name} must have {nd} dimensions, has shape {getattr(tr, name).shape}")
    if out:
        return out
    e, t, d = tr.obs.shape
    k = len(tr.subreward_names)
    want = {"actions": (e, t), "subrewards": (e, t, k), "lengths": (e,), "weights": (e, k),
            "users": (e,)}  # fmt: skip
    for name, shape in want.items():
        if getattr(tr, name).shape[: len(shape)] != shape:
            out.append(f"{name} has shape {getattr(tr, name).shape}, expected {shape}(...)")
    if tr.final_obs is not None and tr.final_obs.shape != (e, d):
        out.append(f"final_obs has shape {tr.final_obs.shape}, expected {(e, d)}")
    if tr.observation_names and len(tr.observation_names) != d:
        out.append(f"{len(tr.observation_names)} observation names for D={d} features")
    given = [n for n in tr.LINEUP if getattr(tr, n) is not None]
    if given and len(given) != len(tr.LINEUP):
        out.append(f"lineup fields {given} given without {sorted(set(tr.LINEUP) - set(given))}")
    elif given:
        u = tr.lineup.shape[1] if tr.lineup.ndim == 2 else -1
        want = {"matches": (e,), "units": (e,), "lineup": (e, u), "lineup_weights": (e, u, k)}
        out += [f"{n} has shape {getattr(tr, n).shape}, expected {shape}"
                for n, shape in want.items() if getattr(tr, n).shape != shape]
    if out:
        return out
    if np.any(tr.lengths < 0) or np.any(tr.lengths > t):
        out.append(f"lengths must lie in [0, {t}], got range [{tr.lengths.min()}, "
                   f"{tr.lengths.max()}]")  # fmt: skip
    if np.any(tr.users < 0):
        out.append("users must be non-negative indices")
    if not np.all(np.isfinite(tr.obs)) or not np.all(np.isfinite(tr.subrewards)):
        out.append("obs and subrewards must be finite")
    if tr.actions.dtype.kind == "f":
        if not np.all(np.isfinite(tr.actions)):
            out.append("continuous actions must be finite")
    elif np.any(tr.actions < 0):
        out.append("actions must be non-negative")
    known = ~np.isnan(tr.weights).any(axis=1)
    w = tr.weights[known]
    if w.size and (np.any(~np.isfinite(w)) or np.any(w < 0)
                   or not np.allclose(w.sum(1), 1.0, atol=1e-6)):  # fmt: skip
        out.append("weights rows must be on the simplex or all NaN (unknown)")
    return out


# ---- env helpers ----------------------------------------------------------------------------
def observation_names(env: BatchedEnv) -> tuple[str, ...]:
    return tuple(env.observation_names)


def env_config_dict(env: BatchedEnv) -> dict[str, Any]:
    """The env's configuration as a JSON-able dict, tagged by type (``env.config_dict()``)."""
    return _jsonable(env.config_dict())


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def slot_seeds(seed: int | Sequence[np.random.SeedSequence], n: int
               ) -> list[np.random.SeedSequence]:
    """``SeedSequence(seed).spawn(n)`` (what ``VectorArena.reset(seed)`` uses), or the list."""
    if isinstance(seed, Sequence):
        seqs = list(seed)
        if len(seqs) != n:
            raise ValueError(f"seeds: expected {n} SeedSequences (one per slot), got {len(seqs)}")
        return seqs
    return np.random.SeedSequence(int(seed)).spawn(n)


def default_learner_rows(env: BatchedEnv, unit: int = 0) -> np.ndarray:
    """Agent ``unit`` of every slot (unit 0 = home_0 of every arena; every navigation task)."""
    return np.arange(env.num_slots, dtype=np.int64) * env.agents_per_slot + int(unit)
