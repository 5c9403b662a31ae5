"""Contextual RL and inverse RL for player populations (Tanskanen et al.).

Light imports only: the submodules pull in torch, so ``import irl`` stays cheap and names are
resolved on first use.
"""

from __future__ import annotations

from arena.lazy import lazy_exports

_EXPORTS = {
    "Trajectories": "irl.trajectories",
    "simulate": "irl.trajectories",
    "save_demos": "irl.demos",
    "load_demos": "irl.demos",
    "IRLConfig": "irl.gradient",
    "solve_population": "irl.gradient",
    "skl": "irl.metrics",
    "AIRL": "irl.airl",
    "AIRLConfig": "irl.airl",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_exports(__name__, _EXPORTS)
