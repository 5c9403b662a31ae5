"""Training the contextual policy with RLlib's PPO (new API stack), exported to our format.

The RLlib analogue of ``python -m selfplay.train --mode shared``: all six units of every
arena act with one shared :class:`selfplay.rllib_module.ContextualRLModule` (parameter
sharing: every agent maps to the module ``"shared"``), each drawing its context w per
episode (:class:`selfplay.rllib_env.ContextualArenaEnv`), sampled by ``num_env_runners``
Ray workers and learned by PPO. Ray then decides where the work runs: a laptop's cores or a
cluster (``ray start --head`` / ``ray start --address=...``, then ``--address``).

:func:`train_rllib` writes to ``config.out``: ``config.json``, ``progress.csv`` (one row
per RLlib iteration), ``policy.pt`` (our :func:`selfplay.checkpoint.save_policy` format with
the metadata :mod:`selfplay.training` writes: arena_config, env_config, observation and
sub-reward names, PPO settings, evaluation against heuristic bots), so ``irl.infer``,
``irl.diagnose``, ``irl.response`` and the replays load it as they load our trainer's.
``python -m selfplay.rllib_train`` is its command line.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena import OBSERVATION_NAMES, ArenaConfig
from arena.actions import ACTION_NVEC
from arena.atomic import atomic_write_text
from arena.cli import positive_int, positive_number, unit_interval
from arena.layout import U
from selfplay.checkpoint import save_policy
from selfplay.evaluate import W_GRID, contextual_checks, evaluate_contextual
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig
from selfplay.ray_import import require_ray
from selfplay.training import (
    check_arena_choice,
    chosen_arena,
    eval_seed,
    git_commit,
    policy_metadata,
    seeded_act,
)

MODULE_ID = "shared"
"""The one RLModule every agent maps to (parameter sharing) on the multi-agent route."""
VECTOR_MODULE_ID = "default_policy"
"""RLlib's name of a single-agent algorithm's one module (``DEFAULT_MODULE_ID``): the vector
route's, whose rows are all the units."""
APIS = ("vector", "multi_agent")


