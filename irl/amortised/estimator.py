"""Amortised population IRL: every player's posterior over w from one shared response model.

The contextual policy is the same for every player, so its response m(w) = E_pi(w)[phi] and
per-episode covariance S(w) (:mod:`irl.response`, simulated once) are all a player's
episodes need to be compared with: no per-player simulation. For a player with n episodes,
mean feature vector rbar and sample covariance S_i:

* features (``features="quantiles"``, the default): per sub-reward, the indicators
  1{r_k <= q} at the design's pooled ``levels`` quantiles of r_k, so rbar is the player's
  empirical distribution of each return at a few cut points. The mean return alone wastes
  most of the information: on the shipped policy r_dmg is bimodal (a body near -3 to -9
  and rare episodes near -100 that dominate its variance), and the standard-error floor of
  one player at 64 episodes, sqrt(1 / (64 J(w))) with J the Fisher information of the
  matched moments, falls from 0.129 (mean returns) to 0.056 (these indicators), computed
  on the response model alone. ``features="returns"`` matches the mean returns.
* likelihood (moment matching): rbar ~ N(m(w), V_i), V_i = Sigma_i / n + C, with one
  covariance Sigma_i per player that does not vary with w, and C the response model's own
  estimation error of m (averaged over w). We match the mean rather than treat each episode
  as N(m(w), S(w)): the per-episode returns are far from Gaussian, and the log-determinant
  and trace terms of a w-dependent S(w) pull every player towards where the returns vary
  least (measured on the shipped policy: rho 0.75 and 90% coverage 0.42 for that
  likelihood, against 0.91 and 0.91 for moment matching). rbar itself is close to Gaussian
  by the central limit theorem at the tens of episodes a player has.
* Sigma_i (``covariance="sandwich"``, the default): the player's own episode spread, shrunk
  towards the model for few episodes, ``(nu0 F + (n - 1) S_i) / (nu0 + n - 1)``, and floored
  by the model's F (S averaged over the design) in every direction: the eigenvalues of
  F^-1/2 Sigma_i F^-1/2 are clipped at 1. A player noisier than the policy widens their own
  interval; a player quieter than it never narrows it below the policy's own randomness.
  ``covariance="pooled"`` uses F for everyone (the measurements' estimator).
* misfit (``misfit="scale"``): D moments against K - 1 free weights over-identify w; a
  player no w reproduces (a minimum distance far above its D - K + 1 degrees of freedom,
  e.g. a player who is not the policy) has their likelihood flattened by that ratio.
* m(w) between design points: the lowest polynomial degree (3 up to ``max_degree``) whose
  lack of fit to the design means is within chance, else straight lines (K = 2).
* posterior: a uniform prior on the simplex, evaluated exactly on a lattice (K <= 3; 201
  points of w_0 for K = 2), or on ``samples`` seeded uniform draws on the simplex for
  K > 3, refined per player around its peak (:mod:`irl.amortised.refine`: Gauss-Newton, a Laplace
  proposal, importance sampling with the uniform draws kept as one component). Reported:
  the posterior mean, sd, the shortest ``level`` credible interval of each weight's
  marginal (a weight at 0 or 1 is covered, which an equal-tailed interval never does), and
  ``wide`` where an interval is wider than ``wide_width`` (the policy cannot tell those w
  apart at this player's n).
* rationality levels: response models of the policy sampling its actions, acting greedily
  or taking a random action at a rate are inferred jointly (:class:`AmortisedEstimator`),
  with each level's posterior probability per player. With two or more rates (sampling
  counts as 0) the rate is a continuous parameter, read between the simulated rates on a
  grid (:func:`irl.amortised.surrogate.epsilon_axis`), and :meth:`Posterior.epsilon` gives every
  player's rate with its credible interval.

All players are one numpy batch (``chunk`` players at a time, to bound memory). Every step
acts row by row: matrix products of a player's row with fixed tables (each output element
its own dot product), batched LAPACK on D x D matrices, and quantiles searched with exact
row offsets, so a player's result does not depend on which players share the batch: shards
give identical numbers (tested, and checked on a million players by
``benchmarks/bench_amortised.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from irl.amortised.config import AmortisedConfig
from irl.amortised.features import Features, PlayerStats, player_stats
from irl.amortised.intervals import credible_interval
from irl.amortised.likelihood import log_likelihood_of, normalise, player_sigma, rowdot
from irl.amortised.posterior import Posterior
from irl.amortised.refine import refine
from irl.amortised.surrogate import (
    SupportTables,
    build_tables,
    fit_p_value,
    level_name,
    misfit_dispersion,
    policy_spread,
)
from irl.response.model import ResponseModel

if TYPE_CHECKING:
    from irl.trajectories import Trajectories

__all__ = ["AmortisedEstimator", "infer_returns"]


def _summary(w: np.ndarray | None, post: np.ndarray, t: SupportTables | None,
             config: AmortisedConfig) -> tuple[np.ndarray, ...]:
    """Mean, sd and interval ends of w under each player's weights ``post``: on the shared
    support ``t.w`` (``w`` None), or on every player's own points ``w`` (P, N, K)."""
    shared = w is None
    if shared:
        mean, second = rowdot(post, t.w.T), rowdot(post, (t.w**2).T)
    else:
        mean = np.einsum("pn,pnk->pk", post, w, optimize=False)
        second = np.einsum("pn,pnk->pk", post, w**2, optimize=False)
    k = mean.shape[1]
    lower, upper = np.zeros_like(mean), np.zeros_like(mean)
    for j in range(k):
        if k == 2 and j == 1:  # w_1 = 1 - w_0: its interval mirrors w_0's
            lower[:, 1], upper[:, 1] = 1.0 - upper[:, 0], 1.0 - lower[:, 0]
            continue
        if shared:
            vals, starts = t.bins[j]
            marg = post[:, t.order[j]]
            if len(starts) < len(t.w):  # support points sharing a value of w_j form one bin
                marg = np.add.reduceat(marg, starts, axis=1)
        else:
            order = np.argsort(w[:, :, j], axis=1, kind="stable")
            vals = np.take_along_axis(w[:, :, j], order, axis=1)
            marg = np.take_along_axis(post, order, axis=1)
        lower[:, j], upper[:, j] = credible_interval(marg, vals, config.level, config.interval,
                                                     t.cell if shared else 0.0)
    return mean, np.sqrt(np.maximum(second - mean**2, 0.0)), lower, upper


