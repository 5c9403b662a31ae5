"""Amortised population IRL: every player's posterior over w from one shared response model.

    estimator = AmortisedEstimator([sampling_model, greedy_model])   # irl.response models
    posterior = estimator.infer_demos(demos)                         # irl.demos.load_demos
    posterior.to_csv("weights.csv"); posterior.to_dataframe()

:class:`AmortisedEstimator` (:mod:`~irl.amortised.estimator`) fits the features and lays out
the support once; :class:`AmortisedConfig` (:mod:`~irl.amortised.config`) holds its settings;
:class:`Posterior` (:mod:`~irl.amortised.posterior`) every player's mean, sd, credible
interval, rationality level and ``wide`` flag. Inside: :mod:`~irl.amortised.features` (what
is matched of each player's returns), :mod:`~irl.amortised.surrogate` (the response on the
support), :mod:`~irl.amortised.refine` (K > 3 posteriors), :mod:`~irl.amortised.intervals`.
numpy only: importing it loads no torch and no physics.
"""

from irl.amortised.config import AmortisedConfig
from irl.amortised.estimator import AmortisedEstimator, infer_returns
from irl.amortised.features import Features, PlayerStats, player_stats
from irl.amortised.posterior import Posterior

__all__ = ["AmortisedConfig", "AmortisedEstimator", "Features", "PlayerStats", "Posterior",
           "infer_returns", "player_stats"]
