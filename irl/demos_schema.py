"""The rules of the demonstrations format (:mod:`irl.demos`): its schema constants, and the
checks :func:`irl.demos.load_demos` applies to a file's metadata and members before anything
is built from them (each raises a ValueError naming the file and the problem)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from arena.protocol import ActionBox
from irl.lineup import lineup_problems

__all__ = ["ARRAY_KINDS", "LINEUP_KINDS", "LINEUP_META_KEYS", "META_KEYS", "READABLE_VERSIONS",
           "SCHEMA", "SCHEMA_VERSION", "check_layout", "check_lineup", "check_values",
           "parse_meta"]

SCHEMA = "crlirl.demos"
SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)
ARRAY_KINDS = {"obs": "f", "actions": "iu", "subrewards": "f", "lengths": "iu", "users": "iu",
               "weights": "f"}  # fmt: skip
LINEUP_KINDS = {"matches": "iu", "units": "iu", "lineup": "U", "lineup_weights": "f"}
META_KEYS = ("schema", "schema_version", "env_config", "observation_names", "subreward_names",
             "action_nvec", "user_ids", "user_names")  # fmt: skip
LINEUP_META_KEYS = ("unit_names", "unit_teams", "bots", "policies")


def parse_meta(path: Path, raw: np.ndarray) -> dict[str, Any]:
    if raw.dtype.kind != "U" or raw.ndim != 0:
        raise ValueError(f"{path}: metadata_json must be a 0-d string, got {raw.dtype} "
                         f"{raw.shape}")  # fmt: skip
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: metadata_json is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: metadata_json must be a JSON object")
    if meta.get("schema") != SCHEMA:
        raise ValueError(f"{path}: schema is {meta.get('schema')!r}, expected {SCHEMA!r}")
    version = meta.get("schema_version")
    if version not in READABLE_VERSIONS:
        raise ValueError(f"{path}: schema_version {version!r} is not supported (this reader "
                         f"knows versions {list(READABLE_VERSIONS)})")  # fmt: skip
    missing = [k for k in (*META_KEYS, *(LINEUP_META_KEYS if version >= 2 else ()))
               if k not in meta]  # fmt: skip
    if missing:
        raise ValueError(f"{path}: metadata lacks the key(s) {missing}")
    if not isinstance(meta["env_config"], dict):
        raise ValueError(f"{path}: env_config must be a JSON object")
    for key in ("observation_names", "subreward_names", "user_names"):
        v = meta[key]
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            raise ValueError(f"{path}: {key} must be a list of strings")
    for key in ("action_nvec", "user_ids"):
        v = meta[key]
        if not isinstance(v, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                              for i in v):  # fmt: skip
            raise ValueError(f"{path}: {key} must be a list of integers")
    if len(set(meta["user_ids"])) != len(meta["user_ids"]):
        raise ValueError(f"{path}: user_ids has duplicates")
    if len(meta["user_names"]) != len(meta["user_ids"]):
        raise ValueError(f"{path}: {len(meta['user_names'])} user_names for "
                         f"{len(meta['user_ids'])} user_ids")  # fmt: skip
    if "action_box" in meta:
        try:
            ActionBox.from_dict(meta["action_box"])
        except (TypeError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: action_box must be {{'low': [...], 'high': [...]}} with "
                             f"finite bounds, high > low ({exc})") from exc
        if meta["action_nvec"]:
            raise ValueError(f"{path}: continuous actions (action_box) need action_nvec [], got "
                             f"{meta['action_nvec']}")
    elif not meta["action_nvec"] or min(meta["action_nvec"]) < 1:
        raise ValueError(f"{path}: action_nvec must be positive sizes")
    if version >= 2:
        for key in ("unit_names", "unit_teams"):
            v = meta[key]
            if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
                raise ValueError(f"{path}: {key} must be a non-empty list of strings")
        if len(meta["unit_teams"]) != len(meta["unit_names"]):
            raise ValueError(f"{path}: {len(meta['unit_teams'])} unit_teams for "
                             f"{len(meta['unit_names'])} unit_names")  # fmt: skip
        for key in ("bots", "policies"):
            if not isinstance(meta[key], dict):
                raise ValueError(f"{path}: {key} must be a JSON object")
    return meta


def check_layout(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Dtypes, dimensions and shapes of the members against each other and the metadata."""
    continuous = "action_box" in meta
    for name, kinds in ARRAY_KINDS.items():
        kinds = "f" if continuous and name == "actions" else kinds
        if arrays[name].dtype.kind not in kinds:
            want = "floating" if kinds == "f" else "integer"
            raise ValueError(f"{path}: {name} has dtype {arrays[name].dtype}, expected {want}")
    ok = {"obs": 3, "actions": 3, "subrewards": 3, "lengths": 1, "users": 1, "weights": 2}
    for name, nd in ok.items():
        if arrays[name].ndim != nd:
            raise ValueError(f"{path}: {name} has shape {arrays[name].shape}, expected {nd} "
                             "dimensions")  # fmt: skip
    e, t, d = arrays["obs"].shape
    k = len(meta["subreward_names"])
    a = len(meta["action_box"]["low"]) if continuous else len(meta["action_nvec"])
    shapes = {"actions": (e, t, a), "subrewards": (e, t, k), "lengths": (e,), "users": (e,),
              "weights": (e, k)}  # fmt: skip
    for name, shape in shapes.items():
        if arrays[name].shape != shape:
            raise ValueError(f"{path}: {name} has shape {arrays[name].shape}, expected {shape} "
                             f"(E={e}, T={t}, A={a} from action_nvec, K={k} from "
                             "subreward_names)")  # fmt: skip
    if len(meta["observation_names"]) != d:
        raise ValueError(f"{path}: {len(meta['observation_names'])} observation_names for "
                         f"observations of length {d}")  # fmt: skip
    if e == 0:
        raise ValueError(f"{path}: holds no episodes")
    final = arrays.get("final_obs")
    if final is not None and (final.dtype.kind != "f" or final.shape != (e, d)):
        raise ValueError(f"{path}: final_obs has shape {final.shape} and dtype {final.dtype}, "
                         f"expected floating ({e}, {d})")


