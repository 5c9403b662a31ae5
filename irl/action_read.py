"""Reading w from a player's own actions, for the players who act like the policy.

The response models read a player's w off their returns, and those returns depend on
everyone in the player's matches: a model of the co-players that is wrong biases the
estimate, and one that is uncertain widens it (``docs/matches.md``). For a player who *is*
the policy at some w and rationality level, the probability of each of their actions given
what they saw is known exactly, whoever the co-players were:

    log L(w) = sum_t log q(a_t | s_t, w),   q = pi(. | s_t, w) at the player's level,

and the likelihood of thousands of steps pins w far closer than a few dozen returns can (on
the paper's population: MAE 0.005 against 0.024; ``irl.experiments.ensemble``). It is only
the right likelihood for such a player, so it is used only where the actions say so: the
player passes the action test (:mod:`irl.policy_fit`, one-sided: not unlike the policy), and
at the estimate their actions are neither less nor more likely than the policy's own would
be (two-sided: a greedy player's are far more likely, and stays with the returns' reading).

The estimate maximises log L by trust-region Newton steps on a quadratic fitted through a
small stencil of w around the current point, the stencil shrinking with the region, every
player at once (each stencil point is one pass of the policy over the steps;
:mod:`irl.stencil_newton`); the interval is the Gaussian one of the curvature at the maximum,
refitted on a stencil of its own sd (Bernstein-von Mises: the likelihood of thousands of
steps is near-Gaussian in w), clipped to [0, 1]. The likelihood is
:mod:`irl.action_likelihood`'s: a categorical policy's never-masked components, as in
the test, or a Gaussian policy's actions, censored at the box's edges where the recording
was clipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from statistics import NormalDist
from typing import Any

import numpy as np

from irl.action_likelihood import action_steps
from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.ensemble import UNLIKE_SCALE
from irl.policy_fit import (
    ALPHA,
    categorical_module,
    level_rate,
    testable,
    unlike_note,
    widen_unlike,
    with_action_test,
)
from irl.response import ResponseModel
from irl.response.design import simplex_lattice
from irl.stencil_newton import (
    maximise_from_others,
    maximise_from_starts,
    project,
    refit_local,
    weight_sd,
)
from irl.trajectories import Trajectories
from selfplay.checkpoint import ContextualPolicy
from selfplay.gaussian_policy import GaussianActorCritic

__all__ = ["RESTARTS", "RESTART_DIVISIONS", "STENCIL_STEP", "ActionRead", "read_actions",
           "read_ensemble", "readable", "with_action_read"]

RESTART_DIVISIONS = 5
"""A player is started again from the likeliest peaks of the simplex lattice of step 1/5 (6
points for K = 2, 56 for K = 4) when they do not fit from the given start, or when the
lattice's best point is likelier than the start: the returns' estimate can lie far from the
likelihood's maximum where the returns say little, and a maximum found from there can be a
local one that passes the test (lunar lander: 6 of 29 such players on validation seed 100,
the truth 5-70 nats likelier). The likeliest of the maxima is kept."""

RESTARTS = 3
"""How many of the lattice's peaks (points at least as likely as their lattice neighbours,
the likeliest first) a player is started again from. Chosen on lunar lander's validation
seeds: 3 against 1 read 90% of seed 100's players instead of 82.5% (rho 0.860 -> 0.904, MAE
0.046 -> 0.035, coverage 0.90 -> 0.91) and changed nothing on seed 101 (80%); 5 changed
nothing on seed 100. A player who still does not fit is started again from as many of the
other players' maxima (:func:`irl.stencil_newton.maximise_from_others`): on the same seeds 90%
-> 95% and 80% -> 82.5% read (rho 0.904 -> 0.919 and 0.891 -> 0.907, MAE 0.035 -> 0.031 and
0.049 -> 0.044, coverage 0.91 -> 0.90 and 0.82 -> 0.83), where a lattice of step 1/8 instead
of 1/5 read 92.5% of seed 100's, at 17% more time."""

