"""Demonstrations as Minari datasets (Farama's standard for offline RL data), both ways.

:func:`export_minari` writes a recorded or simulated population (a
:class:`~irl.trajectories.Trajectories` or a demonstrations file) as a local Minari dataset;
:func:`load_minari` reads a Minari dataset of an env we support back as Trajectories, ready
for :func:`irl.demos.save_demos` or :func:`irl.infer_weights`. Minari is an optional extra
(``pip install 'crlirl[minari]'``): it is imported inside these functions only. Datasets are
written in Minari's ``arrow`` format (pyarrow already comes with rerun-sdk) and read in any
format the installed Minari reads; nothing is ever downloaded.

Field mapping (episode e of L = ``lengths[e]`` steps; Minari's convention: L+1 observations
and infos rows, L of everything else; row 0 of ``infos`` belongs to the reset):

==========================  ==================================================================
Minari                      Trajectories / demonstrations file
==========================  ==================================================================
``observations`` (L+1, D)   ``obs[e, :L]``, then ``final_obs[e]`` (s' of the last step; where
                            it was not recorded, ``obs[e, L-1]`` again and episode metadata
                            ``final_obs: false``). Space: ``Box(-inf, inf, (D,), float32)``
``actions`` (L, A)          ``actions[e, :L]``; space ``MultiDiscrete(action_nvec)`` int64
                            (on import a ``Discrete(n)`` space reads as A=1, nvec ``[n]``)
``infos["phi"]`` (L+1, K)   row 0 zeros, row t+1 = ``subrewards[e, t]``: the sub-reward vector
                            phi of step t, float32 (import: ``phi_key``; without it: refused)
``rewards`` (L,)            ``phi . w`` in float64 with w = ``reward_weights`` if given, else
                            the episode's true ``weights[e]``; 0 where w is unknown (real
                            players). Informative only: import reads phi, never rewards
``terminations`` (L,)       last step True, unless the episode lasted ``env_config``'s
``truncations`` (L,)        ``max_steps``: then it was cut by the time limit (truncated)
episode metadata ``user``   ``users[e]`` (an int; a foreign dataset's string handles get ids
                            0, 1, ... in order of appearance); ``user_name``: its name
``weights``                 ``weights[e]`` (true w, K floats) or null where unknown
``reward_weights``          the w ``rewards`` were computed with, or null (rewards are 0)
``match``, ``unit``         ``matches[e]``, ``units[e]`` (index in ``unit_names``);
``unit_name``               ``unit_names[units[e]]``; absent for files without a lineup
``lineup``                  ``lineup[e]``: U tokens ``player:<id>`` / ``bot:<name>`` /
``lineup_weights``          ``policy:<sha256>`` / ``unknown``; their w (U x K, null for NaN)
``final_obs``               whether the last observation is the recorded s'
dataset metadata            ``{"schema": "crlirl.minari", "schema_version": 1, env_config,
``crlirl``                  observation_names, subreward_names, action_nvec, user_ids,
                            user_names, unit_names, unit_teams, bots, policies, extra}``: the
                            demonstrations file's header (irl.demos); ``extra`` keeps every
                            other metadata key
==========================  ==================================================================

A dataset made elsewhere (no ``crlirl`` header) is read with ``env=`` a batched env of ours
(``VectorArena``, ``VectorNavigation``, the MO-Gymnasium adapter) that supplies env_config,
action_nvec and the observation and sub-reward names; its episodes need the player id in
their metadata (``user_key``) and phi in their infos (``phi_key``; MO-Gymnasium's
``LinearReward`` wrapper writes it as ``vector_reward``).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from irl.demos import load_demos
from irl.demos import user_names as file_user_names
from irl.lineup import lineup_problems
from irl.trajectories import Trajectories

__all__ = ["SCHEMA", "export_minari", "load_minari", "minari_root"]

SCHEMA = "crlirl.minari"
SCHEMA_VERSION = 1
PHI_KEY = "phi"
_EXTRA_HINT = "pip install 'crlirl[minari]'"
_HEADER_KEYS = ("env_config", "action_nvec", "user_ids", "user_names", "unit_names",
                "unit_teams", "bots", "policies")  # fmt: skip
_FILE_KEYS = ("schema", "schema_version", "observation_names", "subreward_names", "extra")


def _minari() -> Any:
    try:
        import minari
    except ImportError as exc:
        raise ImportError(f"Minari datasets need the optional minari extra: {_EXTRA_HINT} "
                          f"({exc})") from exc
    return minari


def minari_root(root: str | os.PathLike | None = None) -> Path:
    """Where local datasets live: ``root`` if given, else Minari's own rule
    (``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``)."""
    if root is not None:
        return Path(root)
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


@contextlib.contextmanager
def _datasets_path(path: Path) -> Iterator[None]:
    """Minari finds its root in the environment at call time; point it at ``path`` for the
    duration (not thread-safe, like any change of os.environ)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        os.environ.pop("MINARI_DATASETS_PATH", None)
        if old is not None:
            os.environ["MINARI_DATASETS_PATH"] = old


