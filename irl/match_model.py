"""Players among players: a response model whose other units are the population itself, and
the fixed point that makes the population's estimates and its model of the world agree.

In a match log every unit is a player, so the returns a player's w is read from depend on
the other players' w. The default response models assume heuristic bots on the other five
units, which misreads such players (measured: MAE four times the lab's). Here the policy
plays every unit: at each design point of a response model the player's unit (drawn evenly
over the six, as players sit anywhere in a log) plays at the design's w, and each of the
five other units at a w drawn from the population's current posterior (a player drawn at
random, then a w from that player's posterior, a Beta / Dirichlet with its mean and sd).
The uncertainty about the co-players, the spread of the population and the lineups all land
in the model's per-episode covariance S(w), and so in every player's interval.

:func:`infer_matches` iterates: round 0 draws co-players from the uniform prior, each later
round from the previous round's posteriors, until the population's estimates move less than
``tol`` (mean absolute change of the posterior means) or ``rounds`` are spent. Every round
simulates one response model of ``design`` (smaller than a shipped model, so the whole fixed
point costs a few models), and the players' inference stays amortised.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.lineup import World
from irl.response.design import DesignConfig, design_points
from irl.response.model import ResponseModel, policy_sha256
from irl.seeds import SeedTag
from irl.trajectories import EnvFactory, PolicyLike, Trajectories, env_config_dict, simulate_returns

__all__ = ["MATCH_WORLD", "MatchConfig", "MatchResult", "build_match_response",
           "coplayer_draws", "infer_matches"]

UNITS = 6
TEAMS = ("home",) * 3 + ("away",) * 3
MATCH_WORLD = World(("team:player",) * 2 + ("opponent:player",) * 3)
"""Every other unit a player of the population (the world of a whole-match log)."""


@dataclass(frozen=True)
class MatchConfig:
    """Settings of the population fixed point."""

    design: DesignConfig = field(default_factory=lambda: DesignConfig(episodes=128, grid=21))
    """The response model simulated each round (21 points x 128 episodes: about a quarter of
    a shipped model's episodes)."""
    rounds: int = 3
    """Most rounds of the fixed point (round 0 included)."""
    tol: float = 0.01
    """Stop when the posterior means moved less than this on average."""
    amortised: AmortisedConfig = field(default_factory=AmortisedConfig)
    """The estimator's settings."""
    seed: int = 0
    """Seed of the co-players' draws and of the design's episodes."""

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
                         label: str = "") -> ResponseModel:
    """A response model whose five other units are the policy at co-players' w drawn from
    ``coplayers`` (:func:`coplayer_draws`), the player's unit drawn evenly over the six."""
    probe = env_factory(1)
    if probe.agents_per_slot != UNITS:
        raise ValueError(f"a match model needs the arena's {UNITS} units per slot")
    k = len(probe.subreward_names)
    grid = design_points(k, design.grid)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SeedTag.COPLAYER_WEIGHTS,)))
    jobs = [(g, e) for g in range(len(grid)) for e in range(design.episodes)]
    focal = np.array([e % UNITS for _, e in jobs])
    n = len(jobs) * UNITS
    who = rng.integers(0, 2**31, size=n) % (1 if coplayers is None else len(coplayers))
    z, u = rng.standard_normal((n, k)), rng.random((n, k))
    others = coplayer_draws(coplayers, who, z, u).reshape(len(jobs), UNITS, k)
    returns = np.zeros((len(grid), design.episodes, k))
    t0, env_steps = time.perf_counter(), 0
    bar = tqdm(total=len(jobs), desc=f"match model {label}".strip(), unit="ep",
               disable=not progress)  # fmt: skip
    per = max(1, design.max_slots // UNITS)
    for start in range(0, len(jobs), per):
        idx = np.arange(start, min(start + per, len(jobs)))
        env = env_factory(len(idx))
        w = others[idx].copy()
        w[np.arange(len(idx)), focal[idx]] = grid[[jobs[i][0] for i in idx]]
        seeds = [np.random.SeedSequence(design.seed, spawn_key=(
            jobs[i][0], int(SeedTag.RESPONSE_EPISODE), jobs[i][1])) for i in idx]  # fmt: skip
        res = simulate_returns(env, policy, w.reshape(-1, k), learner_rows=np.arange(
            env.num_agents), episodes=1, seed=seeds)  # fmt: skip
        got = res.returns[:, 0].reshape(len(idx), UNITS, k)[np.arange(len(idx)), focal[idx]]
        for i, r in zip(idx, got, strict=True):
            returns[jobs[i][0], jobs[i][1]] = r
        env_steps += res.env_steps * len(idx)
        bar.update(len(idx))
    bar.close()
    info = {**asdict(design), "bot": None, "world": MATCH_WORLD.to_dict(),
            "coplayers": "uniform prior" if coplayers is None else "population posterior",
            "seconds": time.perf_counter() - t0, "env_steps": int(env_steps)}  # fmt: skip
    return ResponseModel(grid, returns, tuple(probe.subreward_names), policy_sha256(policy),
                         env_config_dict(probe), design.degree, "poly", info)


def infer_matches(demos: Trajectories, policy: PolicyLike, env_factory: EnvFactory,
                  config: MatchConfig = MatchConfig(), progress: bool = True) -> MatchResult:
    """Every player's posterior with the population as the other units of their matches,
    iterated to a fixed point (module docstring)."""
    t0 = time.perf_counter()
    post, models, moves, converged = None, [], [], False
    for r in range(config.rounds):
        # The same seed every round: the same episodes' noise and the same random numbers
        # behind the co-players' draws, so a round differs from the last by the estimates.
        model = build_match_response(policy, env_factory, config.design, post,
                                     seed=config.seed, progress=progress,
                                     label=f"round {r}")  # fmt: skip
        new = AmortisedEstimator(model, config.amortised).infer_demos(demos)
        models.append(model)
        if post is not None:
            moves.append(float(np.abs(new.mean - post.mean).mean()))
            converged = moves[-1] < config.tol
        post = new
        if converged:
            break
    note = (f"co-players: the population itself, {len(models)} rounds "
            f"({'converged' if converged else 'not converged'}; moves {moves})")
    post = replace(post, notes=(*post.notes, note))
    return MatchResult(post, tuple(models), tuple(moves), time.perf_counter() - t0, converged)


def summary(result: MatchResult) -> dict[str, Any]:
    """JSON-able account of the rounds."""
    return {"rounds": len(result.models), "moves": list(result.moves),
            "converged": result.converged, "seconds": result.seconds,
            "model_seconds": [m.info["seconds"] for m in result.models]}
