"""Players among players: response models whose other units are the population itself, and
the fixed point that makes the population's estimates and its model of the world agree.

In a match log every unit is a player, so the returns a player's w is read from depend on
the other players' w. The default response models assume heuristic bots on the other five
units, which misreads such players. Here the policy plays every unit: at each design point
the player's unit (drawn evenly over the six, or over every agent of another game, as
players sit anywhere in a log) plays at the design's w, and the other units at w drawn
from the population's posteriors (a player drawn at random, then a w from that player's
posterior: a logistic normal with its mean and sd), so the co-players' uncertainty and the
population's spread land in the model's per-episode covariance S(w) and in every player's
interval.

:func:`infer_matches`:

1. round 0: co-players from the uniform prior (the mean field of nobody in particular);
2. a log that names every teammate (K = 2): one response model per teammates' w_0 in
   :data:`SLICES` (both teammates at it, the opponents drawn from round 0's posteriors);
   a log of fixed teams has each team's three players read jointly from the slices
   (:mod:`irl.match_teams`, ``MatchConfig.joint_teams``); in any other, every player is
   compared with the mixture of slices that their own teammates'
   current estimates imply (:func:`teammate_mix`, over joint draws of the population from
   its posteriors and every episode's lineup), with the part of the teammates' uncertainty
   that all of a player's episodes share (a fixed team's) added to the player's model error
   (:func:`teammate_spread`), and the estimates and mixtures are iterated to a fixed point
   without any new simulation;
3. otherwise: further mean-field rounds, co-players from the last round's posteriors.

Every simulation uses the same episode seeds and the same random numbers behind the
co-players' draws (common random numbers), so successive models differ by the estimates,
not by noise. Cost: one model of 21 x 128 and five slices of 21 x 64 matches (9,408, against
a shipped model's 10,496 episodes), with the policy on all six units: 2.6-2.8x one shipped
model's simulation (``benchmarks/bench_match_model.py``); the players' inference stays
amortised.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.amortised.features import Features
from irl.amortised.surrogate import feature_means, support
from irl.match_play import MATCH_WORLD, build_match_models, build_match_response, coplayer_draws
from irl.match_teams import (
    closed_teams,
    infer_teams,
    mixed_model,
    rows_of,
    slice_share,
    teammate_ids,
)
from irl.match_worlds import (
    MixedWorlds,
    coplayer_tokens,
    infer_per_player,
    world_mixture,
)
from irl.processes import HelperPool, process_count
from irl.response.design import DesignConfig
from irl.response.model import ResponseModel
from irl.seeds import SeedTag
from irl.trajectories import EnvFactory, PolicyLike, Trajectories

__all__ = ["MATCH_WORLD", "MatchConfig", "MatchResult", "build_match_response", "check_match_log",
           "coplayer_draws", "infer_matches", "teammate_shares", "teammate_spread"]


# Units side by side in a match model's batch: every unit is the policy, and twice the
# response models' 512 spreads the arena's and the forward's per-step overhead over twice the
# units (13.3 against 15.5 s for one process's 21 x 64 matches); the returns do not change.
_MATCH_SLOTS = 1024


@dataclass(frozen=True)
class MatchConfig:
    """Settings of the population fixed point."""

    mean_field: DesignConfig = field(default_factory=lambda: DesignConfig(
        episodes=128, grid=21, max_slots=_MATCH_SLOTS))
    """The mean-field response model of every round (21 points x 128 episodes, a quarter of
    a shipped model's episodes)."""
    design: DesignConfig = field(default_factory=lambda: DesignConfig(
        episodes=64, grid=21, max_slots=_MATCH_SLOTS))
    """Each teammate slice (:data:`SLICES`: five slices of 21 points x 64 episodes)."""
    rounds: int = 3
    """Most mean-field rounds (round 0 included) where teammates cannot be used."""
    tol: float = 1e-3
    """Stop when the posterior means moved less than this on average."""
    amortised: AmortisedConfig = field(
        default_factory=lambda: AmortisedConfig(features="returns"))
    """The estimator's settings: the mean returns are matched (chosen on validation seed 100:
    90% coverage 0.92 against 0.86 for the quantile features, with co-players from the true
    weights)."""
    seed: int = 0
    """Seed of the co-players' draws and of the design's episodes."""
    damping: float = 0.0
    """Share of the last iteration's teammate mixture kept at each iteration
    (:func:`infer_with_teammates`)."""
    teammate_slices: bool = True
    """Read a log that names every teammate against its teammates' estimates (the five
    slices); False: mean-field rounds for every log."""
    joint_teams: bool = True
    """With the slices and a log of fixed teams (every player always with the same two
    teammates): read each team's three players jointly (:mod:`irl.match_teams`) instead of
    iterating their estimates."""
    policy_spread: tuple[tuple[float, ...], ...] | np.ndarray | None = None
    """(K, K) how far independently trained policies' mean returns lie from this one's
    (:func:`irl.ensemble.returns_spread`), added to every player's model error, as
    ``irl.infer --ensemble`` adds it: players who may not be the policy. None: the players
    are taken to be the policy. Needs ``amortised.features="returns"``."""
    spread_players: tuple[int, ...] | None = None
    """With :attr:`policy_spread`: the players (user ids) whose model error it joins, e.g.
    those whose own actions the policy would not take (:mod:`irl.policy_fit`, as ``irl.infer
    --match-model`` does); None: every player."""
    teammate_spread: bool = True
    """With the slices, add the teammates' uncertainty that a player's episodes share
    (:func:`teammate_spread`) to the player's model error."""

    def __post_init__(self) -> None:
        if self.rounds < 1 or not self.tol > 0:
            raise ValueError(f"MatchConfig: rounds >= 1 and tol > 0 needed, got {self.rounds}, "
                             f"{self.tol}")
        if self.policy_spread is not None:
            if self.amortised.features != "returns":
                raise ValueError("MatchConfig.policy_spread is a covariance of the mean "
                                 "returns: it needs amortised.features='returns'")
            spread = np.asarray(self.policy_spread, np.float64)
            if spread.ndim != 2 or spread.shape[0] != spread.shape[1]:
                raise ValueError(f"MatchConfig.policy_spread: expected a (K, K) covariance, "
                                 f"got shape {spread.shape}")
            # Stored as tuples, so the frozen config compares and hashes as a value.
            object.__setattr__(self, "policy_spread", tuple(map(tuple, spread.tolist())))
        if self.spread_players is not None:
            object.__setattr__(self, "spread_players",
                               tuple(int(u) for u in self.spread_players))

    def extra_error(self, players: np.ndarray | None = None) -> np.ndarray | None:
        """:attr:`policy_spread` as an array, (D, D) for every player, or (P, D, D) for
        ``players`` when it widens only :attr:`spread_players` (zeros for the others); None
        without it."""
        if self.policy_spread is None:
            return None
        spread = np.asarray(self.policy_spread, float)
        if self.spread_players is None or players is None:
            return spread
        on = np.isin(np.asarray(players, np.int64), np.asarray(self.spread_players, np.int64))
        return on[:, None, None] * spread[None]


@dataclass(frozen=True)
class MatchResult:
    """The posterior at the fixed point and how it got there."""

    posterior: Posterior
    models: tuple[ResponseModel, ...]
    """The response model of every round."""
    moves: tuple[float, ...]
    """Mean absolute change of the posterior means at every round after the first."""
    seconds: float
    converged: bool


def infer_matches(demos: Trajectories, policy: PolicyLike, env_factory: EnvFactory,
                  config: MatchConfig = MatchConfig(), progress: bool = True) -> MatchResult:
    """Every player's posterior with the population as the other units of their matches
    (module docstring): round 0 against co-players from the uniform prior; then, for K = 2
    and a log that names every teammate, the response over the teammates' w
    (:func:`teammate_slices`, opponents from round 0's posteriors) with every player's own
    teammates' estimates, iterated to a fixed point without new simulation; otherwise
    further mean-field rounds with co-players from the last posteriors."""
    worlds = check_match_log(demos)
    t0 = time.perf_counter()
    bot = None if worlds is None else worlds.bot
    # One set of helper processes for every round: each would otherwise start its own. A
    # round plays at least episodes x grid matches: up to one process per usable CPU.
    first = config.mean_field.episodes * config.mean_field.grid
    with HelperPool(process_count(config.mean_field.workers, first, policy, env_factory,
                                  bot)) as pool:  # fmt: skip
        post, models, moves, how = _iterate(demos, policy, env_factory, config, progress,
                                            worlds, pool)  # fmt: skip
    joint = moves is None
    moves = moves or []
    converged = joint or (bool(moves) and moves[-1] < config.tol)
    note = f"co-players: the population itself ({how}" + (")" if joint else (
        f"; {'converged' if converged else 'not converged'}, last move "
        f"{moves[-1] if moves else float('nan'):.4f})"))
    post = replace(post, notes=(*post.notes, note))
    return MatchResult(post, tuple(models), tuple(moves), time.perf_counter() - t0, converged)


def _iterate(demos: Trajectories, policy: PolicyLike, env_factory: EnvFactory,
             config: MatchConfig, progress: bool, worlds: MixedWorlds | None, pool: HelperPool
             ) -> tuple[Posterior, list[ResponseModel], list[float] | None, str]:
    """:func:`infer_matches`' rounds: (posterior, models, moves (None: no iteration, fixed
    teams read jointly), how it got there)."""
    players = demos.user_ids().astype(np.int64)
    # another policy's spread, in every player's error or in the listed players' (P, D, D)
    extra = config.extra_error(players)
    per_player = None if extra is None else np.broadcast_to(
        extra, (len(players), *extra.shape[-2:]))  # fmt: skip

    def infer(model: ResponseModel) -> Posterior:
        if worlds is None and (extra is None or extra.ndim == 2):
            return AmortisedEstimator(model, config.amortised,
                                      extra_error=extra).infer_demos(demos)  # fmt: skip
        if worlds is None:  # one model, two kinds of model error
            return infer_per_player(demos, players, np.zeros((len(players), 1)),
                                    lambda _: model, config.amortised, model.episodes,
                                    per_player)  # fmt: skip
        return infer_per_player(demos, players, worlds.shares(demos, players),
                                lambda share: world_mixture(model, worlds, share),
                                config.amortised, model.episodes, per_player)  # fmt: skip

    model = build_match_response(policy, env_factory, config.mean_field, None, config.seed,
                                 progress, label="round 0", worlds=worlds, pool=pool)  # fmt: skip
    post = infer(model)
    models, moves = [model], []
    if config.teammate_slices and worlds is None and len(demos.subreward_names) == 2 \
            and teammate_ids(demos) is not None:  # fmt: skip
        slices = teammate_slices(policy, env_factory, config.design, post, config.seed,
                                 progress, pool=pool)  # fmt: skip
        models += slices
        teams = closed_teams(demos) if config.joint_teams else None
        if teams is not None:
            post = infer_teams(demos, teams, lambda s: mixed_model(slices, s), SLICES,
                               config.amortised, extra_error=extra)  # fmt: skip
            return post, models, None, f"{len(teams)} fixed teams read jointly"
        post, moves = infer_with_teammates(demos, slices, post, config.amortised,
                                           tol=config.tol, seed=config.seed,
                                           damping=config.damping,
                                           spread=config.teammate_spread,
                                           extra_error=extra)  # fmt: skip
        how = f"teammates' estimates, {len(moves)} iterations"
    else:
        for r in range(1, config.rounds):
            model = build_match_response(policy, env_factory, config.mean_field, post,
                                         config.seed, progress, label=f"round {r}",
                                         worlds=worlds, pool=pool)  # fmt: skip
            new = infer(model)
            models.append(model)
            moves.append(float(np.abs(new.mean - post.mean).mean()))
            post = new
            if moves[-1] < config.tol:
                break
        how = f"mean field, {len(models)} rounds"
        if worlds is not None:
            how += f"; bots in {len(worlds.classes)} world classes: {worlds.describe()}"
    return post, models, moves, how


def check_match_log(demos: Trajectories) -> MixedWorlds | None:
    """The log's worlds (None: every co-player a player); ValueError unless a match model can
    infer it: schema-v2 lineups, some co-players players of the population, the others one
    kind of bot (a mixed log, :class:`irl.match_worlds.MixedWorlds`)."""
    if not demos.has_lineup:
        raise ValueError("the demonstrations do not say who played with whom (schema v2 "
                         "lineups): a match model needs them")
    if not np.any(np.char.startswith(coplayer_tokens(demos), "player:")):
        raise ValueError("no other unit of the log's matches is a player of the population: "
                         "this is no match log (the response models of bots fit it)")
    return MixedWorlds.of(demos)


def summary(result: MatchResult) -> dict[str, Any]:
    """JSON-able account of the rounds."""
    return {"rounds": len(result.models), "moves": list(result.moves),
            "converged": result.converged, "seconds": result.seconds,
            "model_seconds": [m.info["seconds"] for m in result.models]}


# ---- known teammates: a response over (own w, the teammates' mean w) ----------------------
SLICES = (0.0, 0.25, 0.5, 0.75, 1.0)
"""The teammates' w_0 at which the response is simulated (K = 2)."""


def teammate_slices(policy: PolicyLike, env_factory: EnvFactory, design: DesignConfig,
                    opponents: Posterior | None, seed: int = 0, progress: bool = True,
                    slices: tuple[float, ...] = SLICES, pool: HelperPool | None = None
                    ) -> list[ResponseModel]:
    """One response model per teammates' w_0 in ``slices`` (both teammates at it; the
    opponents drawn from ``opponents``), with the same episode seeds in every slice so the
    slices differ by the teammates alone."""
    return build_match_models(policy, env_factory, design, opponents, seed, progress,
                         f"{len(slices)} teammate slices",
                         [np.array([t, 1 - t]) for t in slices], pool=pool)  # fmt: skip


def teammate_shares(demos: Trajectories, post: Posterior, slices: tuple[float, ...] = SLICES,
                    draws: int = 64, seed: int = 0) -> np.ndarray:
    """(P, draws, S) every player's share of each slice under each of ``draws`` joint draws
    of the population's w from ``post``: the straight-line weights of the teammates' mean
    w_0 between the slices around it, averaged over the player's episodes. A draw gives
    every player one w, so a teammate met in many episodes brings the same w to all of them:
    the error of a fixed team's estimates does not average out over its matches. Players in
    ``post.players`` order."""
    seq = np.random.SeedSequence(seed, spawn_key=(SeedTag.COPLAYER_WEIGHTS, 1))
    rng = np.random.default_rng(seq)
    mate_ids = teammate_ids(demos)
    if mate_ids is None:
        raise ValueError("teammates must all be players of the population (player:<id>)")
    rows = rows_of(post.players, mate_ids, "teammates")  # (E, 2)
    n = len(post) * draws
    z, u = rng.standard_normal((n, 2)), rng.random((n, 2))
    w0 = coplayer_draws(post, np.repeat(np.arange(len(post)), draws), z, u)[:, 0]
    t = w0.reshape(len(post), draws)[rows].mean(axis=1)  # (E, draws)
    share = slice_share(t, slices)  # (E, draws, S)
    out = np.zeros((len(post), draws, len(slices)))
    np.add.at(out, rows_of(post.players, demos.users, "players"), share)
    return out / out.sum(axis=2, keepdims=True)


def teammate_mix(demos: Trajectories, post: Posterior, slices: tuple[float, ...] = SLICES,
                 draws: int = 64, seed: int = 0) -> np.ndarray:
    """(P, S) every player's share of each slice (:func:`teammate_shares` over the draws)."""
    return teammate_shares(demos, post, slices, draws, seed).mean(axis=1)


def teammate_spread(slices: list[ResponseModel], shares: np.ndarray, mix: np.ndarray,
                    config: AmortisedConfig) -> np.ndarray:
    """(P, D, D) how much the teammates' uncertain w moves each player's mean features in
    all their episodes at once, ``mean_w Cov_draws(sum_s share_s m_s(w))`` from the slices'
    smoothed feature means m_s and the draws' shares ``shares`` (P, draws, S), in the
    features of the player's mixture ``mixed_model(slices, mix[i])`` (what the estimator
    fits). Added to the model error, it does not shrink with the player's episodes."""
    w = support(slices[0].design.shape[1], config)
    means: dict[tuple, np.ndarray] = {}
    out = []
    for i in range(len(shares)):
        features = Features.fit(mixed_model(slices, mix[i]), config.features, config.levels)
        key = (features.kind, features.thresholds)
        if key not in means:
            means[key] = np.stack([feature_means(m, features, config, w) for m in slices],
                                  axis=1)  # (M, S, D)
        dev = shares[i] - shares[i].mean(axis=0)
        cov = dev.T @ dev / len(dev)  # (S, S)
        m = means[key]
        out.append(np.einsum("msa,st,mtb->ab", m, cov, m) / len(m))
    return np.stack(out)


def infer_with_teammates(demos: Trajectories, slices: list[ResponseModel], post: Posterior,
                         config: AmortisedConfig, iterations: int = 10, tol: float = 1e-3,
                         seed: int = 0, damping: float = 0.0, spread: bool = True,
                         extra_error: np.ndarray | None = None
                         ) -> tuple[Posterior, list[float]]:
    """Every player's posterior against the mixture of slices their teammates' current
    estimates imply, iterated (no new simulation) until the estimates move less than
    ``tol``. With ``spread``, the teammates' uncertainty that does not average out over a
    player's episodes (:func:`teammate_spread`) joins every player's model error. Players
    sharing a mixture (and spread) share one estimator. ``extra_error`` (D, D) joins every
    player's model error too, (P, D, D) each player's (:attr:`MatchConfig.policy_spread`).
    ``damping`` keeps that share of the last iteration's mixture (a fixed team's estimates
    can cycle: each player's estimate moves their teammates', and theirs move it back)."""
    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping: expected a share in [0, 1), got {damping}")
    moves: list[float] = []
    share = None
    for _ in range(iterations):
        shares = teammate_shares(demos, post, seed=seed)
        target = shares.mean(axis=1)
        share = target if share is None else (1.0 - damping) * target + damping * share
        extra = teammate_spread(slices, shares, share, config) if spread else None
        if extra_error is not None:  # (D, D), every player's, or (P, D, D)
            given = np.broadcast_to(extra_error, (len(share), *np.shape(extra_error)[-2:]))
            extra = given if extra is None else extra + given
        new = infer_per_player(demos, post.players, share,
                               lambda s: mixed_model(slices, s), config,
                               slices[0].episodes, extra)  # fmt: skip
        moves.append(float(np.abs(new.mean - post.mean).mean()))
        post = new
        if moves[-1] < tol:
            break
    return post, moves
