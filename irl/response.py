"""The response model of a contextual policy: what returns it gives at every w, simulated once.

    python -m irl.response --policy policy.pt --out policy.response.npz

(the shipped Derk policy, 41 points x 512 episodes: 3.6 min on a shared 2-core CPU).

The policy pi(a | s, w) is the same for every player, so its feature expectations
m(w) = E_pi(w)[phi] and their per-episode covariance S(w) can be estimated once and shared
by a whole population (:mod:`irl.amortised` infers every player's w from them without any
further simulation). The policy plays ``episodes`` episodes at each point of a design of
weight vectors: an evenly spaced grid of w_0 for K = 2, the simplex lattice with ``grid - 1``
divisions (every vertex, edge and interior point on it; space-filling and reproducible) for
K > 2. m(w) and S(w) between the design points come from a polynomial regression of total
degree ``degree`` in (w_0, ..., w_{K-2}) fitted to the design means and covariances, or
straight lines between the points (K = 2; :mod:`irl.amortised` picks by lack of fit); the
estimation error of m(w) is the smoother's own, ``sum_g h_g(w)^2 S_g / N`` with h(w) its
hat vector, so a player's likelihood can carry it.

The file (``crlirl.response``, version 1) is an ``.npz`` read with ``allow_pickle=False``:
the design, every simulated episode's return vector, and a JSON header naming the policy
(sha256 of its state dict), the env configuration, the sub-reward names, the bot and the
seed. It is written atomically and read back before it replaces anything; loading it against
another policy or env raises ValueError naming what differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from arena.atomic import atomic_write
from irl.compat import check_match, env_factory_from_config
from irl.design import DesignConfig, design_points, poly_features
from irl.gradient import EnvFactory
from irl.rationality import RandomActing
from irl.seeds import SeedTag
from irl.trajectories import (
    BotPolicy,
    PolicyLike,
    default_learner_rows,
    env_config_dict,
    simulate_returns,
)
from selfplay.checkpoint import ContextualPolicy

FORMAT = "crlirl.response"
VERSION = 1
TAG_RESPONSE_EPISODE = int(SeedTag.RESPONSE_EPISODE)  # the design's episodes


def policy_sha256(policy: PolicyLike) -> str:
    """sha256 over the policy's state dict (names, shapes, dtypes and bytes, sorted by name)."""
    module = policy.module if isinstance(policy, ContextualPolicy) else policy
    module = getattr(module, "base", module)  # irl.rationality.RandomActing: its policy
    if not hasattr(module, "state_dict"):
        raise ValueError(f"cannot hash a {type(policy).__name__}: a response model needs a "
                         "ContextualPolicy or ContextualActorCritic")  # fmt: skip
    h = hashlib.sha256()
    for name, value in sorted(module.state_dict().items()):
        arr = value.detach().cpu().contiguous().numpy()
        h.update(f"{name}|{arr.shape}|{arr.dtype}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class ResponseModel:
    """Simulated returns of one policy at a design of w, and the smooth m(w), S(w) from them."""

    design: np.ndarray
    """(G, K) the weight vectors simulated, rows on the simplex."""
    returns: np.ndarray
    """(G, N, D) return vector of every episode at every design point: the K sub-reward
    returns in a stored model, D features of them in one :mod:`irl.amortised` derives."""
    subreward_names: tuple[str, ...]
    """Names of the D entries of the returns' last axis."""
    policy_sha256: str
    """:func:`policy_sha256` of the policy simulated."""
    env_config: dict[str, Any]
    """:func:`irl.trajectories.env_config_dict` of the env simulated."""
    degree: int = 3
    """Total degree of the polynomial regression of m(w) and S(w)."""
    smoother: str = "poly"
    """How m(w), S(w) are read between design points: ``"poly"`` (the regression of total
    degree ``degree``) or ``"linear"`` (K = 2: straight lines between neighbouring points,
    exact at the design; for responses a low-degree polynomial cannot follow)."""
    info: dict[str, Any] = field(default_factory=dict)
    """How it was made: bot, seed, learner unit, seconds, env steps (JSON-able)."""

    def __post_init__(self) -> None:
        g, k = self.design.shape
        if self.returns.ndim != 3 or self.returns.shape[0] != g or self.returns.shape[1] < 2:
            raise ValueError(f"returns shape {self.returns.shape} does not fit design {g} x {k} "
                             "(and at least 2 episodes per point)")  # fmt: skip
        if len(self.subreward_names) != self.returns.shape[2]:
            raise ValueError(f"{len(self.subreward_names)} names for {self.returns.shape[2]} "
                             "returns per episode")  # fmt: skip
        if not (np.all(np.isfinite(self.design)) and np.all(np.isfinite(self.returns))):
            raise ValueError("response model holds NaN or infinite values")
        if np.any(self.design < -1e-9) or np.any(np.abs(self.design.sum(1) - 1) > 1e-6):
            raise ValueError("design rows must lie on the simplex")
        if self.smoother not in ("poly", "linear"):
            raise ValueError(f"smoother must be 'poly' or 'linear', got {self.smoother!r}")
        if self.smoother == "linear" and (k != 2 or np.any(np.diff(self.design[:, 0]) <= 0)):
            raise ValueError("the linear smoother needs K = 2 and a design sorted by w_0")
        if self.smoother == "poly" and poly_features(self.design, self.degree).shape[1] > g:
            raise ValueError(f"degree {self.degree} needs more than {g} design points")

    # ---- what the design measured ------------------------------------------------------
    @property
    def episodes(self) -> int:
        return int(self.returns.shape[1])

    def design_means(self) -> np.ndarray:
        """(G, K) mean return vector at each design point."""
        return self.returns.mean(axis=1)

    def design_covs(self) -> np.ndarray:
        """(G, K, K) per-episode covariance at each design point (ddof 1)."""
        d = self.returns - self.design_means()[:, None]
        return np.einsum("gnk,gnl->gkl", d, d) / max(1, self.episodes - 1)

    def pooled_cov(self) -> np.ndarray:
        """(K, K) the per-episode covariance averaged over the design."""
        return self.design_covs().mean(axis=0)

    # ---- the smooth model between design points ------------------------------------------
    def hat(self, w: np.ndarray) -> np.ndarray:
        """(M, G): the smoother's weights on the design values, m(w) = hat(w) @ means."""
        if self.smoother == "linear":
            x, t = self.design[:, 0], np.atleast_2d(w)[:, 0]
            i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, len(x) - 2)
            frac = np.clip((t - x[i]) / (x[i + 1] - x[i]), 0.0, 1.0)
            h = np.zeros((len(t), len(x)))
            h[np.arange(len(t)), i] = 1.0 - frac
            h[np.arange(len(t)), i + 1] += frac
            return h
        x = poly_features(self.design, self.degree)
        return poly_features(np.atleast_2d(w), self.degree) @ np.linalg.pinv(x)

    def mean(self, w: np.ndarray) -> np.ndarray:
        """(M, K) m(w), the smoothed expected return vector."""
        return self.hat(w) @ self.design_means()

    def mean_error_cov(self, w: np.ndarray) -> np.ndarray:
        """(M, K, K) covariance of the estimate m(w): sum_g h_g(w)^2 S_g / N."""
        h2 = self.hat(w) ** 2
        return np.einsum("mg,gkl->mkl", h2, self.design_covs()) / self.episodes

    def cov(self, w: np.ndarray) -> np.ndarray:
        """(M, K, K) S(w), the smoothed per-episode covariance, clipped to be positive
        definite (a polynomial through covariances can dip below zero between points)."""
        s = np.einsum("mg,gkl->mkl", self.hat(w), self.design_covs())
        s = 0.5 * (s + np.swapaxes(s, 1, 2))
        vals, vecs = np.linalg.eigh(s)
        floor = 1e-6 * max(1.0, float(np.abs(self.pooled_cov()).max()))
        return np.einsum("mkj,mj,mlj->mkl", vecs, np.maximum(vals, floor), vecs)

    # ---- matching against a policy, env or demos ---------------------------------------------
    def lack_of_fit(self) -> tuple[float, int]:
        """(chi2, dof): the design means' standardised residuals from the smooth m, summed;
        chi2 far above dof says the smoother cannot follow the response."""
        means, covs = self.design_means(), self.design_covs()
        covs = covs + np.diag(1e-3 * np.diag(self.pooled_cov()) + 1e-12)
        res = means - self.hat(self.design) @ means
        chi2 = float(sum(r @ np.linalg.solve(c / self.episodes, r) for r, c in
                         zip(res, covs, strict=True)))  # fmt: skip
        params = len(self.design) if self.smoother == "linear" else poly_features(
            self.design[:1], self.degree).shape[1]  # fmt: skip
        return chi2, (len(self.design) - params) * means.shape[1]

    def check(self, policy: PolicyLike | None = None, env_config: dict | None = None,
              subreward_names: Sequence[str] | None = None, where: str = "response model"
              ) -> None:
        """Raise ValueError naming every difference from the given policy, env, names."""
        problems = []
        if policy is not None and policy_sha256(policy) != self.policy_sha256:
            problems.append(f"it was simulated with policy sha256 {self.policy_sha256[:12]}..., "
                            f"this policy is {policy_sha256(policy)[:12]}...")  # fmt: skip
        if env_config is not None:
            mine, theirs = self.env_config, dict(env_config)
            for key in sorted(set(mine) | set(theirs)):
                if mine.get(key) != theirs.get(key):
                    problems.append(f"env_config[{key!r}] is {mine.get(key)!r} in the model, "
                                    f"{theirs.get(key)!r} here")  # fmt: skip
        if subreward_names is not None and tuple(subreward_names) != self.subreward_names:
            problems.append(f"sub-rewards {list(self.subreward_names)} in the model, "
                            f"{list(subreward_names)} here")  # fmt: skip
        if problems:
            raise ValueError(f"{where} does not match: " + "; ".join(problems))

    # ---- the file ----------------------------------------------------------------------
    def header(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "policy_sha256": self.policy_sha256,
                "env_config": self.env_config, "subreward_names": list(self.subreward_names),
                "degree": int(self.degree), "smoother": self.smoother, "info": self.info,
                "checksum": _checksum(self.design, self.returns)}  # fmt: skip

    def save(self, path: str | Path) -> Path:
        """Write atomically; the temporary file is read back and checked before it is moved."""
        head = np.array(json.dumps(self.header(), sort_keys=True))

        def write(f: Any) -> None:
            np.savez_compressed(f, header_json=head, design=self.design, returns=self.returns)

        return atomic_write(path, write, check=lambda p: load_response(p))

    @classmethod
    def load(cls, path: str | Path, policy: PolicyLike | None = None,
             env_config: dict | None = None) -> ResponseModel:
        return load_response(path, policy, env_config)


