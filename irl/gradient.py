"""Gradient-based IRL with a pretrained contextual policy (Section 3.2.4, Algorithm 2 lines
5-8, Appendix A and B.2), solved for a whole population of users at once.

For user u with weights w = softmax(nu) the surrogate loss of equations 3/8 is

    L(nu) = w . mean(returns of the last N_w simulated episodes, played with pi(., w))
          - w . mean(returns of N_expert randomly sampled expert episodes),

the simulated returns entering as constants (the stop-gradient of eq. 3: no gradient
through sampling). Then dL/dw = E_sim[phi] - E_expert[phi], minus equation 6's gradient of
the log-likelihood, so descending L ascends the likelihood; the softmax carries it to nu.
Table 2's navigation preset clamps the loss at 0 (B.2): max(0, L).

Population: nu is one (U, K) tensor and one ``torch.optim.Adam`` updates it. The loss is the
*sum* of the users' losses, so each user's gradient is its own, and Adam's update is
element-wise (its moments, bias correction and step are per entry), so this is exactly U
independent Adams run side by side (tested). Each iteration plays N_sim episodes for every
user in one batched rollout (slot ``j * N_sim + i`` plays user j's current w), pushes them
into a per-user ring buffer of the last N_w returns and takes U_IRL Adam steps.

Seeds: everything a user sees (the initial nu, the expert batches, each slot's episode and
action noise) is derived from ``SeedSequence(seed, spawn_key=(user_id, ...))``, so a user's
result does not depend on which other users are solved with it: a population can be split
into shards (:func:`shard`) solved on different machines with identical per-user results.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from arena.cli import positive_int, positive_number
from arena.protocol import check_simplex
from irl.processes import map_in_processes, process_count
from irl.rollouts import simulate_returns
from irl.seeds import SeedTag
from irl.trajectories import BotPolicy, EnvFactory, PolicyLike, Trajectories, default_learner_rows


@dataclass(frozen=True)
class IRLConfig:
    """Hyperparameters of the IRL loop; defaults are the Derk column of Table 2."""

    iterations: int = 40
    """I, Table 2: IRL iterations (each: simulate, then U_IRL updates)."""
    lr: float = 0.1
    """alpha_IRL, Table 2: Adam learning rate on nu."""
    n_sim: int = 32
    """N_sim, Table 2: episodes simulated per user per iteration at current w."""
    n_w: int = 32
    """N_w, Table 2: the last N_w simulated episodes estimate E_sim[phi]."""
    n_expert: int = 32
    """N_expert, Table 2: expert episodes sampled per update for E_expert."""
    updates_per_iteration: int = 1
    """U_IRL, Table 2: Adam steps per iteration."""
    clamp: bool = False
    """B.2: minimise max(0, L) (the nav preset) instead of L."""
    init: str = "random"
    """random: nu ~ N(0, init_scale^2) per user (paper); uniform: nu = 0."""
    init_scale: float = 1.0
    """Our choice: std of the random initial nu."""
    deterministic: bool = False
    """Our choice: sample actions (paper) or take the mode."""
    average_last: int = 1
    """Ours: report the mean w of the last N iterations (1 = the last iterate, the paper);
    averaging smooths the oscillation that B.2 describes."""
    preset: str = "derk"
    """Name of the preset these values started from (for results)."""

    def __post_init__(self) -> None:
        for name in ("iterations", "n_sim", "n_w", "n_expert", "updates_per_iteration",
                     "average_last"):
            positive_int("IRLConfig", name, getattr(self, name))
        for name in ("lr", "init_scale"):
            positive_number("IRLConfig", name, getattr(self, name))
        if self.init not in ("random", "uniform"):
            raise ValueError(f"IRLConfig.init must be 'random' or 'uniform', got {self.init!r}")

    @classmethod
    def derk(cls, **overrides: Any) -> IRLConfig:
        """Table 2, Derk column: I=40, lr 0.1, N_sim 32, N_w 32, N_expert 32, U_IRL 1."""
        return replace(cls(), **overrides)

    @classmethod
    def nav5d(cls, **overrides: Any) -> IRLConfig:
        """Table 2, 5-D navigation column: I=1200, lr 0.01, N_sim 1, N_w 8 (last),
        N_expert 32, U_IRL 2, loss clamped at 0 (B.2)."""
        base = cls(iterations=1200, lr=0.01, n_sim=1, n_w=8, n_expert=32,
                   updates_per_iteration=2, clamp=True, preset="nav5d")  # fmt: skip
        return replace(base, **overrides)


PRESETS: dict[str, IRLConfig] = {"derk": IRLConfig.derk(), "nav5d": IRLConfig.nav5d()}


def irl_loss(nu: torch.Tensor, sim_mean: torch.Tensor, expert_mean: torch.Tensor,
             clamp: bool = False) -> torch.Tensor:
    """Per-user surrogate loss (U,) of equation 8 with w = softmax(nu); ``sim_mean`` and
    ``expert_mean`` are (U, K) mean sub-reward returns (constants)."""
    w = torch.softmax(nu, dim=-1)
    loss = (w * (sim_mean - expert_mean)).sum(-1)
    return loss.clamp(min=0.0) if clamp else loss


def user_seed(seed: int, user_id: int, *path: int) -> np.random.SeedSequence:
    """The seed of one thing a user sees: ``SeedSequence(seed, spawn_key=(user_id, *path))``."""
    return np.random.SeedSequence(int(seed), spawn_key=(int(user_id), *map(int, path)))


def shard(user_ids: Sequence[int], num_shards: int, index: int) -> list[int]:
    """Users of shard ``index`` of ``num_shards`` (round robin), for splitting a population
    over processes or machines; results per user equal those of the whole run."""
    if not 0 <= index < num_shards:
        raise ValueError(f"shard index {index} outside [0, {num_shards})")
    return [int(u) for u in list(user_ids)[index::num_shards]]


@dataclass(frozen=True)
class IRLResult:
    """Recovered weights and the record of the run, users in the order they were given."""

    user_ids: np.ndarray  # (U,) int64
    weights: np.ndarray  # (U, K) recovered w = softmax(nu) after the last iteration
    nu: np.ndarray  # (U, K) final unconstrained parameters
    w_history: np.ndarray  # (I + 1, U, K) w before the first and after every iteration
    loss_history: np.ndarray  # (I, U) unclamped loss L at the last update of each iteration
    env_steps: np.ndarray  # (U,) env steps of the user's slots (a slot: an arena or a task)
    learner_steps: np.ndarray  # (U,) steps the user's simulated unit actually acted
    seconds: float  # wall time of the whole solve
    subreward_names: tuple[str, ...]
    config: dict[str, Any] = field(default_factory=dict)

    def recovered(self, last: int = 1) -> np.ndarray:
        """Mean w over the last ``last`` iterations (smooths the oscillation of B.2)."""
        return self.w_history[-int(last):].mean(axis=0)

    def select(self, user_ids: Sequence[int]) -> IRLResult:
        """The rows of these users, in this order."""
        pick = np.array([self.for_user(u) for u in user_ids], np.int64)
        return replace(self, user_ids=self.user_ids[pick], weights=self.weights[pick],
                       nu=self.nu[pick], w_history=self.w_history[:, pick],
                       loss_history=self.loss_history[:, pick],
                       env_steps=self.env_steps[pick], learner_steps=self.learner_steps[pick])

    def for_user(self, user_id: int) -> int:
        """Position of ``user_id`` in the arrays."""
        hits = np.flatnonzero(self.user_ids == int(user_id))
        if hits.size == 0:
            raise KeyError(f"user {user_id} was not solved")
        return int(hits[0])

    @staticmethod
    def concat(parts: Sequence[IRLResult]) -> IRLResult:
        """Join shard results (same config), users in the order of ``parts``."""
        first = parts[0]
        return IRLResult(
            user_ids=np.concatenate([p.user_ids for p in parts]),
            weights=np.concatenate([p.weights for p in parts]),
            nu=np.concatenate([p.nu for p in parts]),
            w_history=np.concatenate([p.w_history for p in parts], axis=1),
            loss_history=np.concatenate([p.loss_history for p in parts], axis=1),
            env_steps=np.concatenate([p.env_steps for p in parts]),
            learner_steps=np.concatenate([p.learner_steps for p in parts]),
            seconds=float(sum(p.seconds for p in parts)),
            subreward_names=first.subreward_names, config=first.config,
        )  # fmt: skip


def expert_returns_by_user(traj: Trajectories) -> dict[int, np.ndarray]:
    """{user id: (N_u, K) sub-reward returns} from demonstrations."""
    r = traj.returns()
    return {int(u): r[traj.users == u] for u in traj.user_ids()}


def _as_user_list(expert: Mapping[int, np.ndarray] | Sequence[np.ndarray] | Trajectories,
                  user_ids: Sequence[int] | None) -> tuple[list[int], list[np.ndarray]]:
    if isinstance(expert, Trajectories):
        expert = expert_returns_by_user(expert)
    if isinstance(expert, Mapping):
        ids = [int(u) for u in (user_ids if user_ids is not None else expert)]
        missing = [u for u in ids if u not in expert]
        if missing:
            raise ValueError(f"no expert returns for users {missing}")
        data = [np.asarray(expert[u], np.float64) for u in ids]
    else:
        data = [np.asarray(x, np.float64) for x in expert]
        ids = list(range(len(data))) if user_ids is None else [int(u) for u in user_ids]
        if len(ids) != len(data):
            raise ValueError(f"{len(ids)} user ids for {len(data)} users' expert returns")
    if not data:
        raise ValueError("no users to solve")
    if len(set(ids)) != len(ids) or min(ids) < 0:
        raise ValueError(f"user ids must be distinct non-negative integers, got {ids}")
    k = data[0].shape[-1]
    for u, x in zip(ids, data, strict=True):
        if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] != k or not np.all(np.isfinite(x)):
            raise ValueError(f"user {u}: expert returns must be finite (N>=1, K={k}), got "
                             f"shape {x.shape}")  # fmt: skip
    return ids, data


def solve_population(expert: Mapping[int, np.ndarray] | Sequence[np.ndarray] | Trajectories,
                     policy: PolicyLike, env_factory: EnvFactory, config: IRLConfig,
                     seed: int = 0, user_ids: Sequence[int] | None = None,
                     bot: BotPolicy | None = None, learner_unit: int = 0,
                     shard_size: int | None = None, progress: bool = True,
                     callback: Callable[[int, np.ndarray], None] | None = None,
                     init_weights: Mapping[int, np.ndarray] | None = None,
                     workers: int = 1) -> IRLResult:
    """Recover every user's w from their expert sub-reward returns (Algorithm 2, 5-8).

    Args:
        expert: {user id: (N_u, K) returns}, a list of (N_u, K) arrays, or Trajectories.
        policy: the pretrained contextual policy.
        env_factory: builds an env with a given number of slots (see :data:`EnvFactory`).
        config: :class:`IRLConfig` (e.g. ``IRLConfig.derk()``).
        seed: root seed; per-user seeds are derived from (seed, user id).
        user_ids: ids of the users (and order) to solve; default all / 0..U-1.
        bot: policy of the non-learner rows (arena: e.g. ``HeuristicBot()``).
        learner_unit: which row of a slot the user plays (arena: unit 0 = home_0).
        shard_size: solve at most this many users per batched rollout (bounds memory); the
            result per user is the same for any value.
        progress: show a tqdm bar over iterations.
        callback: ``callback(iteration, w (U, K))`` after every iteration.
        init_weights: {user id: w} to start from instead of ``config.init`` (e.g. the
            amortised estimate, which gradient IRL then refines).
        workers: processes solving round-robin shards of the users side by side
            (:mod:`irl.processes`; 0: one per usable CPU). A user's result is the same in
            any shard; the bar follows this process's shard, and ``callback`` needs one
            process. A policy, env factory or bot that cannot be pickled keeps one.
    """
    ids, data = _as_user_list(expert, user_ids)
    shared = (policy, env_factory, config, seed, bot, learner_unit, shard_size)
    workers = process_count(workers, len(ids), *shared) if callback is None else 1
    if workers > 1:
        parts = [shard(ids, workers, i) for i in range(workers)]
        by_user = dict(zip(ids, data, strict=True))
        results: list[IRLResult | None] = [None] * workers

        def keep(i: int, result: IRLResult) -> None:
            results[i] = result

        calls = [({u: by_user[u] for u in part},
                  None if init_weights is None else {u: init_weights[u] for u in part},
                  progress and i == 0) for i, part in enumerate(parts)]  # fmt: skip
        map_in_processes(_solve_part, shared, calls, workers, keep)
        return IRLResult.concat([r for r in results if r is not None]).select(ids)
    if shard_size is not None and shard_size < len(ids):
        parts = [
            solve_population(dict(zip(ids[i:i + shard_size], data[i:i + shard_size],
                                      strict=True)),  # fmt: skip
                             policy, env_factory, config, seed, None, bot, learner_unit,
                             None, progress, callback, init_weights)
            for i in range(0, len(ids), shard_size)
        ]
        return IRLResult.concat(parts)
    nu0 = initial_nu(ids, data[0].shape[1], config, seed, init_weights)
    return _solve_batch(ids, data, policy, env_factory, config, seed, bot, learner_unit,
                        progress, callback, nu0)


def _solve_part(policy: PolicyLike, env_factory: EnvFactory, config: IRLConfig, seed: int,
                bot: BotPolicy | None, learner_unit: int, shard_size: int | None,
                expert: dict[int, np.ndarray], init_weights: dict[int, np.ndarray] | None,
                progress: bool) -> IRLResult:
    """One process's shard of :func:`solve_population`."""
    return solve_population(expert, policy, env_factory, config, seed, None, bot,
                            learner_unit, shard_size, progress, None, init_weights)


