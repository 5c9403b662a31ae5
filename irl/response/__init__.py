"""Response models: what a contextual policy returns at every w, simulated once and shared.

    model = build_response(policy, env_factory, DesignConfig(episodes=256, grid=21), bot)
    model.save("policy.response.npz")
    model = load_response("policy.response.npz", policy, env_config)   # checked against both

:class:`ResponseModel` and its file (:mod:`~irl.response.model`, numpy only);
:class:`DesignConfig` and the design (:mod:`~irl.response.design`); simulation
(:mod:`~irl.response.simulate`, torch: imported on first use); a cache that rebuilds a stale
file (:mod:`~irl.response.cache`); the policy played less rationally
(:mod:`~irl.response.rationality`). ``python -m irl.response`` is the command line.
"""

from __future__ import annotations

from arena.lazy import lazy_exports
from irl.response.design import (
    QUICK_DESIGN,
    DesignConfig,
    design_points,
    poly_features,
    simplex_lattice,
)
from irl.response.model import ResponseModel, load_response, policy_sha256

_LAZY = {
    "build_response": "irl.response.simulate",
    "simulate_points": "irl.response.simulate",
    "default_env_config": "irl.response.simulate",
    "cached_response": "irl.response.cache",
    "RandomActing": "irl.response.rationality",
}

__all__ = [  # noqa: F822 (the lazy names resolve through __getattr__)
    "QUICK_DESIGN", "DesignConfig", "RandomActing", "ResponseModel", "build_response",
    "cached_response", "default_env_config", "design_points", "load_response", "poly_features",
    "policy_sha256", "simplex_lattice", "simulate_points",
]

__getattr__ = lazy_exports(__name__, _LAZY)