def _plain(x: Any) -> Any:
    """JSON-able copy: numpy scalars and arrays to Python, NaN to None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in (x.tolist() if isinstance(x, np.ndarray) else x)]
    if isinstance(x, np.generic):
        x = x.item()
    return None if isinstance(x, float) and math.isnan(x) else x


def _names(traj: Trajectories, given: dict[int, str] | None) -> dict[int, str]:
    names = given if given is not None else traj.metadata.get("user_names")
    if isinstance(names, dict):
        names = {int(k): str(v) for k, v in names.items()}
        return {int(u): names.get(int(u), str(int(u))) for u in traj.user_ids()}
    return file_user_names(traj)  # a loaded file's lists, else the ids as strings


def _header(traj: Trajectories, names: dict[int, str]) -> dict[str, Any]:
    meta = dict(traj.metadata)
    for key in ("env_config", "action_nvec"):
        if meta.get(key) is None:
            raise ValueError(f"export_minari: the demonstrations need metadata {key!r} (as "
                             "irl.rollouts.simulate and irl.demos.load_demos give)")
    ids = [int(u) for u in traj.user_ids()]
    header = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
              "env_config": meta["env_config"], "action_nvec": meta["action_nvec"],
              "observation_names": list(traj.observation_names),
              "subreward_names": list(traj.subreward_names), "user_ids": ids,
              "user_names": [names[u] for u in ids]}  # fmt: skip
    if traj.has_lineup:
        lineup = ("unit_names", "unit_teams", "bots", "policies")
        missing = [key for key in lineup if meta.get(key) is None]
        if missing:
            raise ValueError(f"export_minari: episodes with a lineup need metadata {missing}")
        header |= {key: meta[key] for key in lineup}
    rest = {k: v for k, v in meta.items() if k not in (*_HEADER_KEYS, *_FILE_KEYS)}
    header["extra"] = {**meta.get("extra", {}), **rest}
    return _plain(header)


def _episode_metadata(traj: Trajectories, e: int, names: dict[int, str],
                      reward_w: np.ndarray | None, header: dict[str, Any]) -> dict[str, Any]:
    user = int(traj.users[e])
    out: dict[str, Any] = {"user": user, "user_name": names[user],
                           "weights": None if np.isnan(traj.weights[e]).any()
                           else _plain(traj.weights[e]),
                           "reward_weights": _plain(reward_w),
                           "final_obs": traj.final_obs is not None}  # fmt: skip
    if traj.has_lineup:
        unit = int(traj.units[e])
        out |= {"match": int(traj.matches[e]), "unit": unit,
                "unit_name": header["unit_names"][unit], "lineup": _plain(traj.lineup[e]),
                "lineup_weights": _plain(traj.lineup_weights[e])}  # fmt: skip
    return out


def export_minari(data: Trajectories | str | os.PathLike, dataset_id: str, *,
                  root: str | os.PathLike | None = None,
                  reward_weights: np.ndarray | None = None,
                  user_names: dict[int, str] | None = None, author: str | None = None,
                  author_email: str | None = None, code_permalink: str | None = None,
                  description: str | None = None) -> Path:
    """Write ``data`` (Trajectories, or the path of a demonstrations file, validated by
    :func:`irl.demos.load_demos`) as the local Minari dataset ``dataset_id``
    (``(namespace/)name-v<N>``) under :func:`minari_root` ``(root)``; returns its directory
    (``root/dataset_id``; ``minari.load_dataset(dataset_id)`` finds it with
    ``MINARI_DATASETS_PATH=root``).

    Fields as in the module's table. ``reward_weights`` (K,) sets the scalar ``rewards`` of
    every episode (default: each episode's own true w, 0 where unknown). The dataset is built
    in a hidden temporary directory of the root and moved into place whole, so a crash never
    leaves a half-written dataset under its id; an existing id is refused (ValueError).
    """
    minari = _minari()
    from minari.data_collector import EpisodeBuffer
    from minari.dataset.minari_dataset import parse_dataset_id

    traj = data if isinstance(data, Trajectories) else load_demos(data)
    namespace = parse_dataset_id(dataset_id)[0]  # ValueError for a malformed id
    base = minari_root(root)
    target = base / dataset_id
    if target.exists():
        raise ValueError(f"export_minari: {target} exists: the Minari dataset {dataset_id!r} "
                         "is already there (Minari datasets are never overwritten)")
    k = len(traj.subreward_names)
    rw = None if reward_weights is None else np.asarray(reward_weights, np.float64)
    if rw is not None and rw.shape != (k,):
        raise ValueError(f"export_minari: reward_weights must have shape ({k},), got {rw.shape}")
    names = _names(traj, user_names)
    header = _header(traj, names)
    nvec = np.asarray(header["action_nvec"], np.int64)
    max_steps = header["env_config"].get("max_steps")
    obs_space = gym.spaces.Box(-np.inf, np.inf, (traj.obs.shape[2],), np.float32)
    act_space = gym.spaces.MultiDiscrete(nvec, dtype=np.int64)
    buffers, metas = [], []
    for e in range(traj.num_episodes):
        n = int(traj.lengths[e])
        last = traj.obs[e, n - 1] if traj.final_obs is None else traj.final_obs[e]
        phi = traj.subrewards[e, :n]
        w = rw if rw is not None else (None if np.isnan(traj.weights[e]).any()
                                       else traj.weights[e])  # fmt: skip
        end = np.zeros(n, bool)
        end[-1] = True
        cut = max_steps is not None and n >= int(max_steps)
        buffers.append(EpisodeBuffer(
            id=e, observations=np.concatenate([traj.obs[e, :n], last[None]]),
            actions=traj.actions[e, :n],
            rewards=np.zeros(n) if w is None else phi.astype(np.float64) @ w,
            terminations=end & (not cut), truncations=end & cut,
            infos={PHI_KEY: np.concatenate([np.zeros((1, k), np.float32), phi])}))
        metas.append(_episode_metadata(traj, e, names, w, header))
    base.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".crlirl-export-", dir=base))  # hidden: Minari skips it
    try:
        with _datasets_path(tmp), warnings.catch_warnings():
            # By design there is no Gymnasium env spec: the header's env_config names the env.
            warnings.filterwarnings("ignore", message=r"(`eval_env` is set to|env_spec is) None")
            ds = minari.create_dataset_from_buffers(
                dataset_id, buffers, observation_space=obs_space, action_space=act_space,
                algorithm_name="crlirl.irl.minari_io.export_minari", author=author,
                author_email=author_email, code_permalink=code_permalink,
                description=description or "crlirl demonstrations: phi in infos['phi'], "
                "the player in each episode's metadata", data_format="arrow")  # fmt: skip
            ds.storage.update_metadata({"crlirl": header})
            ds.storage.update_episode_metadata(metas, range(len(metas)))
        parts = namespace.split("/") if namespace else []
        for ns in ("/".join(parts[: i + 1]) for i in range(len(parts))):  # Minari's markers
            (base / ns).mkdir(parents=True, exist_ok=True)
            marker = tmp / ns / "namespace_metadata.json"
            if marker.exists() and not (base / ns / marker.name).exists():
                os.replace(marker, base / ns / marker.name)
        os.rename(tmp / dataset_id, target)  # one step: the dataset appears whole
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _open(dataset: Any, root: str | os.PathLike | None) -> Any:
    """A MinariDataset from an id (under the root), a directory, or the dataset itself."""
    minari = _minari()
    if isinstance(dataset, minari.MinariDataset):
        return dataset
    if isinstance(dataset, str):
        path = minari_root(root) / dataset
    elif isinstance(dataset, os.PathLike):
        path = Path(dataset)
    else:
        raise TypeError(f"load_minari: expected a dataset id, a directory or a "
                        f"MinariDataset, got {type(dataset).__name__}")
    data = path / "data" if (path / "data").is_dir() else path
    if not (data / "metadata.json").exists():
        raise FileNotFoundError(f"load_minari: no Minari dataset at {path} (no "
                                "data/metadata.json; nothing is downloaded)")
    return minari.MinariDataset(data)


def _env_header(env: Any) -> dict[str, Any]:
    return _plain({"env_config": env.config_dict(), "action_nvec": env.action_nvec,
                   "observation_names": list(env.observation_names),
                   "subreward_names": list(env.subreward_names)})  # fmt: skip


def _nan(x: Any) -> Any:
    return [_nan(v) for v in x] if isinstance(x, list) else np.nan if x is None else x


def _float(x: Any, shape: tuple[int, ...]) -> np.ndarray:
    """JSON numbers (None for NaN) as a float64 array of ``shape``; None: all NaN."""
    return np.full(shape, np.nan) if x is None else np.array(_nan(x), np.float64).reshape(shape)


def load_minari(dataset: Any, *, root: str | os.PathLike | None = None, env: Any = None,
                phi_key: str = PHI_KEY, user_key: str = "user") -> Trajectories:
    """Read a Minari dataset as Trajectories (fields as in the module's table).

    ``dataset`` is a dataset id (a ``str``, looked up under :func:`minari_root` ``(root)``),
    a directory (``Path``) or a ``minari.MinariDataset``. ``env`` (a batched env of ours)
    supplies the header of a dataset that has no ``crlirl`` metadata, and for one that has,
    must agree with it. Refused with ValueError naming the problem: no phi in the infos (the
    sub-rewards IRL needs), no player id in an episode's metadata, an observation space that
    is not a flat Box, an action space that is neither MultiDiscrete nor Discrete, or names
    and sizes that disagree with the data.
    """
    ds = _open(dataset, root)
    where = f"Minari dataset {ds.spec.dataset_id!r}"
    header = ds.storage.metadata.get("crlirl")
    if header is None and env is None:
        raise ValueError(f"{where}: it has no 'crlirl' metadata (env_config, action_nvec, "
                         "observation and sub-reward names): pass env=, the env it was "
                         "recorded in")
    if header is not None and env is not None:
        want = _env_header(env)
        diff = [k for k, v in want.items() if header.get(k) != v]
        if diff:
            raise ValueError(f"{where}: its metadata differs from env's in {diff}")
    header = dict(header if header is not None else _env_header(env))
    obs_space, act_space = ds.observation_space, ds.action_space
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"{where}: observation space {obs_space} is not a flat Box")
    if isinstance(act_space, gym.spaces.Discrete):
        nvec = [int(act_space.n)]
    elif isinstance(act_space, gym.spaces.MultiDiscrete) and act_space.nvec.ndim == 1:
        nvec = [int(n) for n in act_space.nvec]
    else:
        raise ValueError(f"{where}: action space {act_space} is neither MultiDiscrete nor "
                         "Discrete")
    if [int(n) for n in header["action_nvec"]] != nvec:
        raise ValueError(f"{where}: action space {nvec} differs from action_nvec "
                         f"{header['action_nvec']}")
    k, d = len(header["subreward_names"]), len(header["observation_names"])
    if obs_space.shape[0] != d:
        raise ValueError(f"{where}: observations of length {obs_space.shape[0]} for "
                         f"{d} observation_names")
    eps = list(ds.iterate_episodes())
    metas = list(ds.storage.get_episode_metadata([int(i) for i in ds.episode_indices]))
    rows: list[dict[str, Any]] = []
    handles: dict[Any, int] = {}
    for i, (ep, meta) in enumerate(zip(eps, metas, strict=True)):
        n = len(ep.rewards)
        if phi_key not in ep.infos:
            raise ValueError(f"{where}: episode {i}'s infos have no {phi_key!r}, the sub-reward "
                             f"vector phi of each step that IRL needs (infos keys: "
                             f"{sorted(ep.infos)}); name it with phi_key=")
        phi = np.asarray(ep.infos[phi_key], np.float32)
        phi = phi[1:] if len(phi) == n + 1 else phi  # Minari's infos row 0 is the reset's
        if phi.shape != (n, k):
            raise ValueError(f"{where}: episode {i}'s infos[{phi_key!r}] has shape "
                             f"{phi.shape}, expected ({n}, {k}) or ({n + 1}, {k})")
        if user_key not in meta:
            raise ValueError(f"{where}: episode {i}'s metadata has no {user_key!r} (the "
                             f"player id; it has {sorted(meta)})")
        user = meta[user_key]
        if not isinstance(user, (int, np.integer)):
            user = handles.setdefault(str(user), len(handles))
        obs = np.asarray(ep.observations, np.float32)
        if obs.shape != (n + 1, d):
            raise ValueError(f"{where}: episode {i} has observations of shape {obs.shape}, "
                             f"expected ({n + 1}, {d}): one per step and the last s'")
        acts = np.asarray(ep.actions, np.int64).reshape(n, len(nvec))
        rows.append({"obs": obs, "actions": acts,
                     "phi": phi, "user": int(user), "meta": meta})  # fmt: skip
    return _trajectories(rows, header, handles, ds, where)


def _trajectories(rows: list[dict[str, Any]], header: dict[str, Any],
                  handles: dict[Any, int], ds: Any, where: str) -> Trajectories:
    """Pad the episodes to the longest one and attach the header (and lineup if any)."""
    e, k = len(rows), len(header["subreward_names"])
    if not e:
        raise ValueError(f"{where}: holds no episodes")
    lengths = np.array([len(r["phi"]) for r in rows], np.int64)
    t, d, a = int(lengths.max()), rows[0]["obs"].shape[1], rows[0]["actions"].shape[1]
    obs, acts = np.zeros((e, t, d), np.float32), np.zeros((e, t, a), np.int64)
    phi = np.zeros((e, t, k), np.float32)
    for i, (r, n) in enumerate(zip(rows, lengths, strict=True)):
        obs[i, :n], acts[i, :n], phi[i, :n] = r["obs"][:n], r["actions"], r["phi"]
    final = np.stack([r["obs"][n] for r, n in zip(rows, lengths, strict=True)])
    users = np.array([r["user"] for r in rows], np.int64)
    ids = sorted(set(users.tolist()))
    names = dict(zip(header.get("user_ids", []), header.get("user_names", []), strict=True))
    names |= {v: str(h) for h, v in handles.items()}
    names |= {r["user"]: str(r["meta"]["user_name"]) for r in rows
              if r["user"] not in names and "user_name" in r["meta"]}  # fmt: skip
    meta = {key: header[key] for key in ("env_config", "action_nvec") if key in header}
    meta |= {"user_ids": ids, "user_names": [names.get(u, str(u)) for u in ids],
             "extra": {**header.get("extra", {}),
                       "minari": {"dataset_id": ds.spec.dataset_id,
                                  "minari_version": ds.spec.minari_version}}}  # fmt: skip
    lineup: dict[str, Any] = {}
    lineup_meta = ("unit_names", "unit_teams", "bots", "policies")
    if all(header.get(key) is not None for key in lineup_meta) and all(
            "lineup" in r["meta"] for r in rows):  # fmt: skip
        u = len(header["unit_names"])
        lineup = {"matches": np.array([r["meta"]["match"] for r in rows], np.int64),
                  "units": np.array([r["meta"]["unit"] for r in rows], np.int64),
                  "lineup": np.array([r["meta"]["lineup"] for r in rows], str).reshape(e, u),
                  "lineup_weights": np.stack([_float(r["meta"].get("lineup_weights"), (u, k))
                                              for r in rows])}  # fmt: skip
        meta |= {key: header[key] for key in lineup_meta}
    try:
        traj = Trajectories(
            obs=obs, actions=acts, subrewards=phi, lengths=lengths, users=users,
            weights=np.stack([_float(r["meta"].get("weights"), (k,)) for r in rows]),
            subreward_names=tuple(header["subreward_names"]), metadata=meta,
            observation_names=tuple(header["observation_names"]),
            final_obs=final if all(r["meta"].get("final_obs", True) for r in rows) else None,
            **lineup)  # fmt: skip
    except ValueError as exc:  # e.g. weights off the simplex in the episode metadata
        raise ValueError(f"{where}: {exc}") from exc
    if lineup:
        problems = lineup_problems(traj.lineup, traj.lineup_weights, traj.units, traj.users,
                                   traj.matches, header["bots"], header["policies"])
        if problems:
            raise ValueError(f"{where}: " + "; ".join(problems))
    return traj
