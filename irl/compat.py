"""Does a contextual policy fit an environment or a demonstrations file? Checked before any
simulation, so a mismatch is an error that names what differs, never a silent wrong answer."""

from __future__ import annotations

from typing import Any

import numpy as np

from arena.config import ArenaConfig
from arena.core import VectorArena
from arena.navigation import NavConfig, VectorNavigation
from irl.gradient import EnvFactory
from irl.trajectories import observation_names
from selfplay.checkpoint import ContextualPolicy


def env_factory_from_config(env_config: dict[str, Any]) -> EnvFactory:
    """``n -> env`` for the environment a demos file or checkpoint names."""
    cfg = dict(env_config)
    kind = cfg.pop("env", "VectorArena")
    if kind == "VectorArena":
        arena_cfg = ArenaConfig.from_dict(cfg)
        return lambda n: VectorArena(n, arena_cfg)
    if kind == "VectorNavigation":
        nav_cfg = NavConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
        return lambda n: VectorNavigation(n, nav_cfg)
    raise ValueError(f"unknown environment {kind!r} in env_config (VectorArena or "
                     "VectorNavigation)")  # fmt: skip


def check_match(policy: ContextualPolicy, env_factory: EnvFactory) -> None:
    """Raise ValueError if the policy cannot act in the env (shapes or names differ)."""
    env = env_factory(1)
    arch = policy.module.architecture()
    problems = []
    if arch["obs_size"] != env.observation_size:
        problems.append(f"policy takes {arch['obs_size']} observation features, the env "
                        f"has {env.observation_size}")  # fmt: skip
    if arch["num_subrewards"] != len(env.subreward_names):
        problems.append(f"policy takes {arch['num_subrewards']} weights, the env has "
                        f"{len(env.subreward_names)} sub-rewards")  # fmt: skip
    if list(arch["action_nvec"]) != np.asarray(env.action_nvec).tolist():
        problems.append(f"policy actions {arch['action_nvec']} vs env "
                        f"{np.asarray(env.action_nvec).tolist()}")  # fmt: skip
    names = policy.observation_names
    if names is not None and list(names) != list(observation_names(env)):
        problems.append("policy observation_names differ from the env's")
    if policy.subreward_names is not None and list(policy.subreward_names) != list(
            env.subreward_names):  # fmt: skip
        problems.append(f"policy sub-rewards {policy.subreward_names} vs env "
                        f"{list(env.subreward_names)}")  # fmt: skip
    if problems:
        raise ValueError("policy and demonstrations do not match: " + "; ".join(problems))
