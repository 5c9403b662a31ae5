"""Rollouts of a contextual policy in a batched env: the simulated episodes of players, of
response models and of IRL, each row's action noise hashed from its own key.

:func:`simulate` records whole episodes as :class:`irl.trajectories.Trajectories` (with their
lineup: who played every unit), :func:`simulate_returns` keeps only each episode's sub-reward
returns (the lean mode IRL uses). Both play through the one rollout loop of
:mod:`arena.rollout`. The policy network is evaluated in float64 so that batch-size-dependent
float32 rounding of the matmul cannot flip a sampled action.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from arena.navigation import hashed_uniforms
from arena.protocol import BatchedEnv, action_box, action_width, check_simplex
from arena.rollout import Rollout
from irl.lineup import simulated_lineup
from irl.seeds import SeedTag
from irl.trajectories import (
    BotPolicy,
    PolicyLike,
    Trajectories,
    default_learner_rows,
    env_config_dict,
    observation_names,
    slot_seeds,
)
from selfplay.checkpoint import ACTOR_CRITICS, ActorCritic, ContextualPolicy
from selfplay.gaussian_policy import GaussianActorCritic

# ---- the policy's side of a rollout ---------------------------------------------------------


# The swap decision of an epsilon-random row draws from the row's key at counters above every
# Gumbel counter (step * choices + j stays far below 2**63).
_SWAP_COUNTER = np.uint64(1 << 63)


class SlotSeededActor:
    """A :class:`arena.protocol.Policy` for the learner rows of a rollout: Gumbel-max over the
    policy's float64 log-probabilities with noise hashed from (row key, step, choice), so a
    row's actions depend on its own key alone; or the callable itself if it is no
    :class:`ContextualActorCritic`. Each call is the next step.

    An :class:`irl.response.rationality.RandomActing` policy is keyed the same way: a row
    acts at random on a step when a uniform hashed from (row key, 2**63 + step) falls below
    epsilon, and then takes the allowed choice of every component with the largest Gumbel
    noise (uniform among the allowed), so rate-of-random-action models and players do not
    depend on how their episodes are batched either.

    A :class:`GaussianActorCritic` (continuous actions) plays its float64 mean plus its
    standard deviation times a normal drawn by Box-Muller from two uniforms hashed from (row
    key, step, dimension); "deterministic" plays the mean, and a random action is uniform in
    the box (the first of those uniforms, scaled), so continuous rollouts shard the same way.

    Every row counts its own steps, so :meth:`restart` can start a new episode on some rows
    (with new keys) while the others play on."""

    def __init__(self, policy: PolicyLike, keys: np.ndarray, deterministic: bool) -> None:
        # A RandomActing (irl.response.rationality, which builds on this module) carries
        # its policy as ``base`` and its rate as ``epsilon``.
        epsilon = getattr(policy, "epsilon", None) if hasattr(policy, "base") else None
        module = policy.base if epsilon is not None else policy
        module = module.module if isinstance(module, ContextualPolicy) else module
        self.module: ActorCritic | None = None
        self.callable = policy
        if isinstance(module, ACTOR_CRITICS):
            self.module = copy.deepcopy(module).double().eval()
        self.epsilon = 0.0 if epsilon is None or self.module is None else float(epsilon)
        self.keys = np.array(keys, np.uint64)
        self.steps = np.zeros(len(self.keys), np.uint64)
        self.deterministic = deterministic

    def restart(self, rows: np.ndarray, keys: np.ndarray) -> None:
        """Rows ``rows`` (of this actor's) start an episode: new keys, step 0."""
        self.keys[rows] = keys
        self.steps[rows] = 0

    def __call__(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None
                 ) -> np.ndarray:
        steps, keys = self.steps, self.keys
        self.steps = steps + np.uint64(1)
        if self.module is None:
            out = self.callable(obs, w, mask)
            return np.asarray(out, np.float64 if action_box(self.callable) else np.int64)
        if isinstance(self.module, GaussianActorCritic):
            return self._continuous(obs, w, steps, keys)
        sizes = self.module.action_nvec
        if mask is not None:
            # A row allowed one choice in every component (a dead unit) has its action
            # already; the forward and the noise of the other rows are the same without it.
            mask = np.asarray(mask, bool)
            parts = np.split(mask, np.cumsum(sizes)[:-1], axis=1)
            forced = np.logical_and.reduce([p.sum(axis=1) == 1 for p in parts])
            if forced.any():
                out = np.stack([p.argmax(axis=1) for p in parts], axis=1).astype(np.int64)
                free = np.flatnonzero(~forced)
                if free.size:
                    w = np.asarray(w)
                    out[free] = self._discrete(obs[free], w[free] if w.ndim == 2 else w,
                                               mask[free], steps[free], keys[free])
                return out
        return self._discrete(obs, w, mask, steps, keys)

    def _discrete(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None,
                  steps: np.ndarray, keys: np.ndarray) -> np.ndarray:
        assert self.module is not None
        with torch.no_grad():
            logps = self.module.log_probs(
                torch.as_tensor(obs, dtype=torch.float64), torch.as_tensor(w),
                None if mask is None else torch.as_tensor(mask),
            )
        logp = torch.cat(logps, dim=-1).numpy()
        c = logp.shape[1]
        noise = None
        if not self.deterministic or self.epsilon > 0:
            counter = steps[:, None] * np.uint64(c) + np.arange(c, dtype=np.uint64)
            noise = -np.log(-np.log(hashed_uniforms(keys, counter)))
        score = logp if self.deterministic else logp + noise
        if self.epsilon > 0:
            swap = hashed_uniforms(keys, (_SWAP_COUNTER + steps)[:, None])[:, 0] < self.epsilon
            if swap.any():
                allowed = True if mask is None else np.asarray(mask, bool)[swap]
                score[swap] = np.where(allowed, noise[swap], -np.inf)
        parts = np.split(score, np.cumsum(self.module.action_nvec)[:-1], axis=1)
        return np.stack([p.argmax(axis=1) for p in parts], axis=1).astype(np.int64)

    def _continuous(self, obs: np.ndarray, w: np.ndarray, steps: np.ndarray, keys: np.ndarray
                    ) -> np.ndarray:
        assert isinstance(self.module, GaussianActorCritic)
        with torch.no_grad():
            loc_t, scale_t = self.module.distribution(torch.as_tensor(obs, dtype=torch.float64),
                                                      torch.as_tensor(w))  # fmt: skip
        out, scale = loc_t.numpy().copy(), scale_t.numpy()
        if self.deterministic and self.epsilon == 0:
            return out
        a = out.shape[1]
        counter = steps[:, None] * np.uint64(2 * a) + np.arange(2 * a, dtype=np.uint64)
        u = hashed_uniforms(keys, counter)
        if not self.deterministic:
            out += scale * np.sqrt(-2.0 * np.log(u[:, :a])) * np.cos(2.0 * np.pi * u[:, a:])
        if self.epsilon > 0:
            swap = hashed_uniforms(keys, (_SWAP_COUNTER + steps)[:, None])[:, 0] < self.epsilon
            box = self.module.action_box
            out[swap] = box.low + u[swap, :a] * (box.high - box.low)
        return out


def policy_info(policy: PolicyLike) -> dict[str, Any]:
    """What a results file should say about the policy that produced it."""
    if isinstance(policy, ContextualPolicy):
        keep = ("preset", "architecture", "subreward_names", "source", "total_steps")
        return {"type": "ContextualPolicy", **{k: policy.metadata[k] for k in keep
                                               if k in policy.metadata}}  # fmt: skip
    if isinstance(policy, ACTOR_CRITICS):
        return {"type": type(policy).__name__, "architecture": policy.architecture()}
    return {"type": type(policy).__name__}


# ---- the rollout ----------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeReturns:
    """Lean rollout result: per learner row, ``episodes`` sub-reward returns."""

    returns: np.ndarray  # (L, n, K) float64
    lengths: np.ndarray  # (L, n) int64, active steps of each episode
    env_steps: int  # env.step calls made (each advances every slot once)


def _learner_rows(env: BatchedEnv, learner_rows: np.ndarray | None) -> np.ndarray:
    rows = default_learner_rows(env) if learner_rows is None else np.asarray(learner_rows)
    rows = rows.astype(np.int64)
    n_rows = env.num_agents
    if rows.size == 0 or len(np.unique(rows)) != rows.size or rows.min() < 0 \
            or rows.max() >= n_rows:  # fmt: skip
        raise ValueError(f"learner_rows: expected distinct indices in [0, {n_rows}), got {rows}")
    return rows


def row_keys(seqs: Sequence[np.random.SeedSequence], rows: np.ndarray, per_slot: int,
             tag: SeedTag = SeedTag.LEARNER_ACTION_NOISE) -> np.ndarray:
    """The action-noise key of each row: a stream of its own, spawned from its slot's seed
    with the key ``(*slot key, tag, unit in the slot)``, so it shares no bits with the
    slot's episode (which the env draws from the slot's seed itself)."""
    def key(row: int) -> int:
        seq = seqs[row // per_slot]
        child = np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, int(tag),
                                                               row % per_slot))
        return int(child.generate_state(1, np.uint64)[0])

    return np.array([key(int(r)) for r in rows], dtype=np.uint64)


