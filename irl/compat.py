"""Does a contextual policy fit an environment or a demonstrations file? Checked before any
simulation, so a mismatch is an error that names what differs, never a silent wrong answer."""

from __future__ import annotations

import contextlib
import dataclasses
import json
from typing import Any

import numpy as np

from arena.config import ArenaConfig
from arena.core import VectorArena
from arena.navigation import NavConfig, VectorNavigation
from arena.protocol import action_box
from irl.trajectories import EnvFactory, observation_names
from selfplay.checkpoint import ContextualPolicy


@dataclasses.dataclass(frozen=True)
class EnvFromConfig:
    """``n -> env`` for an ``env_config`` dict, checked when made: a plain object, not a
    closure, so that it pickles into worker processes (:mod:`irl.response.simulate`)."""

    env_config: dict[str, Any]
    parsed: Any = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cfg = dict(self.env_config)
        kind = cfg.pop("env", "VectorArena")
        if kind == "VectorArena":
            parsed: Any = ArenaConfig.from_dict(cfg)
        elif kind == "VectorNavigation":
            parsed = NavConfig(**{k: tuple(v) if isinstance(v, list) else v
                                  for k, v in cfg.items()})  # fmt: skip
        elif kind in ("MOGymnasiumBatch", "MOMAlandBatch"):
            parsed = {**cfg, "env": kind}
        else:
            raise ValueError(f"unknown environment {kind!r} in env_config (VectorArena, "
                             "VectorNavigation, MOGymnasiumBatch or MOMAlandBatch)")  # fmt: skip
        object.__setattr__(self, "parsed", parsed)

    def __call__(self, n: int) -> Any:
        if isinstance(self.parsed, ArenaConfig):
            return VectorArena(n, self.parsed)
        if isinstance(self.parsed, NavConfig):
            return VectorNavigation(n, self.parsed)
        cfg = self.parsed
        if cfg["env"] == "MOMAlandBatch":
            from arena.momaland_batch import MOMAlandBatch as batch
        else:
            from arena.mo_gymnasium_env import MOGymnasiumBatch as batch
        return batch(cfg["env_id"], n, max_episode_steps=cfg.get("max_steps"),
                     scale_observations=cfg.get("scale_observations", True),
                     **cfg.get("env_kwargs", {}))  # fmt: skip


def env_factory_from_config(env_config: dict[str, Any]) -> EnvFactory:
    """``n -> env`` for the environment a demos file or checkpoint names."""
    return EnvFromConfig(dict(env_config))


def policy_env_config(policy: ContextualPolicy) -> dict[str, Any] | None:
    """The environment a policy was trained in, as ``config_dict()`` gives it (tagged with
    ``"env"``), from whichever form its checkpoint stores; None when it stores none."""
    meta = policy.metadata
    if meta.get("env_config") is not None:
        return dict(meta["env_config"])
    if meta.get("arena_config") is not None:
        return {"env": "VectorArena", **meta["arena_config"]}
    if meta.get("nav_config") is not None:
        return {"env": "VectorNavigation", **meta["nav_config"]}
    return None


def config_differences(expected: dict[str, Any], actual: dict[str, Any]) -> list[str]:
    """``"field: expected vs actual"`` for every field where two environment configurations
    differ (missing fields take the engine's defaults, so older files compare fairly)."""
    a, b = _normalised(expected), _normalised(actual)
    return [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


def _normalised(config: dict[str, Any]) -> dict[str, Any]:
    cfg = dict(config)
    kind = cfg.pop("env", "VectorArena")
    if kind == "VectorArena":
        # A config the engine refuses is compared as stored, field by field.
        with contextlib.suppress(TypeError, ValueError):
            cfg = ArenaConfig.from_dict(cfg).to_dict()
    elif kind == "VectorNavigation":
        defaults = dataclasses.asdict(NavConfig())
        cfg = {**defaults, **cfg}
    return {"env": kind, **json.loads(json.dumps(cfg))}  # tuples and lists alike


def check_match(policy: ContextualPolicy, env_factory: EnvFactory) -> None:
    """Raise ValueError if the policy cannot act in the env: shapes or names differ, or the
    environment it was trained in differs from this one (every differing field is named)."""
    env = env_factory(1)
    arch = policy.module.architecture()
    problems = []
    trained_in = policy_env_config(policy)
    if trained_in is not None:
        diff = config_differences(trained_in, env.config_dict())
        if diff:
            problems.append("the policy was trained in another environment (policy vs this "
                            "one): " + ", ".join(diff))
    if arch["obs_size"] != env.observation_size:
        problems.append(f"policy takes {arch['obs_size']} observation features, the env "
                        f"has {env.observation_size}")  # fmt: skip
    if arch["num_subrewards"] != len(env.subreward_names):
        problems.append(f"policy takes {arch['num_subrewards']} weights, the env has "
                        f"{len(env.subreward_names)} sub-rewards")  # fmt: skip
    env_box, policy_box = action_box(env), policy.action_box
    if env_box != policy_box:
        problems.append(f"policy actions {policy_box or 'categorical'} vs env "
                        f"{env_box or 'categorical'}")
    elif env_box is None and list(arch["action_nvec"]) != np.asarray(env.action_nvec).tolist():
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
        raise ValueError("policy and environment do not match: " + "; ".join(problems))