def check_values(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Lengths, finiteness, action ranges, user ids and weights on the simplex."""
    t = arrays["obs"].shape[1]
    lengths = arrays["lengths"]
    if lengths.min() < 1 or lengths.max() > t:
        raise ValueError(f"{path}: lengths must lie in [1, {t}] (T), got [{lengths.min()}, "
                         f"{lengths.max()}]")  # fmt: skip
    pad = np.arange(t)[None, :] >= lengths[:, None]
    for name in ("obs", "actions", "subrewards"):
        a = arrays[name]
        bad = pad & np.any(a.reshape(*a.shape[:2], -1) != 0, axis=2)
        if bad.any():
            ep, step = np.argwhere(bad)[0].tolist()
            raise ValueError(f"{path}: {name} holds data past the end of episode {ep} (step "
                             f"{step}, length {lengths[ep]}): padding must be zeros")
    for name in ("obs", "subrewards", "final_obs"):
        if name in arrays and not np.all(np.isfinite(arrays[name])):
            bad = np.argwhere(~np.isfinite(arrays[name]))[0].tolist()
            raise ValueError(f"{path}: {name} has a non-finite value at index {bad}")
    acts = arrays["actions"]
    if "action_box" in meta:
        if not np.all(np.isfinite(acts)):
            bad = np.argwhere(~np.isfinite(acts))[0].tolist()
            raise ValueError(f"{path}: actions has a non-finite value at index {bad}")
    elif acts.size and (acts.min() < 0 or np.any(acts >= np.asarray(meta["action_nvec"]))):
        raise ValueError(f"{path}: actions outside [0, action_nvec={meta['action_nvec']})")
    unknown_users = sorted(set(np.unique(arrays["users"]).tolist()) - set(meta["user_ids"]))
    if unknown_users:
        raise ValueError(f"{path}: users {unknown_users} are not in user_ids")
    w = arrays["weights"]
    nan_rows = np.isnan(w).all(axis=1)
    known = w[~nan_rows]
    if known.size and (not np.all(np.isfinite(known)) or np.any(known < 0)
                       or not np.allclose(known.sum(1), 1.0, atol=1e-6)):  # fmt: skip
        raise ValueError(f"{path}: weights rows must be on the simplex or all NaN (unknown)")


def check_lineup(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Schema 2's lineup members: dtypes, shapes, tokens, weights and matches."""
    e, k, u = len(arrays["lengths"]), len(meta["subreward_names"]), len(meta["unit_names"])
    shapes = {"matches": (e,), "units": (e,), "lineup": (e, u), "lineup_weights": (e, u, k)}
    for name, kinds in LINEUP_KINDS.items():
        a = arrays[name]
        if a.dtype.kind not in kinds or a.shape != shapes[name]:
            want = {"iu": "integer", "U": "string", "f": "floating"}[kinds]
            raise ValueError(f"{path}: {name} has dtype {a.dtype} and shape {a.shape}, "
                             f"expected {want} {shapes[name]} (U={u} from unit_names)")
    problems = lineup_problems(arrays["lineup"], arrays["lineup_weights"], arrays["units"],
                               arrays["users"], arrays["matches"], meta["bots"],
                               meta["policies"])  # fmt: skip
    if problems:
        raise ValueError(f"{path}: " + "; ".join(problems))