class _EpisodeRecorder:
    """Per learner row: sums of phi and active steps of the running episode, kept for the
    first ``episodes`` episodes; with ``record``, their observations, actions and phi too."""

    def __init__(self, n_l: int, episodes: int, k: int, record: tuple[int, int, int] | None,
                 action_dtype: type = np.int64):
        self.episodes = episodes
        self.returns = np.zeros((n_l, episodes, k))
        self.lengths = np.zeros((n_l, episodes), np.int64)
        self.done = np.zeros(n_l, np.int64)
        self.ret, self.length = np.zeros((n_l, k)), np.zeros(n_l, np.int64)
        self.cur: dict[str, np.ndarray] | None = None
        self.rec: dict[str, np.ndarray] | None = None
        if record is not None:
            t_max, d, n_act = record
            self.cur = {"obs": np.zeros((n_l, t_max, d), np.float32),
                        "actions": np.zeros((n_l, t_max, n_act), action_dtype),
                        "subrewards": np.zeros((n_l, t_max, k), np.float32)}  # fmt: skip
            self.rec = {name: np.zeros((n_l, episodes, *a.shape[1:]), a.dtype)
                        for name, a in self.cur.items()}  # fmt: skip
            self.last_next = np.zeros((n_l, d), np.float32)  # s' of the last active step
            self.rec["final_obs"] = np.zeros((n_l, episodes, d), np.float32)

    def add(self, obs: np.ndarray, actions: np.ndarray, phi: np.ndarray, active: np.ndarray,
            ended: np.ndarray, next_obs: np.ndarray | None = None) -> None:
        if self.cur is not None:
            assert next_obs is not None
            i = np.flatnonzero(active & (self.done < self.episodes))
            self.last_next[i] = next_obs[i]
            t_max = self.cur["obs"].shape[1]
            if i.size and self.length[i].max() >= t_max:
                raise ValueError(f"simulate: an episode is longer than the horizon {t_max}")
            self.cur["obs"][i, self.length[i]] = obs[i]
            self.cur["actions"][i, self.length[i]] = actions[i]
            self.cur["subrewards"][i, self.length[i]] = phi[i]
        self.ret += phi
        self.length += active
        for i in np.flatnonzero(ended):
            e = self.done[i]
            if e < self.episodes:
                self.returns[i, e], self.lengths[i, e] = self.ret[i], self.length[i]
                if self.cur is not None and self.rec is not None:
                    for name, arr in self.cur.items():
                        self.rec[name][i, e] = arr[i]
                        arr[i] = 0
                    self.rec["final_obs"][i, e] = self.last_next[i]
                self.done[i] += 1
            self.ret[i], self.length[i] = 0.0, 0