class _RecentReturns:
    """Per user, a ring of the last N_w simulated return vectors (Table 2's weight batch)."""

    def __init__(self, n_users: int, n_w: int, k: int) -> None:
        self.ring = np.zeros((n_users, n_w, k))
        self.filled = self.head = 0

    def add(self, new: np.ndarray) -> None:
        """``new`` (U, E, K): E more episodes per user, oldest first."""
        n_w = self.ring.shape[1]
        for e in range(new.shape[1]):
            self.ring[:, self.head] = new[:, e]
            self.head, self.filled = (self.head + 1) % n_w, min(self.filled + 1, n_w)

    def mean(self) -> torch.Tensor:
        return torch.as_tensor(self.ring[:, :self.filled].mean(axis=1))


def initial_nu(ids: Sequence[int], k: int, config: IRLConfig, seed: int,
                init_weights: Mapping[int, np.ndarray] | None = None) -> np.ndarray:
    nu0 = np.zeros((len(ids), k))
    if init_weights is not None:
        missing = [u for u in ids if u not in init_weights]
        if missing:
            raise ValueError(f"init_weights: no starting w for users {missing[:10]}")
        for j, u in enumerate(ids):
            w = check_simplex(init_weights[u], k, f"init_weights[{u}]")
            nu0[j] = np.log(np.maximum(w, 1e-6))  # softmax(nu0) = w, kept off -inf
            nu0[j] -= nu0[j].mean()
    elif config.init == "random":
        for j, u in enumerate(ids):
            rng = np.random.default_rng(user_seed(seed, u, SeedTag.IRL_INIT))
            nu0[j] = rng.normal(0.0, config.init_scale, k)
    return nu0


