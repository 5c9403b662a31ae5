"""Time-series replays of any batched env: sub-rewards, reward, weights and actions per step.

The arena's recorder draws units, bullets and the statue; an env nobody here wrote (an
MO-Gymnasium one behind :class:`arena.mo_gymnasium_env.MOGymnasiumBatch`, or the navigation
task) has nothing the toolkit knows how to draw, but its time series are the same: every
step's sub-reward vector phi, the scalar reward w . phi, the weights and the action. This
plays one episode of row ``row`` and writes them to a ``.rrd`` (one entity per episode
label, so several weight vectors sit side by side in rerun's plots)::

    from replays.series import play_series, write_series
    ep = play_series(MOGymnasiumBatch("deep-sea-treasure-v0", 1), policy.act, [0.8, 0.2])
    write_series("runs/dst.rrd", {"w0=0.8": ep})

Policies reach it as callables ``(obs, w, mask) -> actions``; the write is atomic.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from arena.protocol import BatchedEnv, Policy
from arena.rollout import Rollout
from replays.writer import recording_enabled, write_atomically


@dataclass(frozen=True)
class SeriesEpisode:
    """One episode of one row, step by step."""

    subrewards: np.ndarray  # (T, K) phi of every step
    rewards: np.ndarray  # (T,) w . phi
    actions: np.ndarray  # (T, A) the row's actions
    weights: np.ndarray  # (K,) the w the episode was played under
    subreward_names: tuple[str, ...]


def play_series(env: BatchedEnv, policy: Policy, weights: Sequence[float] | np.ndarray,
                seed: int = 0, row: int = 0, max_steps: int = 100_000) -> SeriesEpisode:
    """Play until row ``row``'s first episode ends (every row under ``weights``)."""
    k = len(env.subreward_names)
    w = np.asarray(weights, np.float64)
    if w.shape != (k,):
        raise ValueError(f"weights: expected {k} values (one per sub-reward "
                         f"{list(env.subreward_names)}), got shape {w.shape}")
    if not 0 <= row < env.num_agents:
        raise ValueError(f"row: expected an index in [0, {env.num_agents}), got {row}")
    env.set_weights(np.broadcast_to(w, (env.num_agents, k)))
    roll = Rollout(env, [(np.arange(env.num_agents), policy)])
    roll.reset(seed)
    phi, rew, act = [], [], []
    for _ in range(max_steps):
        step = roll.step()
        b = step.batch
        if b.active[row]:
            phi.append(b.subrewards[row].astype(np.float64))
            rew.append(float(b.rewards[row]))
            act.append(step.actions[row])
        if b.terminated[row] or b.truncated[row]:
            break
    else:
        raise RuntimeError(f"row {row}'s episode did not end within {max_steps} steps")
    return SeriesEpisode(np.array(phi).reshape(-1, k), np.array(rew), np.array(act),
                         w.copy(), tuple(env.subreward_names))


def write_series(path: str | os.PathLike, episodes: Mapping[str, SeriesEpisode],
                 name: str | None = None) -> Path | None:
    """One ``.rrd`` with every episode's series under ``/{label}``; None under RERUN=off."""
    if not recording_enabled():
        return None
    if not episodes:
        raise ValueError("write_series: no episodes to write")
    path = Path(path)

    def fill(rec: rr.RecordingStream, tmp: str) -> None:
        rec.save(tmp)
        rec.send_recording_name(name or path.stem)
        for label, ep in episodes.items():
            _send(rec, label, ep)

    return write_atomically(path, fill)


def _send(rec: rr.RecordingStream, label: str, ep: SeriesEpisode) -> None:
    index = [rr.TimeColumn("step", sequence=np.arange(len(ep.rewards)))]
    for j, n in enumerate(ep.subreward_names):
        rec.send_columns(f"{label}/subrewards/{n}", index,
                         rr.Scalars.columns(scalars=ep.subrewards[:, j]))
        rec.log(f"{label}/weights/{n}", rr.Scalars(float(ep.weights[j])), static=True)
    rec.send_columns(f"{label}/reward", index, rr.Scalars.columns(scalars=ep.rewards))
    for j in range(ep.actions.shape[1] if ep.actions.ndim == 2 else 0):
        rec.send_columns(f"{label}/actions/{j}", index,
                         rr.Scalars.columns(scalars=ep.actions[:, j].astype(float)))
