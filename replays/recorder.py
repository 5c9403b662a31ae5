"""Episode replays as rerun ``.rrd`` files: buffer an episode in numpy, write it in one go.

An episode is buffered step by step in an :class:`EpisodeBuffer` (a few array copies per step,
~10 us, no rerun calls), then :func:`write_recording` sends each entity path's whole time series
with one columnar ``send_columns`` call. Entity paths and the layout are in
:mod:`replays.blueprint`.

Files appear only when complete: rerun writes to a hidden ``.NAME.rrd.*.part`` file in the
target directory, which is moved to ``NAME.rrd`` by ``os.replace`` after the stream has been
flushed and disconnected, so a crash never leaves a broken file under a final name (a killed
process leaves its ``.NAME.rrd.PID.*.part`` behind, which the next write into that
directory deletes once that PID has ended).

Memory stays flat over thousands of files: every file has its own short-lived stream (a
recording id is fixed per stream), dropped streams are swept every ``SWEEP_EVERY`` files, and
the embedded blueprint comes from one long-lived blueprint stream (see
``replays.blueprint.save_with_blueprint``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from arena.config import ArenaConfig
from arena.core import VectorArena
from arena.layout import U
from arena.protocol import Policy, StepBatch
from arena.rollout import Rollout
from arena.rules import StepEvents
from arena.state import ArenaState
from arena.trained import arena_for
from replays import background
from replays import blueprint as bp
from replays.buffer import EpisodeBuffer
from replays.writer import APPLICATION_ID, recording_enabled, write_recording

# ------------------------------------------------------------------------------- hooks
DEFAULT_PATTERN = "episode_{episode:05d}_slot{slot}.rrd"


class EpisodeRecorder:
    """Records arena ``slot`` of a batch that someone else steps: call :meth:`after_step`.

    Call ``recorder.after_step(env, batch)`` right after every ``env.step`` (before changing
    the weights for the next episode). Works with and without autoreset: under autoreset the
    episode's last state is read from ``batch.info["final_state"]``. An episode is recorded from its
    first step; a recorder attached mid-episode waits for the next one. Every ``every``-th
    episode of the slot is written, to ``out_dir / pattern.format(**info)`` (info has
    ``episode``, ``slot`` and whatever :meth:`annotate` added). Disabled (``enabled=False``
    or ``RERUN=off``), it does nothing and writes nothing.

    With ``background=True`` (the default) a finished episode is handed to the shared
    :mod:`replays.background` writer and the loop goes on at once: the file appears a few
    milliseconds later, complete (:meth:`wait` blocks until every file is on disk, and
    pending files are finished at exit). ``background=False`` writes before returning.

    Args:
        out_dir: directory of the files (created when the first one is written).
        slot: the arena of the batch to record.
        every: record episodes 0, every, 2 * every, ... of the slot.
        pattern: file name, formatted with the episode's info.
        metadata: properties of every recording, e.g. ``{"policy": checkpoint_metadata}``.
        enabled: False turns recording off.
        application_id: the rerun application id (files with the same one open together).
        background: write finished episodes in the background writer process (see above).
    """

    def __init__(self, out_dir: str | os.PathLike, slot: int = 0, *, every: int = 1,
                 pattern: str = DEFAULT_PATTERN, metadata: Mapping[str, Any] | None = None,
                 enabled: bool = True, application_id: str = APPLICATION_ID,
                 background: bool = True) -> None:
        if every < 1:
            raise ValueError(f"every: expected a positive integer, got {every}")
        self.background = bool(background)
        self.enabled = recording_enabled(enabled)
        self.out_dir = Path(out_dir).absolute()  # files land where the caller meant
        self.slot, self.every, self.pattern = int(slot), int(every), pattern
        self.metadata = dict(metadata or {})
        self.application_id = application_id
        self.episodes_seen = 0  # episodes of the slot that ended, recorded or not
        self.paths: list[Path] = []  # every file written or, in the background, being written
        self._buf: EpisodeBuffer | None = None
        self._active = False
        self._pending: dict[str, Any] = {}

    def wait(self) -> None:
        """Block until every file of this process's background writer is on disk (raises a
        failed write as :class:`replays.background.RecordingError`)."""
        background.wait()

    def close(self) -> None:
        """Finish writing (see :meth:`wait`); recording may go on afterwards."""
        self.wait()

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def annotate(self, **info: Any) -> None:
        """Add properties (e.g. ``seed=3``) to the episode in progress, or to the next one."""
        if self._active and self._buf is not None:
            self._buf.info.update(info)
        else:
            self._pending.update(info)

    def begin(self, **info: Any) -> None:
        """The env was just reset: drop any unfinished episode; ``info`` is for the next one."""
        self._active = False
        self._pending = dict(info)

    def after_step(self, env: VectorArena, batch: StepBatch) -> Path | None:
        """Record the step ``env`` just took; returns a path when one is written."""
        if not self.enabled:
            return None
        a, rows = self.slot, slice(U * self.slot, U * self.slot + U)
        reset = bool(batch.episode_start[U * a])
        state = batch.info["final_state"] if reset else env.state
        ended = reset or int(state.t[a]) >= env.config.max_steps
        return self.record_step(env.config, state, batch.info["events"], batch.subrewards[rows],
                                batch.rewards[rows], env.weights[rows], ended)

    def record_step(self, config: ArenaConfig, state: ArenaState, events: StepEvents | None,
                    subrewards: np.ndarray, rewards: np.ndarray, weights: np.ndarray,
                    ended: bool) -> Path | None:
        """The adapter-neutral core of :meth:`after_step` (the PettingZoo wrapper uses it)."""
        if not self.enabled:
            return None
        a = self.slot
        if int(state.t[a]) == 1:  # a new episode (a reset mid-episode drops the old one)
            self._active = self.episodes_seen % self.every == 0
            if self._active:
                if self._buf is None or self._buf.config is not config:
                    self._buf = EpisodeBuffer(config)
                info = {"episode": self.episodes_seen, "slot": a, **self.metadata,
                        **self._pending}
                self._buf.clear(info)
            self._pending = {}
        if self._active:
            self._buf.add(state, a, events, subrewards, rewards, weights)
        if not ended:
            return None
        path = None
        if self._active:
            target = self.out_dir / self.pattern.format(**self._buf.info)
            if self.background:  # submit copies the episode: the buffer is free again
                path = background.submit(target, self._buf,
                                         {"application_id": self.application_id})
            else:
                path = write_recording(target, self._buf, application_id=self.application_id)
            if path is not None:
                self.paths.append(path)
        self._active = False
        self.episodes_seen += 1
        return path


class RecordingParallelEnv:
    """The PettingZoo parallel arena env, recording every ``every``-th episode to ``out_dir``.

    Behaves exactly like the wrapped env (attributes pass through); the episode is written
    when ``env.agents`` becomes empty, in the background unless ``background=False`` (see
    :class:`EpisodeRecorder`; ``close`` waits for the files). The seed given to ``reset``
    goes into the recording.
    """

    def __init__(self, env: Any, out_dir: str | os.PathLike, *, every: int = 1,
                 pattern: str = "episode_{episode:05d}.rrd",
                 metadata: Mapping[str, Any] | None = None, enabled: bool = True,
                 application_id: str = APPLICATION_ID, background: bool = True) -> None:
        self.env = env
        self.recorder = EpisodeRecorder(out_dir, 0, every=every, pattern=pattern,
                                        metadata=metadata, enabled=enabled,
                                        application_id=application_id, background=background)

    def close(self) -> None:
        """Finish writing the recordings, then close the wrapped env."""
        self.recorder.close()
        self.env.close()

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def paths(self) -> list[Path]:
        return self.recorder.paths

    def reset(self, seed: int | None = None, options: dict | None = None):
        out = self.env.reset(seed=seed, options=options)
        if self.recorder.enabled:
            self.recorder.begin(seed=seed)
        return out

    def step(self, actions: dict[str, Any]):
        out = self.env.step(actions)
        rewards, infos, rec = out[1], out[4], self.recorder
        if rec.enabled:
            core, names = self.env.core, list(self.env.possible_agents)
            sub = np.zeros((U, len(core.subreward_names)), np.float32)
            rew = np.zeros(U, np.float32)
            for agent, info in infos.items():
                i = names.index(agent)
                sub[i], rew[i] = info["subrewards"], rewards[agent]
            rec.record_step(core.config, core.state, core.last_events, sub, rew, core.weights,
                            ended=not self.env.agents)
        return out


# ------------------------------------------------------------------------------- playing
PolicyByUnit = Policy | Sequence[Policy] | Mapping[int | str, Policy]
"""One policy for every unit, one per unit (6), or ``{unit index or name: policy}``."""


def policy_groups(policy_by_unit: PolicyByUnit, others: Policy | None = None
                  ) -> list[tuple[np.ndarray, Policy]]:
    """``(rows, policy)`` per distinct policy, so each is called once per step.

    A mapping names some units; ``others`` plays the rest (a ValueError names the units left
    without a policy when it is None).
    """
    if callable(policy_by_unit):
        per_unit: list[Policy | None] = [policy_by_unit] * U
    elif isinstance(policy_by_unit, Mapping):
        per_unit = [others] * U
        for key, pol in policy_by_unit.items():
            per_unit[bp.UNIT_NAMES.index(key) if isinstance(key, str) else int(key)] = pol
        missing = [bp.UNIT_NAMES[u] for u, pol in enumerate(per_unit) if pol is None]
        if missing:
            raise ValueError(f"units {missing} have no policy: name them or give others=")
    else:
        per_unit = list(policy_by_unit)
        if len(per_unit) != U:
            raise ValueError(f"policy_by_unit: expected {U} policies, got {len(per_unit)}")
    groups: dict[int, tuple[Policy, list[int]]] = {}
    for u, pol in enumerate(per_unit):
        groups.setdefault(id(pol), (pol, []))[1].append(u)
    return [(np.array(rows), pol) for pol, rows in groups.values()]


def play_episode(policy_by_unit: PolicyByUnit, config: ArenaConfig | None = None,
                 seed: int = 0, weights: np.ndarray | None = None,
                 info: Mapping[str, Any] | None = None, others: Policy | None = None
                 ) -> EpisodeBuffer:
    """Play one episode in a fresh one-arena batch and return it buffered (nothing written).

    ``policy_by_unit``: one policy for all units, a list of 6, or ``{unit: policy}`` with
    ``others`` on the remaining units; policies are :class:`arena.protocol.Policy` callables.
    ``weights``: (K,) or (6, K) reward weights (uniform if None), handed to the policies.
    ``config`` None: the arena the trained policies among them were trained in (their
    checkpoints' ``arena_config``), else the default game; a policy trained on other
    sub-rewards than ``config``'s is refused (ValueError naming both).
    Buffers from here go to :func:`write_recording`, alone or side by side.
    """
    groups = policy_groups(policy_by_unit, others)
    config = arena_for([pol for _, pol in groups], config)
    env = VectorArena(1, config, seed=seed, weights=weights, autoreset=False)
    buf = EpisodeBuffer(env.config, {"seed": seed, **(info or {})})
    rollout = Rollout(env, groups)
    rollout.reset(seed)
    for step in rollout.play(steps=env.config.max_steps):
        b = step.batch
        buf.add(env.state, 0, b.info["events"], b.subrewards, b.rewards, env.weights)
    return buf


def record_episodes(policy_by_unit: PolicyByUnit, config: ArenaConfig | None = None,
                    seeds: Any = (0,), out_dir: str | os.PathLike = "runs/replays",
                    metadata: Mapping[str, Any] | None = None,
                    weights: np.ndarray | None = None,
                    pattern: str = "episode_{episode:04d}_seed{seed}.rrd",
                    enabled: bool = True, others: Policy | None = None) -> list[Path]:
    """Play one episode per seed with the given policies and write one ``.rrd`` each.

    E.g. ``record_episodes({0: learner}, seeds=range(3), weights=[0.8, 0.2],
    metadata={"policy": meta}, others=HeuristicBot())``: the learner on unit 0, heuristic
    bots on the others. ``config`` as for :func:`play_episode` (None: the trained policies'
    own arena).
    Returns the paths written (none when disabled, and then nothing is played).
    """
    if not recording_enabled(enabled):
        return []
    out = []
    for episode, seed in enumerate(seeds):
        info = {"episode": episode, **(metadata or {})}
        buf = play_episode(policy_by_unit, config, int(seed), weights, info, others)
        out.append(write_recording(Path(out_dir) / pattern.format(**buf.info), buf))
    return out
