"""A response model kept on disk beside its policy and rebuilt only when it no longer fits.

Experiments rerun on cached policies; their response models take a minute each to simulate
and nothing to load. :func:`cached_response` reuses a file only if it was built for this
policy (sha256) and env, with the same design (every :class:`irl.response.DesignConfig`
field but ``max_slots`` and ``workers``, which change the speed, not the numbers); anything
else rebuilds it and says why.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from irl.response.design import DesignConfig
from irl.response.model import ResponseModel, load_response
from irl.response.simulate import build_response
from irl.trajectories import EnvFactory, PolicyLike, env_config_dict

_SPEED_ONLY = ("max_slots", "workers")


def _design_of(config: DesignConfig) -> dict[str, Any]:
    return {k: v for k, v in asdict(config).items() if k not in _SPEED_ONLY}


def cached_response(policy: PolicyLike, env_factory: EnvFactory, path: str | Path,
                    config: DesignConfig, progress: bool = True) -> ResponseModel:
    """The response model at ``path`` if it fits ``policy``, the env and ``config``; else a
    new one, built and written there atomically."""
    path = Path(path)
    if path.exists():
        try:
            model = load_response(path, policy, env_config_dict(env_factory(1)))
            stored = {k: model.info.get(k) for k in _design_of(config)}
            if stored == _design_of(config):
                return model
            print(f"rebuilding the response model {path}: it was built with {stored}")
        except ValueError as exc:
            print(f"rebuilding the response model {path}: {exc}")
    model = build_response(policy, env_factory, config, progress=progress)
    model.save(path)
    return model
