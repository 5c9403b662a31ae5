"""Demonstrations on disk: players' episodes in one validated ``.npz`` file.

Format ``crlirl.demos`` version 1
---------------------------------
One ``.npz`` archive (``numpy.savez``, no pickled objects: it is loaded with
``allow_pickle=False``) holding exactly these members. E is the number of episodes over all
users, T the padded horizon (longest episode), D the observation length, A the number of
action components, K the number of sub-rewards.

==============  ==============  =========================================================
member          dtype           meaning
==============  ==============  =========================================================
obs             float (E,T,D)   observation each action was chosen on; steps at and past
                                ``lengths[e]`` are padding (write zeros)
actions         integer (E,T,A) MultiDiscrete action of each step, ``0 <= a < action_nvec``;
                or float        for continuous actions (``action_box``), the action taken
subrewards      float (E,T,K)   sub-reward vector phi of each step (e.g. r_dmg, r_heal)
lengths         integer (E,)    valid steps of each episode, ``1 <= lengths[e] <= T``
users           integer (E,)    id of the player of each episode (one of ``user_ids``)
weights         float (E,K)     true reward weights if known (simulated players: a point on
                                the simplex), else a row of NaN (real players)
metadata_json   str (0-d)       a JSON object, below
==============  ==============  =========================================================

All float members must be finite (except the NaN rows of ``weights``). The JSON object has:

* ``schema``: ``"crlirl.demos"`` and ``schema_version``: ``1``;
* ``env_config``: the environment the episodes come from, e.g. ``ArenaConfig.to_dict()``
  plus ``"env": "VectorArena"``; IRL simulates this environment, so it must match the one the
  contextual policy was trained on;
* ``observation_names`` (D strings) and ``subreward_names`` (K strings), in array order;
* ``action_nvec``: A positive integers, the sizes of the action components; for continuous
  actions ``[]`` and ``action_box``: ``{"low": [A floats], "high": [A floats]}`` (optional,
  in both versions; ``actions`` are then finite floats, outside the box where a Gaussian
  policy's sample was: the env clips them);
* ``user_ids``: distinct integers, every id used in ``users``; ``user_names``: as many
  strings (player handles; use ``str(id)`` if there are none);
* ``extra`` (optional): any JSON object (policy, seeds, sub-population labels, ...).

A studio exports its logs by building these arrays per episode (pad to the longest one) and
calling :func:`save_demos` on a :class:`~irl.trajectories.Trajectories`, or by writing the
archive itself with ``numpy.savez``. :func:`load_demos` checks every rule above and raises a
ValueError naming the file and the problem.

Streamed recordings (:mod:`irl.record`) write ``<out>.parts/``, a folder of ``part_*.npz``
files, each a valid demonstrations file of whole matches, until they are merged into
``<out>``; :func:`load_demos` of such a folder reads every part (hidden temporary files of a
write cut short are not parts), checks that they describe the same game and merges them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from arena.atomic import atomic_write
from irl.demos_schema import (
    ARRAY_KINDS,
    LINEUP_KINDS,
    LINEUP_META_KEYS,
    META_KEYS,
    SCHEMA,
    SCHEMA_VERSION,
    check_layout,
    check_lineup,
    check_values,
    parse_meta,
)
from irl.lineup import lineup_problems
from irl.npz import check_npz
from irl.trajectories import Trajectories, consistency_problems

MEMBERS = (*ARRAY_KINDS, "metadata_json")
OPTIONAL_MEMBERS = ("final_obs",)  # (E, D) float: s' after each episode's last valid step
PARTS_SUFFIX = ".parts"  # <out>.parts/: the folder a streamed recording appends to
PART_GLOB = "part_*.npz"  # its parts, each a demonstrations file of whole matches
_SAME_IN_EVERY_PART = ("schema_version", "env_config", "observation_names", "subreward_names",
                       "action_nvec", "action_box", "unit_names", "unit_teams")


def members(version: int) -> tuple[str, ...]:
    """The members a file of schema ``version`` must hold."""
    return (*MEMBERS, *LINEUP_KINDS) if version >= 2 else MEMBERS


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def save_demos(path: str | os.PathLike, traj: Trajectories,
               user_names: dict[int, str] | None = None,
               action_nvec: np.ndarray | None = None) -> Path:
    """Write ``traj`` to ``path`` atomically (temp file in the same directory + os.replace).

    ``traj.metadata`` supplies ``env_config`` and ``action_nvec`` (as written by
    :func:`irl.rollouts.simulate`) unless given here; every other metadata key goes to
    ``extra``. ``user_names`` maps user id -> name (default: ``metadata["user_names"]`` if it
    is such a mapping or, for a loaded file, the list aligned with ``metadata["user_ids"]``;
    else the id as a string). The written file is loaded back and checked before it replaces
    ``path``.
    """
    path = Path(path)
    meta = dict(traj.metadata)
    env_config = meta.pop("env_config", None)
    nvec = meta.pop("action_nvec", None) if action_nvec is None else action_nvec
    box = meta.pop("action_box", None)
    if env_config is None or nvec is None:
        raise ValueError(f"{path}: need env_config and action_nvec (in traj.metadata or given)")
    names = user_names if user_names is not None else meta.pop("user_names", None)
    old_ids = meta.pop("user_ids", None)
    if isinstance(names, list) and isinstance(old_ids, list) and len(names) == len(old_ids):
        names = dict(zip(old_ids, names, strict=True))  # metadata of a loaded file
    ids = [int(u) for u in traj.user_ids()]
    names = names if isinstance(names, dict) else {}
    version = SCHEMA_VERSION if traj.has_lineup else 1
    lineup_meta = {key: meta.pop(key, None) for key in LINEUP_META_KEYS}
    if version >= 2 and any(v is None for v in lineup_meta.values()):
        missing = [k for k, v in lineup_meta.items() if v is None]
        raise ValueError(f"{path}: episodes with a lineup need metadata {missing} "
                         "(irl.lineup: the units' names and teams, the bots and policies)")
    header = {
        "schema": SCHEMA, "schema_version": version, "env_config": env_config,
        "observation_names": list(traj.observation_names),
        "subreward_names": list(traj.subreward_names), "action_nvec": nvec, "user_ids": ids,
        "user_names": [str(names.get(u, names.get(str(u), u))) for u in ids],
        "extra": {**meta.get("extra", {}),
                  **{k: v for k, v in meta.items() if k not in (*META_KEYS, "extra")}},
        **(lineup_meta if version >= 2 else {}),
        **({} if box is None else {"action_box": box}),
    }  # fmt: skip
    try:
        meta_json = json.dumps(_jsonable(header), sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: metadata is not JSON-able: {exc}") from exc
    arrays = {name: getattr(traj, name) for name in ARRAY_KINDS}
    if version >= 2:
        arrays |= {name: getattr(traj, name) for name in LINEUP_KINDS}
    if traj.final_obs is not None:
        arrays["final_obs"] = traj.final_obs
    # load_demos as the check: an unreadable file is never moved into place
    return atomic_write(path, lambda f: np.savez(f, metadata_json=np.array(meta_json), **arrays),
                        check=load_demos)


def _read(path: Path) -> dict[str, np.ndarray]:
    try:
        check_npz(path)
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            want = members(2 if "lineup" in keys else 1)
            missing = [k for k in want if k not in keys]
            if missing:
                raise ValueError(f"{path}: missing member(s) {missing} (has {sorted(keys)})")
            extra = sorted(keys - set(want) - set(OPTIONAL_MEMBERS))
            if extra:
                raise ValueError(f"{path}: unknown member(s) {extra}; expected {list(want)} "
                                 f"and optionally {list(OPTIONAL_MEMBERS)}")
            return {k: z[k] for k in (*want, *OPTIONAL_MEMBERS) if k in keys}
    except FileNotFoundError:
        raise
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a readable demos archive ({exc})") from exc
    except (zipfile.BadZipFile, OSError, EOFError, KeyError, RuntimeError, MemoryError,
            NotImplementedError) as exc:
        raise ValueError(f"{path}: not a readable demos archive, truncated or corrupt "
                         f"({type(exc).__name__}: {exc})") from exc  # fmt: skip


def check_expected(path: str | os.PathLike, meta: dict, expect: dict | None) -> None:
    """Raise ValueError naming ``path`` and every key of ``expect`` (metadata the policy or
    env has) that ``meta`` (a demonstrations file's) differs in."""
    problems = []
    for key, want in (expect or {}).items():
        got = meta.get(key, meta.get("extra", {}).get(key))
        want = _jsonable(want)
        if got != want:
            if isinstance(got, dict) and isinstance(want, dict):
                diff = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
                problems.append(f"{key} differs in {diff}")
            else:
                problems.append(f"{key}: file has {got!r}, expected {want!r}")
    if problems:
        raise ValueError(f"{path}: demos do not match: " + "; ".join(problems))


def load_demos(path: str | os.PathLike, expect: dict[str, Any] | None = None) -> Trajectories:
    """Read and validate a demos file; returns Trajectories whose metadata is the JSON object.

    ``expect`` maps metadata keys (``env_config``, ``subreward_names``,
    ``observation_names``, ...) to what the caller's environment/policy has; any difference
    raises ValueError. Every other problem (truncated archive, missing member, wrong dtype,
    inconsistent shapes, out-of-range lengths or actions, NaN, bad JSON, unknown schema
    version) also raises ValueError naming ``path`` and the problem. ``path`` may be the
    ``<out>.parts/`` folder of a streamed recording (:func:`parts_folder`): its parts are
    merged.
    """
    path = Path(path)
    if path.is_dir():
        return _load_parts(path, expect)
    arrays = _read(path)
    meta = parse_meta(path, arrays.pop("metadata_json"))
    check_layout(path, arrays, meta)
    check_values(path, arrays, meta)
    check_expected(path, meta, expect)
    if meta["schema_version"] >= 2:
        check_lineup(path, arrays, meta)
    try:
        traj = Trajectories(**arrays, subreward_names=tuple(meta["subreward_names"]),
                            observation_names=tuple(meta["observation_names"]),
                            metadata=meta)  # fmt: skip
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    problems = consistency_problems(traj)
    if problems:
        raise ValueError(f"{path}: " + "; ".join(problems))
    return traj


def parts_folder(path: str | os.PathLike) -> Path:
    """Where a streamed recording to ``path`` keeps its parts: ``<path>.parts/``."""
    path = Path(path)
    return path.with_name(path.name + PARTS_SUFFIX)


def _load_parts(folder: Path, expect: dict[str, Any] | None) -> Trajectories:
    """Every part of a streamed recording, each validated, merged into one Trajectories."""
    files = sorted(folder.glob(PART_GLOB))  # ".part_*.tmp" (a write cut short) never matches
    if not files:
        raise ValueError(f"{folder}: a folder without demonstration parts ({PART_GLOB})")
    parts = [load_demos(f, expect) for f in files]
    first = parts[0].metadata
    names: dict[int, str] = {}
    merged: dict[str, dict] = {"bots": {}, "policies": {}}
    for f, part in zip(files, parts, strict=True):
        meta = part.metadata
        differ = [k for k in _SAME_IN_EVERY_PART if meta.get(k) != first.get(k)]
        if differ:
            raise ValueError(f"{f}: {differ} differ from {files[0].name}'s: the parts are not "
                             "of one recording")
        for i, n in zip(meta["user_ids"], meta["user_names"], strict=True):
            if names.setdefault(i, n) != n:
                raise ValueError(f"{f}: user {i} is named {n!r}, another part names it "
                                 f"{names[i]!r}")
        for key, table in merged.items():
            for name, params in meta.get(key, {}).items():
                if table.setdefault(name, params) != params:
                    raise ValueError(f"{f}: {key}[{name!r}] differs between parts")
    ids = sorted(names)
    meta = {**first, "user_ids": ids, "user_names": [names[i] for i in ids]}
    if first["schema_version"] >= 2:
        meta |= merged
    traj = dataclasses.replace(Trajectories.concat(parts), metadata=meta)
    if traj.has_lineup:  # match ids must be distinct across parts too
        problems = lineup_problems(traj.lineup, traj.lineup_weights, traj.units, traj.users,
                                   traj.matches, meta["bots"], meta["policies"])
        if problems:
            raise ValueError(f"{folder}: " + "; ".join(problems))
    return traj


def user_names(traj: Trajectories) -> dict[int, str]:
    """id -> name from a loaded file's metadata (ids as strings when there are none)."""
    ids, names = traj.metadata.get("user_ids"), traj.metadata.get("user_names")
    if isinstance(ids, list) and isinstance(names, list) and len(ids) == len(names):
        return {int(i): str(n) for i, n in zip(ids, names, strict=True)}
    return {int(u): str(u) for u in traj.user_ids()}
