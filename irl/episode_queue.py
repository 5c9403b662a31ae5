"""One-episode jobs over a batched env's slots, each refilled the step its learner's episode ends.

A response model is thousands of jobs of one episode each (a weight vector and a seed), and
only the learner's sub-reward returns count. A rollout of fixed batches
(:func:`irl.rollouts.simulate_returns`) plays every arena to its time limit, though in the
battle arena the learner dies after about a third of it on average: most of those steps
change no return. :func:`simulate_jobs` instead starts the next job in a slot the step its
learner's episode ends (:meth:`arena.VectorArena.reset_slots`), so the env only steps while
learners play, and only the last jobs wait for each other.

A job's episode is the same bit for bit as in a batch of its own: its slot is seeded with
the job's SeedSequence as ``env.reset`` seeds it, the learner's and the bots' action noise
is keyed from it (:func:`irl.rollouts.row_keys`) and counted from the job's first step, and
the return is summed over the same steps (a dead unit's sub-rewards are zero). So the
numbers are those of the fixed batches, whatever the order and packing of the jobs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from arena.protocol import BatchedEnv
from arena.rollout import Rollout
from irl.rollouts import EpisodeReturns, SlotSeededActor, row_keys
from irl.seeds import SeedTag
from irl.trajectories import BotPolicy, PolicyLike

__all__ = ["can_queue", "simulate_jobs"]


def can_queue(env: BatchedEnv, bot: BotPolicy | None) -> bool:
    """Whether :func:`simulate_jobs` can play on ``env`` with ``bot``: the env restarts
    single slots, and the bot is stateless or keyed per row with restartable rows."""
    if not hasattr(env, "reset_slots"):
        return False
    if bot is not None and hasattr(bot, "for_rows"):
        return hasattr(bot.for_rows(np.zeros(1, np.uint64)), "restart")
    return True


def simulate_jobs(env: BatchedEnv, policy: PolicyLike, weights: np.ndarray,
                  seeds: Sequence[np.random.SeedSequence], *, learner_unit: int = 0,
                  learner_units: Sequence[int] | None = None, focal: np.ndarray | None = None,
                  bot: BotPolicy | None = None, deterministic: bool = False,
                  tick: Callable[[int], None] | None = None) -> EpisodeReturns:
    """Play job j (seeded by ``seeds[j]``) as one episode of a slot: the policy plays unit
    ``learner_unit`` at ``weights[j]`` (J, K), or every unit of ``learner_units`` at
    ``weights[j]`` (J, P, K); ``bot`` plays the other rows. The job is the episode of its
    ``focal[j]``-th learner unit (default the first): it ends when that unit's episode ends,
    and its returns (J, 1, K) and active steps (J, 1) are that unit's. ``env`` needs
    :func:`can_queue`; a slot beyond the number of jobs plays nothing of use. ``tick(n)``
    hears of every n jobs done (a progress bar)."""
    weights = np.asarray(weights, np.float64)
    n_jobs, per, k = len(seeds), env.agents_per_slot, len(env.subreward_names)
    units = np.asarray([learner_unit] if learner_units is None else learner_units, np.int64)
    n_units = len(units)
    if weights.ndim == 2 and n_units == 1:
        weights = weights[:, None]
    if weights.shape != (n_jobs, n_units, k):
        raise ValueError(f"weights: expected ({n_jobs}, {k}) or ({n_jobs}, {n_units}, {k}), "
                         f"got {weights.shape}")  # fmt: skip
    if n_units == 0 or len(np.unique(units)) != n_units or units.min() < 0 \
            or units.max() >= per:  # fmt: skip
        raise ValueError(f"learner_units: expected distinct units in [0, {per}), got {units}")
    focal = np.zeros(n_jobs, np.int64) if focal is None else np.asarray(focal, np.int64)
    if focal.shape != (n_jobs,) or focal.min(initial=0) < 0 or focal.max(initial=0) >= n_units:
        raise ValueError(f"focal: expected {n_jobs} indices into the {n_units} learner units")
    if not can_queue(env, bot):
        raise ValueError("simulate_jobs: the env cannot restart single slots (reset_slots), "
                         "or the bot's rows cannot restart")  # fmt: skip
    slots = env.num_slots
    rows = np.arange(slots)[:, None] * per + units[None, :]  # (S, P): the learner rows
    flat = rows.reshape(-1)  # the actor's rows, slot by slot
    others = np.setdiff1d(np.arange(env.num_agents), flat)
    if others.size and bot is None:
        raise ValueError(f"{others.size} rows are not learner rows: give a bot policy")
    # Slots past the last job replay the last job's seed: their episodes are never kept.
    job_of = np.minimum(np.arange(slots), n_jobs - 1)
    slot_seeds = [seeds[j] for j in job_of]
    actor = SlotSeededActor(policy, row_keys(slot_seeds, flat, per), deterministic)
    keyed_bot = others.size and hasattr(bot, "for_rows")
    if keyed_bot:
        bot = bot.for_rows(row_keys(slot_seeds, others, per, SeedTag.BOT_ACTION_NOISE))
    rollout = Rollout(env, [(flat, actor), (others, bot)])
    rollout.reset(slot_seeds)
    env.set_weights(weights[job_of].reshape(-1, k), flat)
    counted = rows[np.arange(slots), focal[job_of]]  # (S,) the row each slot's job is about
    job_of[n_jobs:] = -1
    returns, lengths = np.zeros((n_jobs, k)), np.zeros(n_jobs, np.int64)
    ret, length = np.zeros((slots, k)), np.zeros(slots, np.int64)
    next_job, left = min(slots, n_jobs), n_jobs
    while left:
        b = rollout.step().batch
        ret += np.asarray(b.subrewards, np.float64)[counted]
        length += np.asarray(b.active, bool)[counted]
        ended = np.flatnonzero((np.asarray(b.terminated) | np.asarray(b.truncated))[counted]
                               & (job_of >= 0))  # fmt: skip
        if not ended.size:
            continue
        returns[job_of[ended]], lengths[job_of[ended]] = ret[ended], length[ended]
        left -= ended.size
        job_of[ended] = -1
        if tick is not None:
            tick(int(ended.size))
        refill = ended[:max(0, n_jobs - next_job)]
        if refill.size:
            jobs = np.arange(next_job, next_job + refill.size)
            next_job += refill.size
            job_of[refill] = jobs
            new = [seeds[j] for j in jobs]
            for s, q in zip(refill.tolist(), new, strict=True):
                slot_seeds[s] = q
            rollout.restart_slots(refill, new)
            env.set_weights(weights[jobs].reshape(-1, k), rows[refill].reshape(-1))
            mine = (refill[:, None] * n_units + np.arange(n_units)).reshape(-1)
            actor.restart(mine, row_keys(slot_seeds, flat[mine], per))
            counted[refill] = rows[refill, focal[jobs]]
            if keyed_bot:
                theirs = np.flatnonzero(np.isin(others // per, refill))
                bot.restart(theirs, row_keys(slot_seeds, others[theirs], per,
                                             SeedTag.BOT_ACTION_NOISE))  # fmt: skip
            ret[refill], length[refill] = 0.0, 0
    return EpisodeReturns(returns[:, None], lengths[:, None], rollout.t)
