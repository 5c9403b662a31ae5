"""Episode replays of the battle arena as rerun ``.rrd`` files, viewable with ``rerun FILE``.

One file per episode, written without a viewer when the episode ends; the episode is buffered
in numpy and sent with one columnar ``send_columns`` call per entity path. Four ways in:

- :class:`EpisodeRecorder`: a hook for a batch someone else steps (training, IRL rollouts):
  ``recorder.after_step(env, batch)`` after every ``env.step`` records arena ``slot``.
- :class:`RecordingParallelEnv`: wraps ``arena.parallel_env()`` and records its episodes.
- :func:`record_episodes`: plays episodes with given policies and writes one file each
  (``python -m replays record`` is its command line).
- Side by side (the IRL tools' expert against inferred): :func:`play_episode` returns a
  buffered episode, and ``write_recording(path, {"expert": a, "inferred": b})`` writes both
  into ONE recording under the top-level paths ``/expert`` and ``/inferred``, with a blueprint
  that shows them in two columns. One file, one recording id: nothing to open together.

Every file has its own recording id, appears under its final name only when complete, and
``enabled=False`` or ``RERUN=off`` turns recording off entirely. Depends on ``arena`` only:
policies reach it as :class:`arena.protocol.Policy` callables.
"""

from replays.blueprint import ENTITY_NAMES, UNIT_NAMES, make_blueprint, paths
from replays.recorder import (
    APPLICATION_ID,
    EpisodeBuffer,
    EpisodeRecorder,
    RecordingParallelEnv,
    play_episode,
    record_episodes,
    recording_enabled,
    write_recording,
)

__all__ = [
    "APPLICATION_ID", "ENTITY_NAMES", "UNIT_NAMES", "EpisodeBuffer", "EpisodeRecorder",
    "RecordingParallelEnv", "make_blueprint", "paths", "play_episode", "record_episodes",
    "recording_enabled", "write_recording",
]