def _rollout(env: BatchedEnv, policy: PolicyLike, weights: np.ndarray,
             learner_rows: np.ndarray | None, episodes: int, bot: BotPolicy | None,
             seed: int | Sequence[np.random.SeedSequence], deterministic: bool,
             record: bool, horizon: int | None) -> tuple[EpisodeReturns, dict | None]:
    rows = _learner_rows(env, learner_rows)
    n_rows, k = env.num_agents, len(env.subreward_names)
    w = check_simplex(np.array(np.broadcast_to(np.asarray(weights, np.float64), (rows.size, k))), k)
    if episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    others = np.setdiff1d(np.arange(n_rows), rows)
    if others.size and bot is None:
        raise ValueError(f"{others.size} rows are not learner rows: give a bot policy")
    seqs = slot_seeds(seed, env.num_slots)
    actor = SlotSeededActor(policy, row_keys(seqs, rows, env.agents_per_slot), deterministic)
    if others.size and hasattr(bot, "for_rows"):  # a bot with noise: key it per slot too
        bot = bot.for_rows(row_keys(seqs, others, env.agents_per_slot,
                                    SeedTag.BOT_ACTION_NOISE))
    rollout = Rollout(env, [(rows, actor), (others, bot)])
    rollout.reset(seqs)
    env.set_weights(w, rows)
    cfg_steps = getattr(getattr(env, "config", None), "max_steps", None)
    t_max = int(horizon or cfg_steps or 1000)
    shape = (t_max, env.observation_size, action_width(env)) if record else None
    out = _EpisodeRecorder(rows.size, episodes, k, shape,
                           np.int64 if action_box(env) is None else np.float32)
    for step in rollout.play():
        if step.t > 100 * t_max * episodes:
            raise RuntimeError("simulate: episodes never ended (check the env's auto-reset)")
        b = step.batch
        next_obs = None
        if record:  # s' of this step: before any auto-reset
            next_obs = (b.obs if b.final_obs is None else b.final_obs)[rows]
        out.add(step.obs[rows], step.actions[rows], np.asarray(b.subrewards, np.float64)[rows],
                np.asarray(b.active, bool)[rows], np.asarray(b.episode_start, bool)[rows],
                next_obs)
        if out.done.min() >= episodes:
            break
    return EpisodeReturns(out.returns, out.lengths, rollout.t), out.rec