def _support_log_likelihood(t: SupportTables, stats: PlayerStats, config: AmortisedConfig
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, R M) the log likelihood on the support, flattened by the misfit and with the
    log-determinants where the model error is local; also the raw -q / 2 and precisions."""
    k = t.w.shape[1]
    raw, prec, logdet = log_likelihood_of(t, stats, player_sigma(t, stats, config))
    disp = misfit_dispersion(-2.0 * raw.max(axis=1), stats.mean.shape[1], k, config.misfit)
    ll = raw / disp[:, None]
    if logdet is not None:  # a dispersion scales V, so it leaves log det V's shape
        ll = ll - 0.5 * (logdet - logdet.min(axis=1, keepdims=True))
    return ll, raw, prec


def _chunk(t: SupportTables, stats: PlayerStats, config: AmortisedConfig) -> Posterior:
    p_count = len(stats.count)
    ll, raw, prec = _support_log_likelihood(t, stats, config)
    fit_p = fit_p_value(-2.0 * raw.max(axis=1), stats.mean.shape[1], t.w.shape[1])
    if t.w.shape[1] > 3 and config.refine:
        w, wts, rationality = refine(t, stats.mean, prec, raw, config.misfit, config)
        mean, sd, lower, upper = _summary(w, wts, None, config)
    else:
        post = normalise(ll + np.repeat(t.log_prior, len(t.w) // t.levels)[None])
        mean, sd, lower, upper = _summary(None, post, t, config)
        rationality = post.reshape(p_count, t.levels, -1).sum(axis=2)
    wide = (upper - lower).max(axis=1) > config.wide_width
    return Posterior(mean, sd, lower, upper, wide, stats.count.copy(), rationality,
                     config.level, fit_p=fit_p)


def _level_evidence(t: SupportTables, stats: PlayerStats, config: AmortisedConfig
                    ) -> np.ndarray:
    """(P, R) each player's log marginal likelihood of every level, w uniform on the
    support (for K > 3 a Monte Carlo estimate on the uniform draws), up to a per-player
    constant."""
    ll = _support_log_likelihood(t, stats, config)[0].reshape(len(stats.count), t.levels, -1)
    top = ll.max(axis=(1, 2), keepdims=True)
    with np.errstate(divide="ignore"):  # a level no point of which fits: log 0 = -inf
        return np.log(np.exp(ll - top).mean(axis=2))


class AmortisedEstimator:
    """Response models made ready for inference: features fitted, tables evaluated once.

    Several models of one policy at different rationality levels (the policy sampling its
    actions, or acting greedily: ``python -m irl.response --deterministic``) are inferred
    jointly: the support is every (level, w) pair under a uniform prior, the w posterior is
    the mixture over levels, and ``Posterior.rationality`` says how likely each level is.
    A greedy player is then compared with the greedy policy instead of being forced onto
    the sampling policy's returns (which biases w and undercovers it).

    ``extra_error`` (D, D), in the space of the features (``features.names``): a covariance
    of a player's mean features that more episodes do not shrink, added to the model's own
    error, as the ensemble's ``policy_spread`` is (e.g. the uncertain w of a fixed team's
    teammates, who play every one of the player's episodes: :mod:`irl.match_model`).
    ``spread_scale`` multiplies the ensemble's spread (how far a policy the ensemble has not
    seen may lie: :data:`irl.ensemble.UNLIKE_SCALE` for players the action test flags).
    """

    def __init__(self, model: ResponseModel | Sequence[ResponseModel],
                 config: AmortisedConfig = AmortisedConfig(),
                 ensemble: Sequence[ResponseModel] = (),
                 extra_error: np.ndarray | None = None, spread_scale: float = 1.0) -> None:
        models = [model] if isinstance(model, ResponseModel) else list(model)
        if not models:
            raise ValueError("no response model given")
        for other in models[1:]:
            models[0].check(subreward_names=other.subreward_names, env_config=other.env_config,
                            where="response models of different levels")  # fmt: skip
            if other.policy_sha256 != models[0].policy_sha256 and not (
                    other.info.get("policy_name") and models[0].info.get("policy_name")):
                raise ValueError("response models of different policies cannot be combined "
                                 "as levels unless each names its policy (an ensemble: "
                                 "irl.ensemble)")
            if other.design.shape[1] != models[0].design.shape[1]:
                raise ValueError("response models with different K cannot be combined")
        self.models, self.model, self.config = models, models[0], config
        names = [level_name(m) for m in models]
        if len(set(names)) != len(names):
            raise ValueError(f"two response models of the same level: {names}")
        self.features = Features.fit(models[0], config.features, config.levels)
        if not self.features.names:
            raise ValueError("the response model's returns never vary (every episode at every "
                             "design point the same): the policy's play says nothing of w "
                             "here, so there is nothing to infer it from")
        self.tables, smoothed = build_tables(models, self.features, config)
        self.levels = self.tables.names
        self.smoothed = smoothed[0]
        if not (np.isfinite(spread_scale) and spread_scale >= 0):
            raise ValueError(f"spread_scale must be a finite number >= 0, got {spread_scale!r}")
        self.policy_spread = spread_scale * policy_spread(models[0], list(ensemble),
                                                          self.features, config)
        added = self.policy_spread
        if extra_error is not None:
            dim = len(self.features.names)
            extra = np.asarray(extra_error, np.float64)
            if extra.shape != (dim, dim) or not np.all(np.isfinite(extra)) \
                    or np.linalg.eigvalsh((extra + extra.T) / 2).min() < -1e-12:  # fmt: skip
                raise ValueError(f"extra_error: expected a finite positive semi-definite "
                                 f"({dim}, {dim}) covariance of the features "
                                 f"{self.features.names}, got shape {extra.shape}")
            added = added + extra
        err_at = self.tables.err_at
        self.tables = replace(self.tables, model_err=self.tables.model_err + added,
                              err_at=None if err_at is None else err_at + added)

    @property
    def num_subrewards(self) -> int:
        return int(self.model.design.shape[1])

    def stats(self, returns: np.ndarray | Sequence[np.ndarray],
              subreward_names: Sequence[str] | None = None) -> PlayerStats:
        """Per-player feature statistics; ``subreward_names`` (the demos') must equal the
        model's."""
        if subreward_names is not None:
            self.model.check(subreward_names=subreward_names, where="response model vs demos")
        return player_stats(returns, self.num_subrewards, self.features)

    def _check(self, stats: PlayerStats) -> None:
        dim = len(self.features.names)
        if stats.mean.ndim != 2 or stats.mean.shape[1] != dim:
            raise ValueError(f"player statistics have shape {stats.mean.shape}, expected "
                             f"(players, {dim}) features of this estimator")  # fmt: skip
        if not (np.all(np.isfinite(stats.mean)) and np.all(np.isfinite(stats.cov))):
            raise ValueError("player statistics contain NaN or infinite values")
        if np.any(stats.count < 1):
            raise ValueError("every player needs at least one episode")

    def fit_level_prior(self, stats: PlayerStats, pseudo_players: float = 1.0,
                        iterations: int = 1000, tol: float = 1e-10) -> np.ndarray:
        """(R,) the population's prior over the rationality levels, fitted by EM to these
        players (empirical Bayes: the mixture weights that make the population's level
        evidence most likely, shrunk towards the kinds prior by ``pseudo_players``).

        With levels that the players' returns tell apart only weakly (the rate of random
        actions, in Derk) each player alone is pulled towards the middle of the prior; the
        population as a whole is not. Pass the result to :meth:`infer`: with the same prior
        every shard of the population gives the same numbers."""
        self._check(stats)
        step = self.config.chunk
        ev = np.concatenate([_level_evidence(self.tables, stats.select(slice(i, i + step)),
                                             self.config)
                             for i in range(0, len(stats.count), step)])  # fmt: skip
        base = np.exp(self.tables.log_prior)
        prior = base.copy()
        for _ in range(iterations):
            resp = ev + np.log(np.maximum(prior, 1e-300))[None]
            resp = np.exp(resp - resp.max(axis=1, keepdims=True))
            resp /= resp.sum(axis=1, keepdims=True)
            new = (resp.sum(axis=0) + pseudo_players * base) / (len(ev) + pseudo_players)
            done = np.abs(new - prior).max() < tol
            prior = new
            if done:
                break
        return prior

    def infer(self, stats: PlayerStats, level_prior: np.ndarray | None = None) -> Posterior:
        """Every player's posterior, ``config.chunk`` players at a time; ``level_prior``
        (R,) replaces the prior over the levels (e.g. :meth:`fit_level_prior`'s)."""
        self._check(stats)
        tables = self.tables
        if level_prior is not None:
            prior = np.asarray(level_prior, np.float64)
            if prior.shape != (tables.levels,) or np.any(prior < 0) or not np.isclose(
                    prior.sum(), 1.0):  # fmt: skip
                raise ValueError(f"level_prior must be {tables.levels} non-negative numbers "
                                 f"summing to 1 (one per level of {self.levels})")  # fmt: skip
            with np.errstate(divide="ignore"):
                tables = replace(tables, log_prior=np.log(prior))
        step = self.config.chunk
        post = Posterior.concat([_chunk(tables, stats.select(slice(i, i + step)), self.config)
                                 for i in range(0, len(stats.count), step)])  # fmt: skip
        return replace(post, levels=self.levels, subreward_names=self.model.subreward_names,
                       level_prior=None if level_prior is None else np.exp(tables.log_prior))

    def log_density_parts(self, stats: PlayerStats) -> tuple[np.ndarray, np.ndarray]:
        """(-q / 2, log det V), each (P, R M): the two parts of every player's Gaussian log
        density of their mean features at each support point ``tables.w`` (every level's),
        unflattened by the misfit. With the log-determinants they compare across models, as
        a joint posterior over several models' worlds (:mod:`irl.match_teams`) or a
        population's evidence (``benchmarks/policy_evidence.py``) needs."""
        self._check(stats)
        raw, prec, logdet = log_likelihood_of(self.tables, stats,
                                               player_sigma(self.tables, stats, self.config))
        if logdet is None:
            logdet = np.broadcast_to(-np.linalg.slogdet(prec)[1][:, None], raw.shape)
        return raw, logdet

    def summarise(self, post: np.ndarray, count: np.ndarray,
                  fit_p: np.ndarray | None = None) -> Posterior:
        """The Posterior of every player's weights ``post`` (P, M) over the support (every
        level's copy of the w grid, as :meth:`infer` reports one)."""
        mean, sd, lower, upper = _summary(None, post, self.tables, self.config)
        wide = (upper - lower).max(axis=1) > self.config.wide_width
        rationality = post.reshape(len(post), self.tables.levels, -1).sum(axis=2)
        return Posterior(mean, sd, lower, upper, wide, np.asarray(count).copy(), rationality,
                         self.config.level, levels=self.levels,
                         subreward_names=self.model.subreward_names, fit_p=fit_p)

    def demo_stats(self, demos: Trajectories, users: Sequence[int] | None = None
                   ) -> tuple[np.ndarray, PlayerStats]:
        """(user ids, their feature statistics) of a demonstrations file's episodes, one row
        per user in ``users`` order (default: every user of ``demos``); the demos'
        sub-rewards are checked against the model's, and a user without episodes or listed
        twice raises ValueError naming them."""
        known = [int(u) for u in demos.user_ids()]
        ids = known if users is None else [int(u) for u in users]
        missing = sorted(set(ids) - set(known))
        if missing:
            raise ValueError(f"users {missing[:10]} have no episodes in the demonstrations "
                             f"(users there: {known[:10]}{' ...' if len(known) > 10 else ''})")
        if len(set(ids)) != len(ids):
            raise ValueError(f"users listed twice: {sorted({u for u in ids if ids.count(u) > 1})}")
        returns = demos.returns()
        stats = self.stats([returns[demos.users == u] for u in ids], demos.subreward_names)
        return np.asarray(ids, np.int64), stats

    def infer_demos(self, demos: Trajectories, users: Sequence[int] | None = None,
                    population_prior: bool = False) -> Posterior:
        """Every player's posterior from a demonstrations file's episodes (rows and checks
        as :meth:`demo_stats`); ``population_prior`` fits the prior over the rationality
        levels to these players first (:meth:`fit_level_prior`)."""
        ids, stats = self.demo_stats(demos, users)
        prior = self.fit_level_prior(stats) if population_prior else None
        return replace(self.infer(stats, prior), players=ids)

    def __call__(self, returns: np.ndarray | Sequence[np.ndarray],
                 subreward_names: Sequence[str] | None = None) -> Posterior:
        return self.infer(self.stats(returns, subreward_names))


def infer_returns(model: ResponseModel | Sequence[ResponseModel],
                  returns: np.ndarray | Sequence[np.ndarray],
                  subreward_names: Sequence[str] | None = None,
                  config: AmortisedConfig = AmortisedConfig()) -> Posterior:
    """Every player's posterior from raw episode returns ((P, N, K) or one (n_i, K) array
    per player); ``subreward_names`` (the demos') must equal the model's."""
    return AmortisedEstimator(model, config)(returns, subreward_names)