def _expert_means(data: Sequence[np.ndarray], rngs: Sequence[np.random.Generator],
                  n_expert: int) -> torch.Tensor:
    """Per user, the mean of N_expert of their episodes drawn at random (Table 2)."""
    return torch.as_tensor(np.stack([
        x[rng.choice(len(x), n_expert, replace=len(x) < n_expert)].mean(0)
        for x, rng in zip(data, rngs, strict=True)
    ]))  # fmt: skip


Simulation = Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray, int]]
"""``simulate(iteration, w (U, K))`` -> (returns (U, N_sim, K), active steps (U, N_sim), env
steps of one slot): the N_sim episodes of every user at their current w."""


def _solve_batch(ids: list[int], data: list[np.ndarray], policy: PolicyLike,
                 env_factory: EnvFactory, config: IRLConfig, seed: int,
                 bot: BotPolicy | None, learner_unit: int, progress: bool,
                 callback: Callable[[int, np.ndarray], None] | None,
                 nu0: np.ndarray) -> IRLResult:
    """Every user of ``ids`` side by side in one batched env (see :func:`solve_population`)."""
    c, n_users, k = config, len(ids), data[0].shape[1]
    env = env_factory(n_users * c.n_sim)
    if env.num_slots != n_users * c.n_sim:
        raise ValueError(f"env_factory({n_users * c.n_sim}) built {env.num_slots} slots")
    if len(env.subreward_names) != k:
        raise ValueError(f"env has {len(env.subreward_names)} sub-rewards, experts have {k}")
    rows = default_learner_rows(env, learner_unit)

    def simulate(it: int, w_now: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        seqs = [user_seed(seed, u, SeedTag.IRL_SIMULATION, it, i)
                for u in ids for i in range(c.n_sim)]
        sim = simulate_returns(env, policy, np.repeat(w_now, c.n_sim, axis=0),
                               learner_rows=rows, episodes=1, bot=bot, seed=seqs,
                               deterministic=c.deterministic)  # fmt: skip
        return (sim.returns.reshape(n_users, c.n_sim, k),
                sim.lengths.reshape(n_users, c.n_sim), sim.env_steps)

    return descend(ids, data, config, seed, simulate, tuple(env.subreward_names), progress,
                   callback, nu0)


def descend(ids: list[int], data: list[np.ndarray], config: IRLConfig, seed: int,
            simulate: Simulation, subreward_names: tuple[str, ...], progress: bool,
            callback: Callable[[int, np.ndarray], None] | None, nu0: np.ndarray) -> IRLResult:
    """Algorithm 2's loop, lines 5-8, for every user at once: simulate N_sim episodes per
    user at the current w (no gradient through this), keep the last N_w, take U_IRL Adam
    steps on the surrogate loss against N_expert of the user's episodes."""
    start = time.perf_counter()
    c, n_users, k = config, len(ids), data[0].shape[1]
    nu = torch.tensor(nu0, dtype=torch.float64, requires_grad=True)
    expert_rngs = [np.random.default_rng(user_seed(seed, u, SeedTag.IRL_EXPERT_BATCH))
                   for u in ids]
    opt = torch.optim.Adam([nu], lr=c.lr)
    recent = _RecentReturns(n_users, c.n_w, k)
    w_hist = [torch.softmax(nu.detach(), -1).numpy().copy()]
    loss_hist = []
    env_steps = np.zeros(n_users, np.int64)
    learner_steps = np.zeros(n_users, np.int64)
    bar = tqdm(range(c.iterations), desc=f"IRL {n_users} users", disable=not progress,
               leave=False)  # fmt: skip
    for it in bar:
        returns, lengths, slot_steps = simulate(it, torch.softmax(nu.detach(), -1).numpy())
        env_steps += slot_steps * c.n_sim
        learner_steps += lengths.sum(1)
        recent.add(returns[:, -c.n_w:])
        sim_mean = recent.mean()
        for _ in range(c.updates_per_iteration):
            exp_mean = _expert_means(data, expert_rngs, c.n_expert)
            opt.zero_grad()
            raw = irl_loss(nu, sim_mean, exp_mean, clamp=False)
            loss = raw.clamp(min=0.0) if c.clamp else raw
            loss.sum().backward()  # sum: every user's gradient is its own
            opt.step()
        loss_hist.append(raw.detach().numpy().copy())
        w_hist.append(torch.softmax(nu.detach(), -1).numpy().copy())
        if callback is not None:
            callback(it, w_hist[-1])
    bar.close()
    w_history = np.stack(w_hist)
    return IRLResult(
        user_ids=np.asarray(ids, np.int64),
        weights=w_history[-min(c.average_last, len(w_history)):].mean(axis=0),
        nu=nu.detach().numpy().copy(), w_history=w_history, loss_history=np.stack(loss_hist),
        env_steps=env_steps, learner_steps=learner_steps,
        seconds=time.perf_counter() - start, subreward_names=subreward_names,
        config=asdict(c),
    )  # fmt: skip