@dataclass(frozen=True)
class RLlibConfig:
    """One RLlib training run of the shared contextual policy."""

    out: str
    """Run folder (created if missing): config.json, progress.csv, policy.pt, eval.json."""
    env_runners: int = 1
    """Ray workers that play the arena (RLlib num_env_runners; 0: sample in the driver).
    Each takes one CPU of the Ray cluster."""
    envs_per_runner: int = 32
    """Arenas each worker steps side by side: the policy then acts on a batch of them at
    once, which amortises RLlib's per-step overhead (the vector route's vector has six rows
    per arena; the multi-agent route's num_envs_per_env_runner is this)."""
    api: str = "vector"
    """How RLlib plays the arena: vector (every unit of a worker's arenas one row of a
    Gymnasium vector env, RLlib's single-agent runner: one forward and one connector pass per
    step for all of them; selfplay.rllib_vector_env) or multi_agent (PettingZoo through
    RLlib's multi-agent runner, agent by agent; selfplay.rllib_env)."""
    iterations: int = 10
    """RLlib training iterations (each: sample train_batch env steps, then PPO epochs)."""
    address: str | None = None
    """Ray cluster to join (e.g. auto or HEAD_IP:6379); default: start a local Ray."""
    num_cpus: int | None = None
    """CPUs of the local Ray when no address is given (default: all of this machine's)."""
    arena: str = "default"
    """Arena preset (arena.config.PRESETS): default (the shipped policy's game, sub-rewards
    damage_to_units,hp_healed; derk_events is the same), paper (the paper's literal dmg,heal),
    paper_fixed, pistol, events."""
    subrewards: tuple[str, ...] | None = None
    """Sub-rewards phi the policy learns and w weighs, names from arena.config.ALL_SUBREWARDS,
    e.g. dmg_fixed,heal_fixed (default: the arena preset's)."""
    context: str = "one_hot"
    """How each unit draws w every episode: one_hot, dirichlet, mix or grid (as
    selfplay.train --context)."""
    seed: int = 0
    """Seed of the network initialisation, RLlib's env seeds and every worker's contexts."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the actor and the critic."""
    train_batch: int = 4800
    """Env steps sampled per iteration over all workers (each env step: six agent steps).
    4800 = 32 episodes of 150 steps."""
    minibatch: int = 4096
    """Agent steps per PPO minibatch (RLlib requires it <= train_batch)."""
    epochs: int = 20
    """PPO passes over each iteration's batch (our recipe's 20)."""
    lr: float = 0.003
    """The actor's Adam learning rate (our derk preset's)."""
    critic_lr: float = 0.005
    """The critic's Adam learning rate (our derk preset's): actor and critic have optimisers
    of their own, clipped apart (selfplay.rllib_learner)."""
    adam_eps: float = 1e-5
    """Adam's epsilon (CleanRL's and our trainer's)."""
    norm_adv_per_context: bool = True
    """Normalise advantages within each context archetype (argmax of w) per minibatch, as
    our recipe does (false: RLlib's normalisation over the whole batch)."""
    gamma: float = 0.99
    """Discount factor (Table 1, Derk)."""
    gae_lambda: float = 0.95
    """GAE lambda (Table 1, Derk)."""
    clip: float = 0.2
    """PPO surrogate clip (Table 1, Derk)."""
    entropy: float = 0.01
    """Entropy bonus coefficient (Table 1, Derk)."""
    value_coef: float = 0.5
    """Value-loss coefficient (Table 1, Derk)."""
    grad_clip: float = 0.5
    """Global gradient-norm clip (CleanRL's 0.5, as our trainer)."""
    eval_episodes: int = 64
    """Episodes per w_dmg in the final evaluation against heuristic bots (0: skip it)."""
    quiet: bool = False
    """No per-iteration lines."""

    def __post_init__(self) -> None:
        check_arena_choice(self, "RLlibConfig")
        if self.api not in APIS:
            raise ValueError(f"RLlibConfig.api: expected one of {APIS}, got {self.api!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if isinstance(self.env_runners, bool) or not isinstance(self.env_runners, int) \
                or self.env_runners < 0:
            raise ValueError(f"RLlibConfig.env_runners must be an integer >= 0, got "
                             f"{self.env_runners!r}")
        for name in ("envs_per_runner", "iterations", "train_batch", "minibatch", "epochs"):
            positive_int("RLlibConfig", name, getattr(self, name))
        if self.minibatch > self.train_batch:  # RLlib's PPO refuses it, less clearly
            raise ValueError(f"RLlibConfig.minibatch ({self.minibatch}) must be <= train_batch "
                             f"({self.train_batch})")
        if self.num_cpus is not None:
            positive_int("RLlibConfig", "num_cpus", self.num_cpus)
        for name in ("lr", "critic_lr", "adam_eps", "clip", "grad_clip"):
            positive_number("RLlibConfig", name, getattr(self, name))
        for name in ("entropy", "value_coef"):
            positive_number("RLlibConfig", name, getattr(self, name), allow_zero=True)
        for name in ("gamma", "gae_lambda"):
            unit_interval("RLlibConfig", name, getattr(self, name))
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"RLlibConfig.hidden must be positive widths, got {self.hidden}")
        if isinstance(self.eval_episodes, bool) or self.eval_episodes < 0:
            raise ValueError(f"RLlibConfig.eval_episodes must be >= 0, got "
                             f"{self.eval_episodes!r}")

    def arena_config(self) -> ArenaConfig:
        return chosen_arena(self.arena, self.subrewards, "RLlibConfig")

    @property
    def module_id(self) -> str:
        """The RLModule's id in RLlib's results and weights."""
        return VECTOR_MODULE_ID if self.api == "vector" else MODULE_ID

    def ppo_config(self, env_steps: int = 0) -> PPOConfig:
        """Our PPOConfig with the same settings, for the checkpoint's ``ppo_config`` (the
        fields RLlib has no counterpart of keep our defaults)."""
        return PPOConfig(total_steps=max(1, env_steps), num_epochs=self.epochs,
                         batch_size=self.minibatch, clip_coef=self.clip,
                         value_coef=self.value_coef, entropy_coef=self.entropy,
                         actor_lr=self.lr, critic_lr=self.critic_lr, gamma=self.gamma,
                         adam_eps=self.adam_eps, norm_adv_per_context=self.norm_adv_per_context,
                         gae_lambda=self.gae_lambda, max_grad_norm=self.grad_clip,
                         hidden_sizes=self.hidden, preset="rllib")  # fmt: skip