STENCIL_STEP = 0.02
"""Distance in w between the stencil's points: a few posterior sd at 64 episodes a player,
far above the float32 noise of the summed log-probabilities."""


@dataclass(frozen=True)
class ActionRead:
    """Every player's w read from their actions (one row per player)."""

    players: np.ndarray
    """(P,) user ids."""
    mean: np.ndarray
    """(P, K) the maximum-likelihood w."""
    sd: np.ndarray
    """(P, K) its standard deviation (the fitted curvature's)."""
    lower: np.ndarray
    """(P, K) lower end of each weight's ``level`` interval."""
    upper: np.ndarray
    """(P, K) upper end."""
    rate: np.ndarray
    """(P,) the rate of random actions the player was read at (0: the policy itself)."""
    z: np.ndarray
    """(P,) the action test's statistic at the estimate and rate (N(0, 1) for the policy)."""
    converged: np.ndarray
    """(P,) bool: the last Newton step moved w by less than ``tol`` and the likelihood is
    curved downwards there."""
    level: float = 0.9
    alpha: float = ALPHA

    @property
    def fits(self) -> np.ndarray:
        """(P,) bool: the actions are as likely as the policy's own at the estimate (a
        two-sided test at ``alpha``) and the estimate converged."""
        bound = NormalDist().inv_cdf(1.0 - self.alpha / 2.0)
        return self.converged & (np.abs(self.z) < bound)


def read_actions(policy: Any, demos: Trajectories, users: Sequence[int], start: np.ndarray,
                 rates: Sequence[float] = (0.0,), level: float = 0.9, alpha: float = ALPHA,
                 step: float = STENCIL_STEP, iterations: int = 60, tol: float = 1e-3,
                 chunk: int = 32768, max_rows: int = 2_000_000) -> ActionRead:
    """Read every one of ``users`` (their episodes in ``demos``) from their actions: the
    maximum-likelihood w under the policy, from ``start`` (P, K), e.g. the returns'
    posterior means, at the likeliest there of ``rates`` (random-action rates of the
    levels looked at; 0 is the policy itself), with ``level`` intervals and the two-sided
    action test at the estimate (:attr:`ActionRead.fits`); a player who does not fit, or
    whose start is less likely than a coarse lattice's best point, is started again from
    the lattice's likeliest peaks (:data:`RESTART_DIVISIONS`, :data:`RESTARTS`), and one
    who still does not fit from the likeliest of the other players' maxima
    (:func:`irl.stencil_newton.maximise_from_others`, within a group); each keeps the
    likeliest maximum. Each start takes
    at most ``iterations`` trust-region steps (:func:`irl.stencil_newton.maximise`): its
    stencil shrinks with the region, and a narrow peak takes more of them to reach (lunar
    lander, validation seed 101: 30 read 62% of the players, 60 read 80%). Players are read
    in groups of at most ``max_rows`` steps, which bounds the memory."""
    module = _network(policy)
    users = np.asarray(users, np.int64)
    k = module.num_subrewards
    w = np.asarray(start, np.float64)
    if w.shape != (len(users), k):
        raise ValueError(f"start: expected ({len(users)}, {k}), one w per user, got {w.shape}")
    continuous = isinstance(module, GaussianActorCritic)
    if (demos.actions.dtype.kind == "f") != continuous:
        raise ValueError(f"the demonstrations' actions are {demos.actions.dtype} and the "
                         f"policy is {type(module).__name__}: expected discrete actions for a "
                         "categorical policy, continuous ones for a Gaussian policy")
    rates = np.asarray(sorted({float(r) for r in rates}), np.float64)
    if not len(rates) or rates.min() < 0.0 or rates.max() >= 1.0:
        raise ValueError(f"rates must be random-action rates in [0, 1), got {rates.tolist()}")
    if continuous and rates.tolist() != [0.0]:
        raise ValueError("a Gaussian policy's players are read at rate 0 alone (the policy "
                         f"itself), got rates {rates.tolist()}")
    if not 0.0 < level < 1.0 or not 0.0 < step < 0.5 / k:
        raise ValueError(f"level must lie in (0, 1) and step in (0, {0.5 / k:g}), got {level} "
                         f"and {step}")
    if k == 1:  # nothing to read: w is 1
        return _result(users, w, np.zeros_like(w), rates[np.zeros(len(users), int)],
                       np.zeros(len(users)), np.ones(len(users), bool), level, alpha)
    groups = _groups(demos, users, max_rows)
    if len(groups) > 1:  # a group of players at a time: the steps' first layers fit memory
        parts = [read_actions(module, demos, users[g], w[g], rates, level, alpha, step,
                              iterations, tol, chunk, max_rows) for g in groups]
        return ActionRead(*(np.concatenate([getattr(r, f) for r in parts]) for f in (
            "players", "mean", "sd", "lower", "upper", "rate", "z", "converged")),
            level=float(level), alpha=float(alpha))  # fmt: skip
    steps = action_steps(module, demos, users, chunk)
    w = project(w)
    rate = np.full(len(users), rates[0])
    if len(rates) > 1:  # the likeliest rate at the start; w moves little against it
        ll = np.stack([steps.log_lik(w, np.full(len(users), r)) for r in rates])
        rate = rates[ll.argmax(axis=0)]
    bound = NormalDist().inv_cdf(1.0 - alpha / 2.0)

    def unfit(at: np.ndarray, ok: np.ndarray) -> np.ndarray:
        return ~(ok & (np.abs(steps.z(at, rate)) < bound))

    w, cov, converged = maximise_from_starts(
        steps, w, simplex_lattice(k, RESTART_DIVISIONS), rate, step, iterations, tol, unfit,
        RESTARTS)
    w, cov, converged = maximise_from_others(steps, w, cov, converged, rate, step, iterations,
                                             tol, unfit, RESTARTS)
    w, cov = refit_local(steps, w, cov, rate, converged, step)
    z = steps.z(w, rate)
    return _result(users, w, weight_sd(cov), rate, z, converged, level, alpha)