def simulate_returns(env: BatchedEnv, policy: PolicyLike, weights: np.ndarray, *,
                     learner_rows: np.ndarray | None = None, episodes: int = 1,
                     bot: BotPolicy | None = None,
                     seed: int | Sequence[np.random.SeedSequence] = 0,
                     deterministic: bool = False) -> EpisodeReturns:
    """Play ``episodes`` episodes on every learner row (row i under ``weights[i]``) and keep
    only the per-episode sub-reward returns; the lean mode IRL uses. See :func:`simulate`."""
    res, _ = _rollout(env, policy, weights, learner_rows, episodes, bot, seed, deterministic,
                      record=False, horizon=None)  # fmt: skip
    return res


def simulate(env: BatchedEnv, policy: PolicyLike, weights: np.ndarray, *,
             learner_rows: np.ndarray | None = None, episodes: int = 1,
             bot: BotPolicy | None = None, seed: int | Sequence[np.random.SeedSequence] = 0,
             users: np.ndarray | None = None, deterministic: bool = False,
             horizon: int | None = None, metadata: dict | None = None,
             first_match: int = 0) -> Trajectories:
    """Play a batched env: the contextual ``policy`` on ``learner_rows`` (row i under
    ``weights[i]``, (L, K) or (K,)), ``bot`` on every other row; return the learner rows'
    first ``episodes`` episodes each, ordered row by row (E = L * episodes).

    Args:
        learner_rows: default agent 0 of every slot (home_0 of every arena, every task).
        bot: ``(obs, w, mask) -> actions`` for the non-learner rows, e.g. ``HeuristicBot()``.
        seed: an int (slots get ``SeedSequence(seed).spawn``) or one SeedSequence per slot.
        users: user index of each learner row (default 0..L-1).
        deterministic: take every component's most likely choice instead of sampling.
        horizon: padding length T (default ``env.config.max_steps``).
        first_match: the match id of slot 0's first episode (:func:`irl.lineup.simulated_lineup`:
            give each rollout of one recording its own range).

    The env is reset at the start. A unit's episode ends at its death (its ``lengths``
    entry counts active steps) even though the row waits for its arena to finish.
    """
    res, rec = _rollout(env, policy, weights, learner_rows, episodes, bot, seed, deterministic,
                        record=True, horizon=horizon)  # fmt: skip
    assert rec is not None
    n_l, n = res.lengths.shape
    k = len(env.subreward_names)
    w = np.broadcast_to(np.asarray(weights, np.float64), (n_l, k))
    u = np.arange(n_l) if users is None else np.asarray(users, np.int64)
    if u.shape != (n_l,):
        raise ValueError(f"users: expected one index per learner row ({n_l}), got {u.shape}")
    meta = {"env_config": env_config_dict(env), "policy": policy_info(policy),
            "bot": None if bot is None else type(bot).__name__,
            "seed": seed if isinstance(seed, int) else "per-slot SeedSequences",
            "deterministic": deterministic,
            "action_nvec": np.asarray(env.action_nvec).tolist()}  # fmt: skip
    if action_box(env) is not None:
        meta["action_box"] = action_box(env).to_dict()
    rows = _learner_rows(env, learner_rows)
    lineup, who = simulated_lineup(env, rows, u, bot, n, first_match)
    meta.update(who)
    meta.update(metadata or {})
    flat = {name: a.reshape(n_l * n, *a.shape[2:]) for name, a in rec.items()}
    return Trajectories(**lineup,
        obs=flat["obs"], actions=flat["actions"], subrewards=flat["subrewards"],
        lengths=res.lengths.reshape(-1), weights=np.repeat(w, n, axis=0),
        users=np.repeat(u, n), subreward_names=tuple(env.subreward_names),
        observation_names=observation_names(env), metadata=meta, final_obs=flat["final_obs"],
    )
