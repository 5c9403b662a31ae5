"""Saving and loading contextual policies as safe, self-describing files.

A file holds a dict of tensors (the policy's state dict) and a JSON string of metadata: the
architecture needed to rebuild the network plus whatever the caller passes (preset name,
observation names, sub-reward names, training steps, ...). Loading uses
``torch.load(weights_only=True)`` only, so a checkpoint can never run code; writes go to a
temporary file in the same directory and are moved into place with ``os.replace`` so a crash
never leaves a half-written checkpoint under the real name.

Every file also stores the sha256 of its tensors (``tensors_sha256``; for a policy the same
digest as :func:`irl.response.policy_sha256`, which response models are keyed on), and every
load recomputes it: a file whose bytes changed on disk is refused as corrupt, naming it,
instead of loading weights that are silently different. Files written before the digest
existed (the shipped ``irl/data/*.pt``) load without the check.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arena.atomic import atomic_write
from arena.protocol import ActionBox
from selfplay.gaussian_policy import GaussianActorCritic
from selfplay.policy import ContextualActorCritic

FORMAT = "crlirl.contextual_policy.v1"
TRAINER_FORMAT = "crlirl.ppo_trainer.v1"
_ARCH_KEYS = ("obs_size", "num_subrewards", "action_nvec", "hidden_sizes")
_GAUSSIAN_KEYS = ("obs_size", "num_subrewards", "action_low", "action_high", "hidden_sizes",
                  "log_std_init")
ActorCritic = ContextualActorCritic | GaussianActorCritic
"""Either network: categorical components or a Gaussian over an action box."""
ACTOR_CRITICS = (ContextualActorCritic, GaussianActorCritic)


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays and tuples so metadata survives a JSON round trip."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return value


def state_sha256(state: dict[str, torch.Tensor]) -> str:
    """sha256 over a state dict: every tensor's name, shape, dtype and bytes, sorted by name
    (the digest of :func:`irl.response.policy_sha256`, computed the same way)."""
    h = hashlib.sha256()
    for name, value in sorted(state.items()):
        arr = value.detach().cpu().contiguous().numpy()
        h.update(f"{name}|{arr.shape}|{arr.dtype}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def tree_sha256(tree: Any) -> str:
    """sha256 over a nested dict/list of tensors, arrays and plain values (a trainer state):
    keys, types, shapes and bytes, in a fixed order."""
    h = hashlib.sha256()

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            h.update(b"{")
            for k in sorted(x, key=str):
                h.update(f"{k!s}:".encode())
                walk(x[k])
            h.update(b"}")
        elif isinstance(x, (list, tuple)):
            h.update(b"[")
            for v in x:
                walk(v)
            h.update(b"]")
        elif isinstance(x, torch.Tensor):
            arr = x.detach().cpu().contiguous()
            h.update(f"T{tuple(arr.shape)}{arr.dtype}|".encode())
            h.update(arr.reshape(-1).view(torch.uint8).numpy().tobytes() if arr.numel() else b"")
        elif isinstance(x, np.ndarray):
            h.update(f"A{x.shape}{x.dtype}|".encode())
            h.update(np.ascontiguousarray(x).tobytes())
        else:
            h.update(f"{type(x).__name__}={x!r};".encode())

    walk(tree)
    return h.hexdigest()


def _atomic_torch_save(path: Path, payload: Any) -> None:
    atomic_write(path, lambda f: torch.save(payload, f))


def _safe_load(path: Path, what: str) -> Any:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file; expected a {what}") from None
    if size == 0:
        raise ValueError(f"{path}: not a readable {what}: file is empty (0 bytes)")
    with path.open("rb") as f:
        head = f.read(4)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # truncated zip, random bytes, pickled code: all unreadable
        if head == b"PK\x03\x04" and _zip_cut_short(path):
            raise ValueError(f"{path}: not a readable {what}: truncated at byte {size} (its "
                             "end is missing); expected the whole file") from exc
        raise ValueError(f"{path}: not a readable {what} ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'no detail'})") from exc


def _zip_cut_short(path: Path) -> bool:
    """A file that starts as a zip (torch's format) but has no zip directory at its end."""
    import zipfile

    return not zipfile.is_zipfile(path)


def _verify(path: Path, what: str, stored: Any, actual: str) -> None:
    """Refuse a file whose tensors do not hash to the digest it stores (None: an older file
    written without one, loaded unchecked)."""
    if stored is None:
        return
    if stored != actual:
        raise ValueError(f"{path}: corrupt {what}: its tensors hash to sha256 {actual[:12]}..., "
                         f"the file records {str(stored)[:12]}...; expected an intact copy "
                         "(re-download or re-train it)")


def save_policy(path: str | os.PathLike, policy: ActorCritic, metadata: dict) -> Path:
    """Write ``policy`` and ``metadata`` to ``path`` atomically; returns the path.

    ``metadata`` must be JSON-able (numpy values are converted); the policy architecture is
    added under ``"architecture"``.
    """
    path = Path(path)
    meta = _jsonable(dict(metadata))
    meta["architecture"] = policy.architecture()
    try:
        meta_json = json.dumps(meta, sort_keys=True)
    except TypeError as exc:
        raise ValueError(f"{path}: metadata is not JSON-able: {exc}") from exc
    state = {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()}
    payload = {"format": FORMAT, "state_dict": state, "metadata_json": meta_json,
               "tensors_sha256": state_sha256(state)}
    # Read back before it replaces anything: a file that does not load is never moved in.
    atomic_write(path, lambda f: torch.save(payload, f), check=lambda p: load_policy(p))
    return path


def _check_expect(path: Path, meta: dict, expect: dict | None) -> None:
    if not expect:
        return
    problems = []
    for key, want in expect.items():
        if key not in meta:
            problems.append(f"{key}: missing from the checkpoint (expected {_jsonable(want)!r})")
        elif meta[key] != _jsonable(want):
            got, exp = meta[key], _jsonable(want)
            detail = ""
            if isinstance(got, list) and isinstance(exp, list):
                extra = [x for x in got if x not in exp]
                missing = [x for x in exp if x not in got]
                detail = f" (extra: {extra}, missing: {missing})" if extra or missing else (
                    " (same entries, different order)" if len(got) == len(exp) else "")  # fmt: skip
            problems.append(f"{key}: checkpoint has {got!r}, expected {exp!r}{detail}")
    if problems:
        raise ValueError(f"{path}: checkpoint does not match: " + "; ".join(problems))


def build_policy(arch: dict[str, Any]) -> ActorCritic:
    """An untrained network of the architecture a checkpoint records: a Gaussian one where
    it names an action box, else categorical."""
    if "action_low" in arch:
        return GaussianActorCritic(**{k: arch[k] for k in _GAUSSIAN_KEYS},
                                   obs_norm=bool(arch.get("obs_norm", False)),
                                   std_from_w=bool(arch.get("std_from_w", False)))
    return ContextualActorCritic(**{k: arch[k] for k in _ARCH_KEYS})


def load_policy(
    path: str | os.PathLike, expect: dict | None = None
) -> tuple[ActorCritic, dict]:
    """Load a policy saved by :func:`save_policy`; returns (policy in eval mode, metadata).

    ``expect`` maps metadata keys (e.g. ``observation_names``, ``subreward_names``) to the
    values the caller's environment has; any difference raises ValueError saying what differs.
    """
    path = Path(path)
    payload = _safe_load(path, "policy checkpoint")
    if not isinstance(payload, dict):
        raise ValueError(f"{path}: expected a dict payload, got {type(payload).__name__}")
    for key in ("format", "state_dict", "metadata_json"):
        if key not in payload:
            raise ValueError(f"{path}: checkpoint is missing the key {key!r}")
    if payload["format"] != FORMAT:
        raise ValueError(f"{path}: unknown checkpoint format {payload['format']!r}")
    state = payload["state_dict"]
    if not isinstance(state, dict) or not all(torch.is_tensor(v) for v in state.values()):
        raise ValueError(f"{path}: corrupt policy checkpoint: state_dict is not a dict of "
                         "tensors")
    _verify(path, "policy checkpoint", payload.get("tensors_sha256"), state_sha256(state))
    try:
        meta = json.loads(payload["metadata_json"])
    except (TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: metadata is not valid JSON ({exc})") from exc
    arch = meta.get("architecture")
    keys = _GAUSSIAN_KEYS if isinstance(arch, dict) and "action_low" in arch else _ARCH_KEYS
    if not isinstance(arch, dict) or any(k not in arch for k in keys):
        raise ValueError(f"{path}: metadata lacks the architecture keys {list(keys)}")
    _check_expect(path, meta, expect)
    try:
        policy = build_policy(arch)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: bad architecture {arch}: {exc}") from exc
    try:
        policy.load_state_dict(payload["state_dict"], strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise ValueError(f"{path}: weights do not fit the architecture: {exc}") from exc
    policy.eval()
    return policy, meta


def save_trainer_state(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Atomically write ``PPOTrainer.state_dict()`` (for checkpoint-and-resume)."""
    path = Path(path)
    _atomic_torch_save(path, {"format": TRAINER_FORMAT, "state": state,
                              "tensors_sha256": tree_sha256(state)})
    return path


def load_trainer_state(path: str | os.PathLike) -> dict[str, Any]:
    """Read a file written by :func:`save_trainer_state` (weights_only), for
    ``PPOTrainer.load_state_dict``."""
    path = Path(path)
    payload = _safe_load(path, "trainer checkpoint")
    if not isinstance(payload, dict) or payload.get("format") != TRAINER_FORMAT:
        raise ValueError(f"{path}: not a trainer checkpoint (format {TRAINER_FORMAT!r} missing)")
    if "state" not in payload:
        raise ValueError(f"{path}: trainer checkpoint is missing the key 'state'")
    _verify(path, "trainer checkpoint", payload.get("tensors_sha256"),
            tree_sha256(payload["state"]))
    return payload["state"]


def to_torch_tree(x: Any) -> Any:
    """Numpy arrays -> tensors, recursively, so trainer state loads with weights_only=True."""
    if isinstance(x, np.ndarray):
        return torch.from_numpy(x.view(np.int64) if x.dtype == np.uint64 else x.copy())
    if isinstance(x, dict):
        return {k: to_torch_tree(v) for k, v in x.items()}
    return x


def to_numpy_tree(x: Any, like: Any) -> Any:
    """Inverse of :func:`to_torch_tree`, using ``like`` (the current state) for dtypes."""
    if isinstance(like, np.ndarray):
        arr = np.asarray(x.numpy() if isinstance(x, torch.Tensor) else x)
        return arr.view(np.uint64) if like.dtype == np.uint64 else arr.astype(like.dtype)
    if isinstance(like, dict):
        return {k: to_numpy_tree(x[k], like[k]) for k in like}
    return x


class ContextualPolicy:
    """pi(a | s, w) from a checkpoint: ``.act(obs, w, mask)`` plus the names it was trained on.

    A thin wrapper so bots and IRL rollouts need not know about torch modules.
    """

    def __init__(self, module: ActorCritic, metadata: dict | None = None):
        self.module = module.eval()
        self.metadata = dict(metadata or {})

    @classmethod
    def load(cls, path: str | os.PathLike, expect: dict | None = None) -> ContextualPolicy:
        return cls(*load_policy(path, expect))

    def save(self, path: str | os.PathLike) -> Path:
        meta = {k: v for k, v in self.metadata.items() if k != "architecture"}
        return save_policy(path, self.module, meta)

    @property
    def action_box(self) -> ActionBox | None:
        """The action box of a Gaussian policy (None: categorical components)."""
        return getattr(self.module, "action_box", None)

    @property
    def observation_names(self) -> list[str] | None:
        return self.metadata.get("observation_names")

    @property
    def subreward_names(self) -> list[str] | None:
        return self.metadata.get("subreward_names")

    def act(
        self,
        obs: np.ndarray,
        w: np.ndarray,
        mask: np.ndarray | None = None,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """Actions (N, A) for observations (N, D) under weights (N, K) or (K,): int64
        components, or floats in the action box of a Gaussian policy."""
        return self.module.act(obs, w, mask, deterministic=deterministic, generator=generator)

    def __call__(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None = None):
        """So a loaded policy can be a trainer's ``opponent`` callable directly."""
        return self.act(obs, w, mask)