def _groups(demos: Trajectories, users: np.ndarray, max_rows: int) -> list[np.ndarray]:
    """Consecutive groups of ``users`` (indices) of at most ``max_rows`` steps each (one
    player alone may have more)."""
    order = np.argsort(users)
    theirs = np.isin(demos.users, users)
    row = order[np.searchsorted(users[order], demos.users[theirs])]  # each episode's player
    per_user = np.bincount(row, weights=demos.lengths[theirs], minlength=len(users))
    groups, start, rows = [], 0, 0.0
    for j, n in enumerate(per_user):
        if rows + n > max_rows and j > start:
            groups.append(np.arange(start, j))
            start, rows = j, 0.0
        rows += n
    groups.append(np.arange(start, len(users)))
    return groups


def _gaussian(policy: Any) -> bool:
    module = policy.module if isinstance(policy, ContextualPolicy) else policy
    return isinstance(module, GaussianActorCritic)


def readable(policy: Any, demos: Trajectories) -> bool:
    """Whether these players can be read from their actions: a categorical policy and
    discrete actions, or a Gaussian one and continuous actions."""
    return demos.actions.dtype.kind == "f" if _gaussian(policy) else testable(policy, demos)


def _network(policy: Any) -> Any:
    """The policy's network, if its actions have a likelihood here: categorical or
    Gaussian."""
    if _gaussian(policy):
        return policy.module if isinstance(policy, ContextualPolicy) else policy
    return categorical_module(policy)


