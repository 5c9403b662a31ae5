"""Contextual PPO on any MO-Gymnasium environment (a vector reward nobody here wrote).

:class:`arena.mo_gymnasium_env.MOGymnasiumBatch` puts ``num_envs`` copies of the env behind
the batched protocol, so the same :class:`selfplay.ppo.PPOTrainer` that trains the arena's
policy trains one here: every row is a learner, each episode draws its own w from the
context sampler, and the reward is ``w . phi`` with phi the env's reward vector. The
checkpoint stores the env's configuration under ``env_config`` (``"env":
"MOGymnasiumBatch"``), so :mod:`irl.infer`, :mod:`irl.response` and :mod:`irl.diagnose`
rebuild the same env from it and refuse demonstrations of another one.

    python -m selfplay.train --env mo-gymnasium:deep-sea-treasure-v0 --out runs/dst \\
        --total-steps 300000

A MOMAland parallel env (``--env momaland:catch_v0``, :class:`arena.momaland_batch.MOMAlandBatch`)
trains the same way: one shared network plays every agent, and every agent draws its own w
per episode, so its reward is ``w_agent . phi_agent``.

Supported: Discrete / MultiDiscrete actions (PPO samples categoricals) and 1-D Box actions
with finite bounds (a diagonal Gaussian, :class:`selfplay.gaussian_policy.GaussianActorCritic`);
Box, Discrete and MultiDiscrete observations.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from arena.atomic import atomic_write_bytes
from arena.cli import parse_overrides, positive_int
from arena.mo_gymnasium_env import MOGymnasiumBatch
from arena.rollout import Rollout
from selfplay.checkpoint import (
    ActorCritic,
    ContextualPolicy,
    load_trainer_state,
    save_policy,
    save_trainer_state,
)
from selfplay.context import CONTEXTS, context_sampler
from selfplay.gaussian_policy import GaussianActorCritic
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig, PPOTrainer
from selfplay.weights import extrema_weights

MOBatch = Any
"""An :class:`arena.mo_gymnasium_env.MOGymnasiumBatch` or an
:class:`arena.momaland_batch.MOMAlandBatch` (MOMAland is imported only when named)."""
ENV_PREFIX = "mo-gymnasium:"
"""``--env mo-gymnasium:ENV_ID`` names an MO-Gymnasium environment."""
MOMALAND_PREFIX = "momaland:"
"""``--env momaland:NAME`` names a MOMAland parallel environment (kept in ``env_id``)."""


@dataclass(frozen=True)
class MOTrainConfig:
    """One contextual-PPO run on an MO-Gymnasium environment."""

    env_id: str
    """The MO-Gymnasium id, e.g. ``deep-sea-treasure-v0`` or ``mo-mountaincar-v0``, or
    ``momaland:NAME`` for a MOMAland parallel env (``momaland:catch_v0``)."""
    out: str
    """Directory for ``policy.pt`` and ``progress.json`` (created)."""
    total_steps: int = 300_000
    """Learner transitions to train for (rows x steps)."""
    num_envs: int = 16
    """Copies of the env stepped side by side (one learner row per agent of each)."""
    max_episode_steps: int | None = None
    """Time limit per episode (default: the env's registered one)."""
    context: str = "dirichlet"
    """How w is drawn per episode: one of selfplay.context.CONTEXTS. Dirichlet(1) covers the
    simplex's interior, which small envs need (their behaviour changes between corners)."""
    seed: int = 0
    """Seeds the envs, the contexts, the network and PPO's sampling."""
    evaluate_episodes: int = 32
    """Episodes per weight vector in the final evaluation (the corners and the centre)."""
    checkpoint_every: int = 10
    """Updates between atomic checkpoints (OUT/checkpoint.pt)."""
    threads: int = 1
    """Torch threads (1: more threads slow small MLPs on a busy machine)."""
    resume: bool = False
    """Continue from OUT/checkpoint.pt (at most ``checkpoint_every`` updates are lost; the
    env's episodes restart, as MO-Gymnasium envs cannot be saved)."""
    ppo: tuple[str, ...] = ()
    """PPOConfig overrides as KEY=VALUE (on the nav5d preset, or the continuous preset for
    Box actions, with episode_length set to the env's time limit)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of the env's constructor."""

    def __post_init__(self) -> None:
        positive_int("MOTrainConfig", "total_steps", self.total_steps)
        positive_int("MOTrainConfig", "num_envs", self.num_envs)
        positive_int("MOTrainConfig", "evaluate_episodes", self.evaluate_episodes)
        positive_int("MOTrainConfig", "checkpoint_every", self.checkpoint_every)
        positive_int("MOTrainConfig", "threads", self.threads)
        if self.max_episode_steps is not None:
            positive_int("MOTrainConfig", "max_episode_steps", self.max_episode_steps)
        if self.context not in CONTEXTS:
            raise ValueError(f"MOTrainConfig.context: expected one of {list(CONTEXTS)}, got "
                             f"{self.context!r}")
        parse_overrides(PPOConfig, self.ppo, "--ppo")  # bad overrides fail before any work


def make_env(config: MOTrainConfig, num_envs: int | None = None) -> MOBatch:
    n = config.num_envs if num_envs is None else num_envs
    if config.env_id.startswith(MOMALAND_PREFIX):
        from arena.momaland_batch import MOMAlandBatch

        return MOMAlandBatch(config.env_id.removeprefix(MOMALAND_PREFIX), n,
                             max_episode_steps=config.max_episode_steps, seed=config.seed,
                             **config.env_kwargs)  # fmt: skip
    return MOGymnasiumBatch(config.env_id, n, max_episode_steps=config.max_episode_steps,
                            seed=config.seed, **config.env_kwargs)  # fmt: skip


def new_policy(env: MOBatch, hidden_sizes: tuple[int, ...], seed: int,
               obs_norm: bool = False, std_from_w: bool = False) -> ActorCritic:
    """An untrained network for the env's actions: categorical, or Gaussian over its box
    (standardising its observations with ``obs_norm``, its spread affine in w with
    ``std_from_w``)."""
    k = len(env.subreward_names)
    if env.action_box is not None:
        return GaussianActorCritic(env.observation_size, k, env.action_box.low,
                                   env.action_box.high, hidden_sizes=hidden_sizes,
                                   obs_norm=obs_norm, std_from_w=std_from_w, seed=seed)
    if obs_norm or std_from_w:
        raise ValueError("--ppo norm_obs=true / std_from_w=true: only the Gaussian network "
                         "(continuous actions) has them; this env's actions are discrete")
    return ContextualActorCritic(env.observation_size, k, env.action_nvec,
                                 hidden_sizes=hidden_sizes, seed=seed)


def ppo_config(config: MOTrainConfig, env: MOBatch) -> PPOConfig:
    over = parse_overrides(PPOConfig, config.ppo, "--ppo")
    over.setdefault("episode_length", env.config.max_steps)
    preset = PPOConfig.nav5d if env.action_box is None else PPOConfig.continuous
    return preset(total_steps=config.total_steps, num_arenas=config.num_envs, **over)


def evaluation_weights(k: int) -> np.ndarray:
    """The corners of the simplex and its centre (K + 1 vectors)."""
    return np.vstack([extrema_weights(k), np.full((1, k), 1.0 / k)])


def evaluate(policy: ActorCritic, env: MOBatch, weights: np.ndarray,
             episodes: int, seed: int) -> list[dict[str, Any]]:
    """Mean sub-reward returns of the policy (sampling) at each w: is it contextual?"""
    rows = []
    for i, w in enumerate(weights):
        env.set_weights(np.broadcast_to(w, (env.num_agents, len(w))))
        gen = torch.Generator().manual_seed(seed + i)

        def act(obs: np.ndarray, w_rows: np.ndarray, mask: np.ndarray | None,
                gen: torch.Generator = gen) -> np.ndarray:
            with torch.no_grad():
                return policy.act(obs, w_rows, mask, generator=gen)

        roll = Rollout(env, [(np.arange(env.num_agents), act)])
        roll.reset(seed + 1000 + i)
        totals = np.zeros((env.num_agents, len(w)))
        finished: list[np.ndarray] = []
        while len(finished) < episodes:
            batch = roll.step().batch
            totals += batch.subrewards
            for r in np.flatnonzero(batch.terminated | batch.truncated):
                finished.append(totals[r].copy())
                totals[r] = 0
        mean = np.mean(finished[:episodes], axis=0)
        rows.append({"w": w.tolist(), **{n: float(v) for n, v in
                                         zip(env.subreward_names, mean, strict=True)}})
    return rows


def check_training(config: MOTrainConfig, env: MOBatch) -> None:
    """Refuse, with a ValueError naming it, what :func:`train_mo_policy` would refuse about
    the PPO settings and the network for ``env`` (a copy of the env), before any folder is
    made or any step taken."""
    ppo = ppo_config(config, env)
    new_policy(env, ppo.hidden_sizes, config.seed, obs_norm=ppo.norm_obs,
               std_from_w=ppo.std_from_w)


def train_mo_policy(config: MOTrainConfig, progress: bool = True) -> ContextualPolicy:
    """Train, evaluate and save ``OUT/policy.pt``; returns the trained policy."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.threads)
    env = make_env(config)
    ppo = ppo_config(config, env)
    k = len(env.subreward_names)
    torch.manual_seed(config.seed)
    policy = new_policy(env, ppo.hidden_sizes, config.seed, obs_norm=ppo.norm_obs,
                        std_from_w=ppo.std_from_w)
    sampler = context_sampler(config.context, k, seed=config.seed)
    trainer = PPOTrainer(env, policy, ppo, sampler, seed=config.seed)
    curve: list[tuple[int, float]] = []
    ckpt, before = out / "checkpoint.pt", 0.0
    if config.resume and ckpt.exists():
        state = load_trainer_state(ckpt)
        trainer.load_state_dict(state["trainer"])
        curve, before = [tuple(c) for c in state["curve"].tolist()], float(state["seconds"])
    bar = tqdm(total=trainer.num_updates * trainer.steps_per_update, unit="step",
               initial=trainer.global_step, desc=f"contextual PPO on {config.env_id}",
               disable=not progress)  # fmt: skip
    t0 = time.perf_counter() - before

    def log(stats: dict[str, Any]) -> None:
        curve.append((int(stats["global_step"]), float(stats["episode_return_mean"])))
        bar.update(trainer.steps_per_update)
        bar.set_postfix(ret=f"{curve[-1][1]:.2f}")
        if trainer.update % config.checkpoint_every == 0:
            save_trainer_state(ckpt, {"trainer": trainer.state_dict(),
                                      "curve": torch.tensor(curve, dtype=torch.float64),
                                      "seconds": time.perf_counter() - t0})

    trainer.train(callback=log)
    bar.close()
    seconds = time.perf_counter() - t0
    policy.eval()
    evaluation = evaluate(policy, make_env(config), evaluation_weights(k),
                          config.evaluate_episodes, config.seed)
    meta = {
        "env": config.env_id, "env_config": env.config_dict(),
        "subreward_names": list(env.subreward_names),
        "observation_names": list(env.observation_names),
        "preset": ppo.preset, "ppo_config": dataclasses.asdict(ppo),
        "train_config": {**dataclasses.asdict(config), "ppo": list(config.ppo)},
        "total_steps": trainer.global_step, "seconds": seconds, "evaluation": evaluation,
    }  # fmt: skip
    save_policy(out / "policy.pt", policy, meta)
    atomic_write_bytes(out / "progress.json", json.dumps(
        {"curve": curve, "seconds": seconds, "evaluation": evaluation}, indent=1).encode())
    return ContextualPolicy(policy, meta)
