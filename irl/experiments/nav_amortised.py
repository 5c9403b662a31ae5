"""Amortised IRL beside gradient IRL in the m-D navigation experiment (K = 2..8).

The policy of each K gets one response model (a simplex lattice of w, ``episodes`` per
point); every user of the experiment's population is then inferred from the same expert
returns that gradient IRL matches, with no per-user simulation. Scored like gradient IRL:
the sKL of the posterior mean against the true w, and the marginal 90% intervals' coverage.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from irl.amortised import AmortisedEstimator
from irl.gradient import EnvFactory
from irl.metrics import skl
from irl.response import DesignConfig, build_response
from irl.trajectories import PolicyLike

RESPONSE_GRID = {2: 21, 3: 11, 4: 8, 5: 7, 6: 6}
"""Design points per axis by K: 21 / 66 / 120 / 210 / 252 lattice points (5 beyond)."""


def response_grid(k: int) -> int:
    return RESPONSE_GRID.get(k, 5)


def amortised_k(policy: PolicyLike, factory: EnvFactory, returns: np.ndarray,
                w_true: np.ndarray, names: tuple[str, ...], episodes: int, seed: int,
                progress: bool) -> dict[str, Any]:
    """Response model of ``policy``, then every user's posterior from ``returns`` (U, N, K)."""
    k = w_true.shape[1]
    t0 = time.perf_counter()
    model = build_response(policy, factory, DesignConfig(grid=response_grid(k),
                           episodes=episodes, seed=seed), progress=progress)  # fmt: skip
    t_model = time.perf_counter() - t0
    t0 = time.perf_counter()
    post = AmortisedEstimator(model)(returns, names)
    t_infer = time.perf_counter() - t0
    inside = (w_true >= post.lower) & (w_true <= post.upper)
    return {"skl": skl(w_true, post.mean), "w_hat": post.mean,
            "coverage": float(inside.mean()), "width": float(np.mean(post.upper - post.lower)),
            "design_points": len(model.design), "episodes_per_point": episodes,
            "model_seconds": t_model, "infer_seconds": t_infer,
            "model_env_steps": int(model.info["env_steps"])}  # fmt: skip
