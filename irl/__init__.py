"""Contextual RL and inverse RL for player populations (Tanskanen et al.).

Light imports only: the submodules pull in torch, so ``import irl`` stays cheap and names are
resolved on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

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


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'irl' has no attribute {name!r}")