def _result(users: np.ndarray, w: np.ndarray, sd: np.ndarray, rate: np.ndarray, z: np.ndarray,
            converged: np.ndarray, level: float, alpha: float) -> ActionRead:
    half = NormalDist().inv_cdf(0.5 + level / 2.0) * sd
    return ActionRead(users, w, sd, np.clip(w - half, 0.0, 1.0), np.clip(w + half, 0.0, 1.0),
                      rate, z, converged, float(level), float(alpha))


def with_action_read(post: Posterior, policy: Any, demos: Trajectories,
                     wide_width: float = 0.5) -> Posterior:
    """``post`` (tested: ``action_fit_p``) with every player who acts like the policy read
    from their actions (:func:`read_actions` from the posterior's means, at the rates of
    its levels; ``from_actions``), the rest as they were; a note says how many. A Gaussian
    policy's players, whom :mod:`irl.policy_fit` does not test, are all read at rate 0 and
    tested at their estimate (``action_fit_p``: the one-sided p-value there). Unchanged where
    the players cannot be read, or no level has a rate (greedy alone). The rationality
    columns stay the returns' reading."""
    rates = [r for r in map(level_rate, post.levels) if r is not None]
    gaussian = _gaussian(policy)
    if gaussian:
        rates = [r for r in rates if r == 0.0]
    if post.players is None or not rates or not readable(policy, demos) \
            or (post.action_fit_p is None and not gaussian):
        return post
    rows = np.arange(len(post)) if gaussian else np.flatnonzero(~post.unlike_policy)
    fits = np.zeros(len(post), bool)
    out = post
    if len(rows):
        read = read_actions(policy, demos, post.players[rows], post.mean[rows], rates,
                            level=post.level, alpha=post.misfit_alpha)
        ok = read.fits
        if gaussian:  # the test policy_fit cannot make: at the estimate, one-sided
            p = np.array([NormalDist().cdf(float(z)) for z in read.z])
            out = replace(out, action_fit_p=p)
        fits[rows[ok]] = True
        width = (read.upper - read.lower)[ok]
        again = replace(post.select(rows[ok]), mean=read.mean[ok], sd=read.sd[ok],
                        lower=read.lower[ok], upper=read.upper[ok],
                        wide=(width > wide_width).any(axis=1))
        out = out.with_rows(rows[ok], again)
    note = (f"{int(fits.sum())} of {len(post)} players act like the policy (their actions "
            f"are as likely as its own at their estimate): their w is read from their "
            f"actions, which needs no model of the co-players; the others' from their returns")
    return replace(out, from_actions=fits, notes=(*out.notes, note))


def read_ensemble(post: Posterior, policy: Any, demos: Trajectories,
                  models: Sequence[ResponseModel], config: AmortisedConfig,
                  ensemble: Sequence[ResponseModel], widen: str = "unlike",
                  blocked: str | None = None, from_actions: bool = True) -> Posterior:
    """The last steps of every amortised reading with an ensemble: ``post`` (read by
    ``models`` alone, or with the ensemble for every player when ``widen`` is ``"all"``),
    tested (:func:`with_action_test`), its flagged players widened by the ensemble's spread
    times :data:`irl.ensemble.UNLIKE_SCALE` when ``widen`` is ``"unlike"``, and the note
    that says so appended. ``blocked``: why the spread does not apply here (the
    demonstrations' co-players are not the models'); the flagged players are then only
    reported. With ``from_actions`` the players who act like the policy are then read from
    their actions (:func:`with_action_read`)."""
    post = with_action_test(policy, demos, post)
    if from_actions:
        post = with_action_read(post, policy, demos, config.wide_width)
    applies = bool(ensemble) and widen != "none"
    if applies and not blocked and widen == "unlike":
        post = widen_unlike(post, AmortisedEstimator(models, config, ensemble,
                                                     spread_scale=UNLIKE_SCALE), demos)
    note = unlike_note(post, blocked if applies and blocked else applies)
    return replace(post, notes=(*post.notes, note)) if note else post