def _checksum(design: np.ndarray, returns: np.ndarray) -> str:
    h = hashlib.sha256(np.ascontiguousarray(design, np.float64).tobytes())
    h.update(np.ascontiguousarray(returns, np.float64).tobytes())
    return h.hexdigest()


def load_response(path: str | Path, policy: PolicyLike | None = None,
                  env_config: dict | None = None) -> ResponseModel:
    """Read and validate a response file; with ``policy``/``env_config`` also check that it
    was made with them. Every problem raises ValueError naming ``path``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no response model here (build one with python -m "
                                "irl.response --policy P --out FILE)")  # fmt: skip
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"header_json", "design", "returns"} - set(z.files)
            if missing:
                raise ValueError(f"missing members {sorted(missing)}")
            head = json.loads(str(z["header_json"]))
            design = np.asarray(z["design"], np.float64)
            returns = np.asarray(z["returns"], np.float64)
    except ValueError as exc:
        raise ValueError(f"{path}: not a valid response model ({exc})") from exc
    except Exception as exc:  # zipfile, EOF, OSError: a truncated or corrupted file
        raise ValueError(f"{path}: not a readable response model, truncated or corrupted "
                         f"({type(exc).__name__}: {exc})") from exc
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} file")
    if head.get("version") != VERSION:
        raise ValueError(f"{path}: {FORMAT} version {head.get('version')}, this code reads "
                         f"version {VERSION}")  # fmt: skip
    if head.get("checksum") != _checksum(design, returns):
        raise ValueError(f"{path}: the arrays do not match the header's checksum (corrupted)")
    try:
        model = ResponseModel(design, returns, tuple(head["subreward_names"]),
                              str(head["policy_sha256"]), dict(head["env_config"]),
                              int(head["degree"]), str(head.get("smoother", "poly")),
                              dict(head.get("info", {})))  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: invalid response model ({exc})") from exc
    model.check(policy, env_config, where=str(path))
    return model


def simulate_points(policy: PolicyLike, env_factory: EnvFactory, design: np.ndarray,
                    points: Sequence[int], config: DesignConfig, bot: BotPolicy | None = None,
                    progress: bool = True) -> tuple[np.ndarray, int]:
    """Returns ((len(points), episodes, K)) and env steps of the design rows ``points``.
    Episode e of point g is seeded by (seed, g, tag, e) alone, so any split of the design
    (``irl.distributed`` runs shards of it as Ray tasks) gives the same numbers."""
    jobs = [(g, e) for g in points for e in range(config.episodes)]
    row = {g: i for i, g in enumerate(points)}
    returns = np.zeros((len(points), config.episodes, design.shape[1]))
    env_steps = 0
    bar = tqdm(total=len(jobs), desc="response model episodes", unit="ep",
               disable=not progress)  # fmt: skip
    for start in range(0, len(jobs), config.max_slots):
        chunk = jobs[start:start + config.max_slots]
        env = env_factory(len(chunk))
        seeds = [np.random.SeedSequence(config.seed, spawn_key=(g, TAG_RESPONSE_EPISODE, e))
                 for g, e in chunk]  # fmt: skip
        res = simulate_returns(env, policy, design[[g for g, _ in chunk]],
                               learner_rows=default_learner_rows(env, config.learner_unit),
                               episodes=1, bot=bot, seed=seeds,
                               deterministic=config.deterministic)  # fmt: skip
        for (g, e), r in zip(chunk, res.returns[:, 0], strict=True):
            returns[row[g], e] = r
        env_steps += res.env_steps * len(chunk)
        bar.update(len(chunk))
    bar.close()
    return returns, int(env_steps)


def build_response(policy: PolicyLike, env_factory: EnvFactory,
                   config: DesignConfig = DesignConfig(), bot: BotPolicy | None = None,
                   progress: bool = True, simulate: Any = None) -> ResponseModel:
    """Simulate ``config.episodes`` episodes at every design point and return the model.
    Episodes are seeded one by one, so ``max_slots`` changes the speed, not the numbers.
    ``simulate`` replaces :func:`simulate_points` (same arguments), e.g. with
    ``irl.distributed.RaySimulator`` to run the design on Ray."""
    probe = env_factory(1)
    names = tuple(probe.subreward_names)
    design = design_points(len(names), config.grid)
    if config.epsilon > 0:
        policy = RandomActing(policy, config.epsilon, config.seed)
    t0 = time.perf_counter()
    returns, env_steps = (simulate or simulate_points)(policy, env_factory, design,
                                                       list(range(len(design))), config, bot,
                                                       progress)
    info = {**asdict(config), "bot": None if bot is None else type(bot).__name__,
            "seconds": time.perf_counter() - t0, "env_steps": int(env_steps)}  # fmt: skip
    return ResponseModel(design, returns, names, policy_sha256(policy), env_config_dict(probe),
                         config.degree, "poly", info)  # fmt: skip


def default_env_config(policy: ContextualPolicy) -> dict[str, Any]:
    """The env a checkpoint names (``env_config`` metadata), else the paper's Derk arena."""
    if isinstance(policy.metadata.get("env_config"), dict):
        return dict(policy.metadata["env_config"])
    from arena import PAPER, VectorArena

    return env_config_dict(VectorArena(1, PAPER))


