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
   every player is then compared with the mixture of slices that their own teammates'
   current estimates imply (:func:`teammate_mix`, over the teammates' posterior draws and
   every episode's lineup), and the estimates and mixtures are iterated to a fixed point
   without any new simulation;
3. otherwise: further mean-field rounds, co-players from the last round's posteriors.

Every simulation uses the same episode seeds and the same random numbers behind the
co-players' draws (common random numbers), so successive models differ by the estimates,
not by noise. Cost: one quarter-size model and five slices of 21 x 64 episodes, about 1.5
shipped models' simulation; the players' inference stays amortised.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.episode_queue import can_queue
from irl.lineup import World
from irl.match_play import play_batch, play_queue
from irl.match_worlds import (
    TEAMMATES,
    UNITS,
    MixedWorlds,
    coplayer_tokens,
    infer_per_player,
    largest_remainders,
    world_mixture,
)
from irl.processes import map_in_processes, process_count
from irl.response.design import DesignConfig, design_points
from irl.response.model import ResponseModel, policy_sha256
from irl.seeds import SeedTag
from irl.trajectories import EnvFactory, PolicyLike, Trajectories, env_config_dict

__all__ = ["MATCH_WORLD", "MatchConfig", "MatchResult", "build_match_response", "check_match_log",
           "coplayer_draws", "infer_matches"]

TEAMS = ("home",) * 3 + ("away",) * 3
MATCH_WORLD = World(("team:player",) * 2 + ("opponent:player",) * 3)
"""Every other unit a player of the population (the world of a whole-match log)."""


# Units side by side in a match model's batch: every unit is the policy, and twice the
# response models' 512 halves the arena's and the forward's per-step overhead per unit (13.3
# against 15.5 s for one process's 21 x 64 matches); the returns do not depend on it.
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

    def __post_init__(self) -> None:
        if self.rounds < 1 or not self.tol > 0:
            raise ValueError(f"MatchConfig: rounds >= 1 and tol > 0 needed, got {self.rounds}, "
                             f"{self.tol}")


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


def coplayer_draws(post: Posterior | None, who: np.ndarray, z: np.ndarray, u: np.ndarray
                   ) -> np.ndarray:
    """(n, K) co-players' w from fixed random numbers: without a posterior, a uniform draw on
    the simplex (uniforms ``u`` through the exponential's quantile function); with one, player
    ``who[i]``'s posterior as a logistic normal, log(w_k / w_K) = log(m_k / m_K) + z_ik s_ik
    with s from the posterior sd (the delta method). Fixed ``who`` and ``z`` make the draws
    move smoothly with the posterior, so successive rounds differ by the population's change,
    not by new noise (common random numbers)."""
    if post is None:
        e = -np.log(np.clip(u, 1e-300, 1.0))
        return e / e.sum(axis=1, keepdims=True)
    k = post.mean.shape[1]
    m = np.clip(post.mean[who], 1e-3, 1.0)
    m = m / m.sum(axis=1, keepdims=True)
    rel = np.maximum(post.sd[who], 1e-4) / m  # sd of log w_k
    # K = 2: d log(w0 / w1) = dw0 (1 / w0 + 1 / w1) exactly; beyond, a conservative bound.
    y = np.log(m[:, :-1] / m[:, -1:]) + z[:, :k - 1] * (rel[:, :-1] + rel[:, -1:])
    full = np.concatenate([y, np.zeros((len(y), 1))], axis=1)
    full = np.exp(full - full.max(axis=1, keepdims=True))
    return full / full.sum(axis=1, keepdims=True)


def build_match_response(policy: PolicyLike, env_factory: EnvFactory, design: DesignConfig,
                         coplayers: Posterior | None, seed: int = 0, progress: bool = True,
                         label: str = "", teammates: np.ndarray | None = None,
                         worlds: MixedWorlds | None = None) -> ResponseModel:
    """A response model whose five other units are the policy at co-players' w drawn from
    ``coplayers`` (:func:`coplayer_draws`), the player's unit drawn evenly over the six;
    with ``teammates`` (K,) the player's two teammates play at that w instead (a slice of
    the response over the teammates' w, :func:`teammate_slices`). With ``worlds`` (a mixed
    log's), episode e is played in world class ``e % C`` of :class:`MixedWorlds`: that many
    teammates and opponents, at random seats, are the log's bot."""
    return _build_models(policy, env_factory, design, coplayers, seed, progress, label,
                         [teammates], worlds)[0]  # fmt: skip


def _build_models(policy: PolicyLike, env_factory: EnvFactory, design: DesignConfig,
                  coplayers: Posterior | None, seed: int, progress: bool, label: str,
                  teammates: list[np.ndarray | None], worlds: MixedWorlds | None = None
                  ) -> list[ResponseModel]:
    """:func:`build_match_response` for every entry of ``teammates`` at once: the models'
    matches are played as one batch (one start of the helper processes, one tail of the
    queue), each model's exactly as if played alone. A model's ``seconds`` is its share of
    the batch's time by its matches."""
    probe = env_factory(1)
    units = probe.agents_per_slot
    if units < 2:
        raise ValueError("a match model needs a game of several units per slot")
    if (any(t is not None for t in teammates) or worlds is not None) and units != UNITS:
        raise ValueError(f"teammate slices and mixed logs need the arena's {UNITS} units per "
                         f"slot, not {units}")
    k = len(probe.subreward_names)
    grid = design_points(k, design.grid)
    seq = np.random.SeedSequence(seed, spawn_key=(SeedTag.COPLAYER_WEIGHTS,))
    rng = np.random.default_rng(seq)
    # Job j is episode je[j] of design point jg[j]; the player's unit cycles over the six.
    jg, je = np.divmod(np.arange(len(grid) * design.episodes), design.episodes)
    focal = je % units
    n = len(jg) * units
    who = rng.integers(0, 2**31, size=n) % (1 if coplayers is None else len(coplayers))
    z, u = rng.standard_normal((n, k)), rng.random((n, k))
    others = coplayer_draws(coplayers, who, z, u).reshape(len(jg), units, k)
    is_bot = np.zeros((len(jg), units), bool)
    if worlds is not None:
        is_bot = worlds.bot_seats(je, focal, seed)
    jobs = np.arange(len(jg))
    w = []  # every match's six units' w, model by model
    for mates in teammates:
        wm = others.copy()
        if mates is not None:
            wm[jobs[:, None], TEAMMATES[focal]] = mates
        wm[jobs, focal] = grid[jg]
        w.append(wm)
    m = len(teammates)
    jg_all, je_all = np.tile(jg, m), np.tile(je, m)
    focal_all, is_bot_all = np.tile(focal, m), np.tile(is_bot, (m, 1))
    w_all = np.concatenate(w)
    returns = np.zeros((m * len(jg), k))
    t0, env_steps = time.perf_counter(), 0
    bar = tqdm(total=len(returns), desc=f"match model {label}".strip(), unit="ep",
               disable=not progress)  # fmt: skip
    per = max(1, design.max_slots // units)  # arenas side by side
    bot = None if worlds is None else worlds.bot
    shared = (policy, env_factory, bot, design.seed)
    workers = process_count(design.workers, -(-len(returns) // per), *shared)
    every = np.arange(len(returns))
    if worlds is None and can_queue(probe, None):  # a match ends for us when the player's does
        fn, shared = play_queue, (*shared, per)
        parts = [every[i::workers] for i in range(workers)]
    else:
        fn, parts = play_batch, [every[i:i + per] for i in range(0, len(returns), per)]
    calls = [(jg_all[i], je_all[i], w_all[i], is_bot_all[i], focal_all[i]) for i in parts]

    def keep(i: int, result: tuple[np.ndarray, int]) -> None:
        nonlocal env_steps
        returns[parts[i]] = result[0]
        env_steps += result[1]

    if workers > 1:  # every match is seeded by itself: who plays it changes nothing
        map_in_processes(fn, shared, calls, workers, keep, bar.update)
    else:
        for i, call in enumerate(calls):
            keep(i, fn(*shared, *call, tick=bar.update))
    bar.close()
    where = ({"world": MATCH_WORLD.to_dict()} if worlds is None
             else {"world_classes": worlds.describe(), "bots": worlds.bot_params})
    info = {**asdict(design), "bot": None, **where,
            "coplayers": "uniform prior" if coplayers is None else "population posterior",
            "seconds": (time.perf_counter() - t0) / m, "env_steps": int(env_steps) // m}
    if m > 1:
        info["played_with"] = f"{m} models in one batch; seconds and env_steps are shares"
    per_model = returns.reshape(m, len(grid), design.episodes, k)
    return [ResponseModel(grid, r, tuple(probe.subreward_names), policy_sha256(policy),
                          env_config_dict(probe), design.degree, "poly", dict(info))
            for r in per_model]  # fmt: skip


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

    def infer(model: ResponseModel) -> Posterior:
        if worlds is None:
            return AmortisedEstimator(model, config.amortised).infer_demos(demos)
        players = demos.user_ids().astype(np.int64)
        return infer_per_player(demos, players, worlds.shares(demos, players),
                                lambda share: world_mixture(model, worlds, share),
                                config.amortised, model.episodes)  # fmt: skip

    model = build_match_response(policy, env_factory, config.mean_field, None, config.seed,
                                 progress, label="round 0", worlds=worlds)  # fmt: skip
    post = infer(model)
    models, moves = [model], []
    if worlds is None and len(demos.subreward_names) == 2 and demos.lineup.shape[1] == UNITS \
            and _teammates_are_players(demos):  # fmt: skip
        slices = teammate_slices(policy, env_factory, config.design, post, config.seed,
                                 progress)  # fmt: skip
        models += slices
        post, moves = infer_with_teammates(demos, slices, post, config.amortised,
                                           tol=config.tol, seed=config.seed,
                                           damping=config.damping)  # fmt: skip
        how = f"teammates' estimates, {len(moves)} iterations"
    else:
        for r in range(1, config.rounds):
            model = build_match_response(policy, env_factory, config.mean_field, post,
                                         config.seed, progress, label=f"round {r}",
                                         worlds=worlds)  # fmt: skip
            new = infer(model)
            models.append(model)
            moves.append(float(np.abs(new.mean - post.mean).mean()))
            post = new
            if moves[-1] < config.tol:
                break
        how = f"mean field, {len(models)} rounds"
        if worlds is not None:
            how += f"; bots in {len(worlds.classes)} world classes: {worlds.describe()}"
    converged = bool(moves) and moves[-1] < config.tol
    note = (f"co-players: the population itself ({how}; "
            f"{'converged' if converged else 'not converged'}, last move "
            f"{moves[-1] if moves else float('nan'):.4f})")
    post = replace(post, notes=(*post.notes, note))
    return MatchResult(post, tuple(models), tuple(moves), time.perf_counter() - t0, converged)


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


def _teammates_are_players(demos: Trajectories) -> bool:
    mates = demos.lineup[np.arange(demos.num_episodes)[:, None], TEAMMATES[demos.units]]
    return bool(np.all(np.char.startswith(mates, "player:")))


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
                    slices: tuple[float, ...] = SLICES) -> list[ResponseModel]:
    """One response model per teammates' w_0 in ``slices`` (both teammates at it; the
    opponents drawn from ``opponents``), with the same episode seeds in every slice so the
    slices differ by the teammates alone."""
    return _build_models(policy, env_factory, design, opponents, seed, progress,
                         f"{len(slices)} teammate slices",
                         [np.array([t, 1 - t]) for t in slices])  # fmt: skip


def teammate_mix(demos: Trajectories, post: Posterior, slices: tuple[float, ...] = SLICES,
                 draws: int = 8, seed: int = 0) -> np.ndarray:
    """(P, S) every player's share of each slice: over their episodes and ``draws`` draws of
    their two teammates' w from the teammates' posteriors, the straight-line weights of the
    teammates' mean w_0 between the slices around it. Players in ``post.players`` order."""
    seq = np.random.SeedSequence(seed, spawn_key=(SeedTag.COPLAYER_WEIGHTS, 1))
    rng = np.random.default_rng(seq)
    mates = demos.lineup[np.arange(demos.num_episodes)[:, None], TEAMMATES[demos.units]]
    mate_ids = np.char.replace(mates, "player:", "")
    if not np.all(np.char.isdigit(np.char.lstrip(mate_ids, "-"))):
        raise ValueError("teammates must all be players of the population (player:<id>)")
    rows = _rows_of(post.players, mate_ids.astype(np.int64), "teammates")
    n = demos.num_episodes * draws * 2
    z, u = rng.standard_normal((n, 2)), rng.random((n, 2))
    w0 = coplayer_draws(post, np.repeat(rows.reshape(-1), draws), z, u)[:, 0]
    t = w0.reshape(demos.num_episodes, 2, draws).mean(axis=1)  # (E, draws)
    grid = np.asarray(slices)
    j = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, len(grid) - 2)
    frac = np.clip((t - grid[j]) / (grid[j + 1] - grid[j]), 0.0, 1.0)
    share = np.zeros((demos.num_episodes, len(grid)))
    np.add.at(share, (np.arange(len(t))[:, None], j), (1 - frac) / draws)
    np.add.at(share, (np.arange(len(t))[:, None], j + 1), frac / draws)
    out = np.zeros((len(post), len(grid)))
    np.add.at(out, _rows_of(post.players, demos.users, "players"), share)
    return out / out.sum(axis=1, keepdims=True)


def _rows_of(players: np.ndarray, ids: np.ndarray, what: str) -> np.ndarray:
    """The row of every id in ``players``; ValueError if one is not there."""
    order = np.argsort(players, kind="stable")
    pos = np.clip(np.searchsorted(players[order], ids), 0, len(order) - 1)
    if not np.all(players[order][pos] == ids):
        raise ValueError(f"some {what} are not among the players inferred")
    return order[pos]


def mixed_model(slices: list[ResponseModel], share: np.ndarray) -> ResponseModel:
    """The response of a player whose teammates fall in each slice with ``share`` (S,): at
    every design point, each slice's first episodes in proportion (largest remainders), so
    the mixture's spread includes the teammates' variation."""
    count = largest_remainders(share, slices[0].episodes)
    returns = np.concatenate([m.returns[:, :c] for m, c in zip(slices, count, strict=True)],
                             axis=1)  # fmt: skip
    return replace(slices[0], returns=returns,
                   info={**slices[0].info, "teammate_share": share.round(6).tolist()})


def infer_with_teammates(demos: Trajectories, slices: list[ResponseModel], post: Posterior,
                         config: AmortisedConfig, iterations: int = 10, tol: float = 1e-3,
                         seed: int = 0, damping: float = 0.0) -> tuple[Posterior, list[float]]:
    """Every player's posterior against the mixture of slices their teammates' current
    estimates imply, iterated (no new simulation) until the estimates move less than
    ``tol``. Players sharing a mixture share one estimator. ``damping`` keeps that share
    of the last iteration's mixture (a fixed team's estimates can cycle: each player's
    estimate moves their teammates', and theirs move it back)."""
    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping: expected a share in [0, 1), got {damping}")
    moves: list[float] = []
    share = None
    for _ in range(iterations):
        target = teammate_mix(demos, post, seed=seed)
        share = target if share is None else (1.0 - damping) * target + damping * share
        new = infer_per_player(demos, post.players, share,
                               lambda s: mixed_model(slices, s), config,
                               slices[0].episodes)  # fmt: skip
        moves.append(float(np.abs(new.mean - post.mean).mean()))
        post = new
        if moves[-1] < tol:
            break
    return post, moves
