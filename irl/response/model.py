"""The response model of a contextual policy, and its file.

A :class:`ResponseModel` holds what a policy returned at every point of a design of w
(simulated once by :func:`irl.response.build_response`) and reads m(w) = E_pi(w)[phi] and the
per-episode covariance S(w) between the points: a polynomial regression of total degree
``degree`` in (w_0, ..., w_{K-2}) fitted to the design means and covariances, or straight
lines between the points (K = 2; :mod:`irl.amortised` picks by lack of fit). The estimation
error of m(w) is the smoother's own, ``sum_g h_g(w)^2 S_g / N`` with h(w) its hat vector, so
a player's likelihood can carry it.

The file (``crlirl.response``, version 1) is an ``.npz`` read with ``allow_pickle=False``:
the design, every simulated episode's return vector, and a JSON header naming the policy
(sha256 of its state dict), the env configuration, the sub-reward names, the bot and the
seed. It is written atomically and read back before it replaces anything; loading it against
another policy or env raises ValueError naming what differs. This module needs numpy only.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from arena.atomic import atomic_write
from irl.npz import check_npz
from irl.response.design import poly_features

PolicyLike = Any
"""A ContextualPolicy or ContextualActorCritic (irl.trajectories.PolicyLike); typed loosely
here so that this module needs neither torch nor the rollout code."""

__all__ = ["FORMAT", "VERSION", "ResponseModel", "load_response", "policy_sha256"]

FORMAT = "crlirl.response"
VERSION = 1


def policy_sha256(policy: PolicyLike) -> str:
    """sha256 over the policy's state dict (names, shapes, dtypes and bytes, sorted by name)."""
    module = getattr(policy, "module", policy)  # a ContextualPolicy: its network
    module = getattr(module, "base", module)  # irl.response.rationality.RandomActing: its policy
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
    check_npz(path, "response model")  # from the headers alone, before any allocation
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
