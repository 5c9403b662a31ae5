"""Simulated player populations with known reward weights (Section 4.2.3).

A population is a list of sub-populations, each a number of users whose weights come from
one distribution: Beta(a, b) for K = 2 (w = [b, 1 - b], b the weight of the first
sub-reward, the paper's w_dmg) or Dirichlet(alpha) for any K. Every user then plays N
episodes with the contextual policy, batched over users (``max_slots`` slots at a time).

The default is the paper's Derk population: 20 users with w_dmg ~ Beta(127.2, 31.8)
("pop1", damage dealers) and 25 with w_dmg ~ Beta(9.6, 17.8) ("pop2", healers), 128 episodes
each. Episode k of user u is seeded by (seed, u, SeedTag.EXPERT_EPISODE, k) alone, so the
recorded demonstrations do not depend on the batching, and never coincide with the IRL's own
simulations (:class:`irl.seeds.SeedTag`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from irl.gradient import user_seed
from irl.rollouts import simulate, simulate_returns
from irl.seeds import SeedTag
from irl.trajectories import BotPolicy, EnvFactory, PolicyLike, Trajectories, default_learner_rows


@dataclass(frozen=True)
class SubPopulation:
    """``size`` users with w ~ ``distribution(params)``; ``"beta"`` needs K = 2."""

    name: str
    size: int
    distribution: str  # "beta" (params (a, b), on w[0]) or "dirichlet" (params alpha, K values)
    params: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.size < 0:
            raise ValueError(f"{self.name}: size must be >= 0, got {self.size}")
        if self.distribution not in ("beta", "dirichlet"):
            raise ValueError(f"{self.name}: distribution must be 'beta' or 'dirichlet'")
        if self.distribution == "beta" and len(self.params) != 2:
            raise ValueError(f"{self.name}: Beta needs two parameters (a, b)")
        if not all(p > 0 for p in self.params):
            raise ValueError(f"{self.name}: parameters must be positive, got {self.params}")

    def scaled(self, factor: float) -> SubPopulation:
        """The same distribution with round(size * factor) users (at least 1)."""
        return SubPopulation(self.name, max(1, round(self.size * factor)), self.distribution,
                             self.params)  # fmt: skip


DERK_POPULATION: tuple[SubPopulation, ...] = (
    SubPopulation("pop1", 20, "beta", (127.2, 31.8)),
    SubPopulation("pop2", 25, "beta", (9.6, 17.8)),
)


def sample_weights(subpops: Sequence[SubPopulation], num_subrewards: int, seed: int = 0
                   ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Weights (U, K) of every user, sub-populations in order, and each user's label."""
    seq = np.random.SeedSequence(int(seed), spawn_key=(SeedTag.POPULATION_WEIGHTS,))
    rng = np.random.default_rng(seq)
    k = int(num_subrewards)
    ws, labels = [], []
    for sp in subpops:
        if sp.distribution == "beta":
            if k != 2:
                raise ValueError(f"{sp.name}: Beta weights need K = 2 sub-rewards, env has {k}")
            b = rng.beta(sp.params[0], sp.params[1], size=sp.size)
            w = np.stack([b, 1.0 - b], axis=1)
        else:
            if len(sp.params) != k:
                raise ValueError(f"{sp.name}: Dirichlet needs {k} parameters")
            w = rng.dirichlet(sp.params, size=sp.size)
        ws.append(w)
        labels += [sp.name] * sp.size
    return np.concatenate(ws).reshape(-1, k), tuple(labels)


@dataclass(frozen=True)
class Population:
    """Simulated users: ids, true weights, sub-population labels and their episodes."""

    user_ids: np.ndarray  # (U,) int64
    weights: np.ndarray  # (U, K) true w
    labels: tuple[str, ...]  # (U,) sub-population of each user
    returns: np.ndarray  # (U, N, K) sub-reward returns of every episode
    trajectories: Trajectories | None  # the full episodes, unless recorded lean

    def expert_returns(self) -> dict[int, np.ndarray]:
        """{user id: (N, K)}, the input of :func:`irl.gradient.solve_population`."""
        return {int(u): self.returns[j] for j, u in enumerate(self.user_ids)}


def record_population(policy: PolicyLike, env_factory: EnvFactory, weights: np.ndarray,
                      episodes: int, seed: int = 0, labels: Sequence[str] | None = None,
                      user_ids: Sequence[int] | None = None, bot: BotPolicy | None = None,
                      lean: bool = False, max_slots: int = 512, learner_unit: int = 0,
                      deterministic: bool = False) -> Population:
    """Play ``episodes`` episodes per user (user j under ``weights[j]``), one slot per
    (user, episode), ``max_slots`` slots per batched rollout. ``lean`` keeps only returns."""
    w = np.asarray(weights, np.float64)
    ids = np.arange(len(w)) if user_ids is None else np.asarray(user_ids, np.int64)
    if ids.shape != (len(w),):
        raise ValueError(f"user_ids: expected {len(w)} ids, got shape {ids.shape}")
    lab = tuple(labels) if labels is not None else ("all",) * len(w)
    jobs = [(j, e) for j in range(len(w)) for e in range(int(episodes))]
    rets, parts = [], []
    for start in range(0, len(jobs), max_slots):
        chunk = jobs[start:start + max_slots]
        env = env_factory(len(chunk))
        rows = default_learner_rows(env, learner_unit)
        seqs = [user_seed(seed, int(ids[j]), SeedTag.EXPERT_EPISODE, e) for j, e in chunk]
        cw = w[[j for j, _ in chunk]]
        if lean:
            res = simulate_returns(env, policy, cw, learner_rows=rows, episodes=1, bot=bot,
                                   seed=seqs, deterministic=deterministic)  # fmt: skip
            rets.append(res.returns[:, 0])
        else:
            tr = simulate(env, policy, cw, learner_rows=rows, episodes=1, bot=bot, seed=seqs,
                          users=ids[[j for j, _ in chunk]], deterministic=deterministic,
                          metadata={"population_seed": int(seed)},
                          first_match=start)  # fmt: skip
            parts.append(tr)
            rets.append(tr.returns())
    traj = None
    if parts:
        traj = Trajectories.concat(parts)
        traj.metadata["user_labels"] = {str(int(u)): lab[j] for j, u in enumerate(ids)}
        traj.metadata["user_names"] = {int(u): f"user_{int(u)}" for u in ids}
    returns = np.concatenate(rets).reshape(len(w), int(episodes), -1)
    return Population(ids, w, lab, returns, traj)


def simulate_population(policy: PolicyLike, env_factory: EnvFactory, num_subrewards: int,
                        subpops: Sequence[SubPopulation] = DERK_POPULATION,
                        episodes: int = 128, seed: int = 0, **kwargs: object) -> Population:
    """Sample the users' weights from ``subpops`` and record their episodes (paper default:
    the Derk population, 128 episodes each)."""
    w, labels = sample_weights(subpops, num_subrewards, seed)
    return record_population(policy, env_factory, w, episodes, seed, labels=labels,
                             **kwargs)  # type: ignore[arg-type]