def algorithm_config(config: RLlibConfig) -> Any:
    """RLlib's ``PPOConfig`` for ``config`` (new API stack, one shared module)."""
    ppo = require_ray("RLlib training", "ray.rllib.algorithms.ppo")
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from selfplay.rllib_env import ENV_NAME, register
    from selfplay.rllib_module import ContextualRLModule, module_config

    arena = config.arena_config()
    spec = RLModuleSpec(module_class=ContextualRLModule,
                        model_config=module_config(len(arena.subrewards), config.hidden,
                                                   config.seed))
    env_config = {"arena_config": arena.to_dict(), "context": config.context,
                  "seed": config.seed}
    algo = ppo.PPOConfig()
    if config.api == "vector":  # one row per unit: RLlib counts agent steps as env steps
        from selfplay.rllib_vector_env import register_vector

        algo = (algo.environment(register_vector(), env_config=env_config,
                                 disable_env_checking=True, normalize_actions=False)
                .env_runners(num_env_runners=config.env_runners,
                             num_envs_per_env_runner=U * config.envs_per_runner,
                             gym_env_vectorize_mode="vector_entry_point",
                             rollout_fragment_length="auto")
                .rl_module(rl_module_spec=spec))
        batch = U * config.train_batch
    else:
        register()
        algo = (algo.environment(ENV_NAME, env_config=env_config, disable_env_checking=True,
                                 normalize_actions=False)
                .env_runners(num_env_runners=config.env_runners,
                             num_envs_per_env_runner=config.envs_per_runner,
                             rollout_fragment_length="auto")
                .multi_agent(policies={MODULE_ID},
                             policy_mapping_fn=lambda agent_id, episode, **kw: MODULE_ID)
                .rl_module(rl_module_spec=MultiRLModuleSpec(
                    rl_module_specs={MODULE_ID: spec})))
        batch = config.train_batch
    from selfplay.rllib_learner import ContextualPPOLearner, learner_settings

    return (
        algo.learners(num_learners=0, learner_class=ContextualPPOLearner,
                      learner_config_dict=learner_settings(config.critic_lr, config.adam_eps,
                                                           config.norm_adv_per_context))
        .training(train_batch_size_per_learner=batch,
                  minibatch_size=config.minibatch, num_epochs=config.epochs, lr=config.lr,
                  gamma=config.gamma, lambda_=config.gae_lambda, clip_param=config.clip,
                  entropy_coeff=config.entropy, vf_loss_coeff=config.value_coef,
                  grad_clip=config.grad_clip, grad_clip_by="global_norm",
                  vf_clip_param=float("inf"), use_kl_loss=False)  # our PPO: no KL term
        .debugging(seed=config.seed, log_level="ERROR")
    )


def init_ray(address: str | None = None, num_cpus: int | None = None) -> Any:
    """Join ``address`` or start a local Ray (``num_cpus``), unless one is running already."""
    ray = require_ray("Running on Ray")
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"address": address, "include_dashboard": False,
                                  "log_to_driver": False}
        if address is None:
            kwargs["num_cpus"] = num_cpus
        ray.init(**kwargs)
    return ray


def export_policy(algo: Any, config: RLlibConfig) -> ContextualActorCritic:
    """The learner's current shared module as our network (its state dict, ``net.`` off)."""
    from selfplay.rllib_module import policy_from_rllib_state

    mid = config.module_id
    state = algo.learner_group.get_weights(module_ids=[mid])[mid]
    k = len(config.arena_config().subrewards)
    return policy_from_rllib_state(state, k, len(OBSERVATION_NAMES), ACTION_NVEC,
                                   config.hidden)