def build_parser() -> argparse.ArgumentParser:
    d = DesignConfig()
    p = argparse.ArgumentParser(prog="python -m irl.response", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="contextual policy checkpoint")
    p.add_argument("--out", required=True, help="response model file to write (.npz)")
    p.add_argument("--episodes", type=int, default=d.episodes,
                   help=f"episodes per design point (default {d.episodes})")
    p.add_argument("--grid", type=int, default=d.grid, help="design points per axis: grid "
                   f"points of w_0 for K = 2, lattice divisions + 1 beyond (default {d.grid})")
    p.add_argument("--degree", type=int, default=d.degree,
                   help=f"polynomial degree of m(w) and S(w) (default {d.degree})")
    p.add_argument("--seed", type=int, default=d.seed, help="root seed (default 0)")
    p.add_argument("--learner-unit", type=int, default=0, help="arena unit the policy plays")
    p.add_argument("--bot", default="heuristic", help="policy of the other units (arena only)")
    p.add_argument("--deterministic", action="store_true", help="the policy acts greedily "
                   "(its most likely action): a response model of greedy players, to infer "
                   "jointly with the sampling one (irl.amortised, rationality levels)")
    p.add_argument("--epsilon", type=float, default=0.0, help="the policy takes a uniformly "
                   "random valid action at this rate: a response model of noisier players")
    p.add_argument("--env-config", help="JSON env configuration (default: the checkpoint's "
                   "env_config, else the paper's Derk arena)")
    p.add_argument("--max-slots", type=int, default=d.max_slots,
                   help="episodes per batched rollout (memory)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS", help="simulate "
                   "the design points as Ray tasks (pip install 'crlirl[ray]'), the same "
                   "numbers for --epsilon 0; ADDRESS is a cluster (auto, HOST:6379), none "
                   "starts a local Ray (irl.distributed)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    from selfplay.bots import BOTS

    args = build_parser().parse_args(argv)
    torch.set_num_threads(1)  # small batches: one thread is faster on a shared CPU
    try:
        policy = ContextualPolicy.load(args.policy)
        env_cfg = json.loads(args.env_config) if args.env_config else default_env_config(policy)
        factory = env_factory_from_config(env_cfg)
        check_match(policy, factory)
        config = DesignConfig(args.episodes, args.grid, args.degree, args.seed,
                              args.learner_unit, args.max_slots, args.deterministic,
                              args.epsilon)  # fmt: skip
        if args.bot not in BOTS:
            raise ValueError(f"unknown bot {args.bot!r} (one of {sorted(BOTS)})")
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    is_arena = env_cfg.get("env", "VectorArena") == "VectorArena"
    simulate = None
    if args.ray:
        from irl.distributed import RaySimulator

        simulate = RaySimulator(simulate_points, args.ray)
    model = build_response(policy, factory, config, BOTS[args.bot]() if is_arena else None,
                           progress=not args.no_progress, simulate=simulate)  # fmt: skip
    model.save(args.out)
    print(f"{len(model.design)} design points x {model.episodes} episodes in "
          f"{model.info['seconds']:.1f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
