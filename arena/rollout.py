"""The toolkit's one step loop: who acts on which row, then step, over any batched env.

PPO collection, IRL simulation, evaluation against bots and replay playing all do the same
thing each step: the learner rows act with the policy being trained or inferred, every
other row acts with its own policy (a bot, a frozen copy of the learner), the env steps, and
the next observation and action mask carry over. :class:`Rollout` is that loop, written once
against :class:`arena.protocol.BatchedEnv`.

Rows are split into *groups*, each ``(rows, policy)`` with a :class:`arena.protocol.Policy`
called once per step on its rows (observations, the env's current weights of those rows,
their mask), and optionally *caller rows* whose actions the caller computes itself and
hands to :meth:`Rollout.step` (PPO does, since it needs log-probabilities and values too).
A policy is handed ``mask=None`` on a step where every choice of every row is allowed (the
navigation task always; a policy that respects masks acts the same either way).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from arena.protocol import BatchedEnv, Policy, StepBatch, action_box, action_width

PolicyGroups = Sequence[tuple[np.ndarray, Policy]]
"""``[(rows, policy), ...]``: each policy acts on its rows."""


@dataclass(frozen=True)
class RolloutStep:
    """One step of a :class:`Rollout`: what the rows saw, what they did, what came back."""

    obs: np.ndarray  # (N, D) float32, the observations the actions were chosen on
    mask: np.ndarray  # (N, M) bool, the action mask the actions were chosen under
    actions: np.ndarray  # (N, A) int64 (float64 for an ActionBox), every row's action
    batch: StepBatch  # what ``env.step(actions)`` returned
    t: int  # steps this rollout has taken before this one


def _rows(rows: np.ndarray | Sequence[int], n: int, what: str) -> np.ndarray:
    r = np.asarray(rows)
    if r.dtype == np.bool_ and r.shape == (n,):
        r = np.flatnonzero(r)
    if r.size and not np.issubdtype(r.dtype, np.integer):
        raise ValueError(f"{what}: expected row indices, got dtype {r.dtype}")
    r = r.astype(np.int64).reshape(-1)
    if r.size and (r.min() < 0 or r.max() >= n):
        raise ValueError(f"{what}: expected indices in [0, {n}), got {r.tolist()}")
    if np.unique(r).size != r.size:
        raise ValueError(f"{what}: rows repeat: {r.tolist()}")
    return r


class Rollout:
    """Steps ``env`` with every row's action coming from its group's policy or the caller.

    Args:
        env: any :class:`BatchedEnv`.
        groups: ``[(rows, policy), ...]``; rows of different groups must not overlap.
        caller_rows: rows whose actions the caller passes to :meth:`step`.

    Every row must be covered exactly once by the groups and ``caller_rows``.
    """

    def __init__(self, env: BatchedEnv, groups: PolicyGroups = (),
                 caller_rows: np.ndarray | Sequence[int] = ()) -> None:
        n = env.num_agents
        self.env = env
        self.caller_rows = _rows(caller_rows, n, "caller_rows")
        self.groups = [(_rows(r, n, "group rows"), p) for r, p in groups if np.size(r)]
        covered = np.concatenate([self.caller_rows, *[r for r, _ in self.groups]])
        if covered.size != n or np.unique(covered).size != n:
            missing = np.setdiff1d(np.arange(n), covered)
            raise ValueError(
                f"every row needs exactly one source of actions: rows {missing.tolist()} have "
                f"none" if missing.size else "a row is in more than one group"
            )
        self.obs: np.ndarray | None = None
        self.mask: np.ndarray | None = None
        self._all_allowed = False
        self.t = 0
        continuous = action_box(env) is not None
        self._actions = np.zeros((n, action_width(env)), np.float64 if continuous else np.int64)

    def reset(self, seed: int | list[np.random.SeedSequence] | None = None) -> np.ndarray:
        """Reset the env (per-slot SeedSequences or an int); returns the observations."""
        self.attach(self.env.reset(seed=seed), self.env.action_mask())
        return self.obs

    def attach(self, obs: np.ndarray, mask: np.ndarray) -> None:
        """Continue from an env someone else reset or stepped (obs and mask it returned)."""
        self.obs = np.asarray(obs, np.float32)
        self._set_mask(mask)

    def restart_slots(self, slots: np.ndarray, seeds: Sequence[np.random.SeedSequence]
                      ) -> None:
        """A new episode in ``slots`` only (the env's ``reset_slots``), the other slots
        playing on; their rows' observations and masks are replaced."""
        if self.obs is None or self.mask is None:
            raise RuntimeError("Rollout.restart_slots before reset() or attach()")
        obs, mask = self.env.reset_slots(slots, seeds)  # type: ignore[attr-defined]
        per = self.env.agents_per_slot
        rows = (np.asarray(slots, np.int64)[:, None] * per + np.arange(per)).reshape(-1)
        self.obs[rows] = obs
        self.mask[rows] = mask
        self._all_allowed = bool(self.mask.all())

    def _set_mask(self, mask: np.ndarray) -> None:
        self.mask = np.asarray(mask, bool)
        self._all_allowed = bool(self.mask.all())

    def masked(self, rows: np.ndarray) -> np.ndarray | None:
        """The mask of ``rows`` to hand a policy: None when every choice is allowed."""
        assert self.mask is not None
        return None if self._all_allowed else self.mask[rows]

    def step(self, caller_actions: np.ndarray | None = None) -> RolloutStep:
        """Every group's policy acts, the caller's actions fill ``caller_rows``, one env step."""
        if self.obs is None or self.mask is None:
            raise RuntimeError("Rollout.step before reset() or attach()")
        obs, mask, env = self.obs, self.mask, self.env
        actions = self._actions.copy()
        if self.caller_rows.size:
            if caller_actions is None:
                raise ValueError(f"step: actions for the {self.caller_rows.size} caller rows "
                                 "are missing")
            actions[self.caller_rows] = caller_actions
        for rows, policy in self.groups:
            actions[rows] = policy(obs[rows], env.weights[rows], self.masked(rows))
        batch = env.step(actions)
        self.obs = np.asarray(batch.obs, np.float32)
        self._set_mask(batch.action_mask)
        self.t += 1
        return RolloutStep(obs, mask, actions, batch, self.t - 1)

    def play(self, steps: int | None = None) -> Iterator[RolloutStep]:
        """Step ``steps`` times (forever if None: stop iterating when you have enough)."""
        if self.caller_rows.size:
            raise ValueError("play: caller rows need their actions passed to step()")
        done = 0
        while steps is None or done < steps:
            yield self.step()
            done += 1