def _get(result: dict, *path: str, default: Any = float("nan")) -> Any:
    for key in path:
        if not isinstance(result, dict) or key not in result:
            return default
        result = result[key]
    return result


def progress_row(it: int, result: dict, seconds: float, module_id: str = MODULE_ID
                 ) -> dict[str, Any]:
    """One line of progress.csv from what ``Algorithm.train()`` returned. ``env_steps``
    counts arena steps on either route (a vector env's row-steps are agent steps)."""
    learner = _get(result, "learners", module_id, default={})
    agent_steps = _get(result, "env_runners", "num_module_steps_sampled_lifetime", module_id)
    env_steps = _get(result, "env_runners", "num_env_steps_sampled_lifetime")
    if module_id == VECTOR_MODULE_ID:
        env_steps = env_steps / U
    return {
        "iteration": it, "time_s": round(seconds, 2),
        "env_steps": env_steps, "agent_steps": agent_steps,
        "episodes": _get(result, "env_runners", "num_episodes_lifetime"),
        "episode_return_mean": _get(result, "env_runners", "episode_return_mean"),
        "episode_len_mean": _get(result, "env_runners", "episode_len_mean"),
        **{k: _get(learner, k) for k in ("policy_loss", "vf_loss", "entropy", "mean_kl_loss",
                                          "vf_explained_var")},
        # RLlib's smoothed seconds per iteration: sampling (the runners, in parallel) and
        # the learner's update, which the iteration runs one after the other
        "sample_s": _get(result, "timers", "env_runner_sampling_timer"),
        "learn_s": _get(result, "timers", "learner_update_timer"),
    }  # fmt: skip


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def train_rllib(config: RLlibConfig, command: str | None = None) -> dict[str, Any]:
    """Train with RLlib, export ``policy.pt`` and evaluate it; returns the report."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    ray = init_ray(config.address, config.num_cpus)
    torch.manual_seed(config.seed)
    atomic_write_text(out / "config.json", json.dumps(
        {"args": dataclasses.asdict(config), "ray": ray.__version__,
         "arena": config.arena_config().to_dict()}, indent=2, default=str))
    commit = git_commit()
    algo = algorithm_config(config).build_algo()
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    try:
        for it in range(1, config.iterations + 1):
            rows.append(progress_row(it, algo.train(), time.perf_counter() - start,
                                     config.module_id))
            atomic_write_text(out / "progress.csv", _csv(rows))
            if not config.quiet:
                r = rows[-1]
                print(f"iter {it}: {r['env_steps']} env steps, return "
                      f"{r['episode_return_mean']:.2f}, {r['time_s']:.1f} s", flush=True)
        train_time = time.perf_counter() - start
        policy = export_policy(algo, config)
    finally:
        algo.stop()
    env_steps = int(rows[-1]["env_steps"]) if np.isfinite(rows[-1]["env_steps"]) else 0
    arena = config.arena_config()
    final_seed = eval_seed(config.seed)
    rows_eval, checks = [], {}
    if config.eval_episodes:
        rows_eval = evaluate_contextual(seeded_act(policy, final_seed), W_GRID,
                                        episodes=config.eval_episodes, seed=final_seed,
                                        config=arena)
        checks = contextual_checks(rows_eval)
    meta = policy_metadata(arena, config.ppo_config(env_steps), context=config.context,
                           seed=config.seed, evaluation_seed=final_seed, mode="shared",
                           trainer="rllib", ray_version=ray.__version__,
                           env_runners=config.env_runners, env_steps=env_steps,
                           global_step=rows[-1]["agent_steps"], updates=config.iterations,
                           train_time_s=round(train_time, 1), commit=commit,
                           command=command or "", evaluation=rows_eval, checks=checks)
    save_policy(out / "policy.pt", policy, meta)
    report = {"train_time_s": train_time, "env_steps": env_steps,
              "env_steps_per_s": env_steps / train_time if train_time > 0 else float("nan"),
              "iterations": config.iterations, "env_runners": config.env_runners,
              "evaluation": rows_eval, "checks": checks, "policy": str(out / "policy.pt")}
    atomic_write_text(out / "eval.json", json.dumps(report, indent=2, default=float))
    return report
