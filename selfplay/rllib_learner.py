"""RLlib's PPO learner with our trainer's recipe (:mod:`selfplay.ppo`), so that both learn
the same way from the same batch.

:class:`ContextualPPOLearner` changes two things of RLlib's ``PPOTorchLearner``:

* two Adam optimisers, the actor's and the critic's, each with its own learning rate and its
  gradients clipped apart (Table 1; RLlib clips each optimiser's parameters by themselves);
  Adam is our trainer's (fused into one kernel, epsilon 1e-5 as CleanRL's);
* advantages normalised per minibatch within each context archetype (argmax of w), our
  ``norm_adv_per_context``, over the rows with a choice to make. A row with nothing to
  choose (every component of its mask allows one choice: a dead unit of the vector route,
  :mod:`selfplay.rllib_vector_env`) gets advantage 0; its log-probability is 0 whatever the
  weights, so it adds nothing to the actor's gradient, and it stays in the value loss, which
  learns that a dead unit's future rewards are 0 (the value the last step before its death
  bootstraps from; our trainer cuts the trace there instead). The extra step PPO adds to every
  episode for its bootstrap value (RLlib's ``LOSS_MASK``) stays out, as in RLlib.

Its settings come from ``AlgorithmConfig.learners(learner_config_dict=...)``: ``critic_lr``,
``adam_eps`` and ``norm_adv_per_context`` (:func:`learner_settings`). This module imports
Ray at the top: import it only where RLlib is used.
"""

from __future__ import annotations

from typing import Any

import torch

from selfplay.ppo import fused_adam
from selfplay.ppo_batch import normalise_per_context
from selfplay.ray_import import require_ray

require_ray("the RLlib learner", "ray.rllib")

from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner  # noqa: E402
from ray.rllib.core.columns import Columns  # noqa: E402
from ray.rllib.evaluation.postprocessing import Postprocessing  # noqa: E402


def learner_settings(critic_lr: float, adam_eps: float, norm_adv_per_context: bool
                     ) -> dict[str, Any]:
    """The ``learner_config_dict`` :class:`ContextualPPOLearner` reads."""
    return {"critic_lr": float(critic_lr), "adam_eps": float(adam_eps),
            "norm_adv_per_context": bool(norm_adv_per_context)}


class ContextualPPOLearner(PPOTorchLearner):
    """RLlib's PPO loss on a :class:`selfplay.rllib_module.ContextualRLModule` with our
    recipe's optimisers and advantage normalisation (module docstring)."""

    def configure_optimizers_for_module(self, module_id: str, config: Any = None) -> None:
        net = self._module[module_id].net
        settings = config.learner_config_dict
        for name, params, lr in (("actor", net.actor_parameters(), config.lr),
                                 ("critic", list(net.critic.parameters()),
                                  settings["critic_lr"])):  # fmt: skip
            self.register_optimizer(module_id=module_id, optimizer_name=name,
                                    optimizer=fused_adam(params, lr, settings["adam_eps"]),
                                    params=params, lr_or_lr_schedule=lr)  # fmt: skip

    def compute_loss_for_module(self, *, module_id: str, config: Any, batch: dict[str, Any],
                                fwd_out: dict[str, Any]) -> torch.Tensor:
        if config.learner_config_dict["norm_adv_per_context"]:
            module = self._module[module_id]
            _, w, mask = module.split_batch(batch)
            # a row with a choice to make: more allowed choices than components
            rows = mask.sum(-1) > len(module.nvec)
            if Columns.LOSS_MASK in batch:
                rows = rows & batch[Columns.LOSS_MASK]
            adv = torch.zeros_like(batch[Postprocessing.ADVANTAGES])
            adv[rows] = normalise_per_context(batch[Postprocessing.ADVANTAGES][rows], w[rows])
            batch = {**batch, Postprocessing.ADVANTAGES: adv}
        return super().compute_loss_for_module(module_id=module_id, config=config,
                                               batch=batch, fwd_out=fwd_out)  # fmt: skip
