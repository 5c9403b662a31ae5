"""Inverse RL for player populations with a contextual policy (Tanskanen et al.).

The nouns a user needs, each resolved on first use (so ``import irl`` loads no torch):

    posterior = irl.infer_weights("players.npz")     # demonstrations -> every player's w
    posterior.to_csv("weights.csv"); posterior.to_dataframe()

- demonstrations: :class:`Trajectories`, :func:`simulate`, :func:`save_demos`,
  :func:`load_demos`;
- amortised IRL (:mod:`irl.amortised`): :func:`infer_weights`, :class:`AmortisedEstimator`,
  :class:`AmortisedConfig`, :class:`Posterior`;
- response models (:mod:`irl.response`): :class:`ResponseModel`, :class:`DesignConfig`,
  :func:`build_response`, :func:`load_response`;
- gradient IRL, the paper's Algorithm 2 (:mod:`irl.gradient`): :func:`solve_population`,
  :class:`IRLConfig`, :class:`IRLResult`;
- the AIRL baseline: :class:`AIRL`, :class:`AIRLConfig`; metrics: :func:`skl`;
- the shipped policy: :data:`DEFAULT_POLICY`.
"""

from __future__ import annotations

from arena.lazy import lazy_exports

_EXPORTS = {
    "Trajectories": "irl.trajectories",
    "simulate": "irl.rollouts",
    "save_demos": "irl.demos",
    "load_demos": "irl.demos",
    "infer_weights": "irl.players",
    "AmortisedEstimator": "irl.amortised",
    "AmortisedConfig": "irl.amortised",
    "Posterior": "irl.amortised",
    "ResponseModel": "irl.response",
    "DesignConfig": "irl.response",
    "build_response": "irl.response",
    "load_response": "irl.response",
    "IRLConfig": "irl.gradient",
    "IRLResult": "irl.gradient",
    "solve_population": "irl.gradient",
    "skl": "irl.metrics",
    "AIRL": "irl.airl",
    "AIRLConfig": "irl.airl",
    "DEFAULT_POLICY": "irl.shipped",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_exports(__name__, _EXPORTS)
