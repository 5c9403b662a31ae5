"""Writing one recording: an episode (or several side by side) into one ``.rrd`` file.

The file is written headless with rerun's columnar API into an unnamed file in the target
folder (Linux ``O_TMPFILE``: it has no name until complete, and a writer killed even by
SIGKILL leaves nothing behind) and linked in under its final name when complete, so a reader
never sees half a file. Where unnamed files are not available it goes to a hidden temporary
``.NAME.PID.XXXX.part`` beside its final name instead, and the next write into the folder
deletes those whose writer has died. Used in-process by :mod:`replays.recorder` and by the
background writer process.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path

import rerun as rr

from arena.atomic import create_temp
from replays import blueprint as bp
from replays.buffer import EpisodeBuffer

try:  # a sweep that frees the native threads of dropped streams (rr.init calls it too)
    from rerun_bindings import flush_and_cleanup_orphaned_recordings as _sweep_streams
except ImportError:  # pragma: no cover - a future rerun without it
    _sweep_streams = None
SWEEP_EVERY = 16  # files between sweeps: one sweep costs ~5 ms, whatever the number of streams
_unswept = 0

APPLICATION_ID = "crlirl_arena"
_OFF = ("off", "0", "false", "no")


def recording_enabled(enabled: bool = True) -> bool:
    """Whether to record: ``enabled`` and not ``RERUN=off`` (rerun's own switch).

    Checked once when a recorder is made, so a disabled recorder costs one ``if`` per step.
    """
    return bool(enabled) and os.environ.get("RERUN", "").strip().lower() not in _OFF


# ------------------------------------------------------------------------------- writing
def write_recording(path: str | os.PathLike, episodes: EpisodeBuffer | Mapping[str, EpisodeBuffer],
                    *, application_id: str = APPLICATION_ID, recording_id: str | None = None,
                    name: str | None = None) -> Path | None:
    """Write one ``.rrd`` (one recording, its own id) of one episode or several side by side.

    ``episodes`` is a buffer, or a mapping label -> buffer: each episode then lives under
    ``/{label}`` and the embedded blueprint shows them in columns side by side (the IRL tools'
    expert against inferred). The file appears under ``path`` only once complete. Returns the
    path, or None under ``RERUN=off`` (then nothing is written).
    """
    if not recording_enabled():
        return None
    path = Path(path)
    eps = {"": episodes} if isinstance(episodes, EpisodeBuffer) else dict(episodes)
    if not eps:
        raise ValueError("write_recording: no episodes to write")
    prefixes = {label: bp.prefix_of(label) for label in eps}
    if len(set(prefixes.values())) != len(prefixes) or ("" in prefixes.values() and len(eps) > 1):
        raise ValueError(f"write_recording: episode labels must be distinct and non-empty "
                         f"when there are several, got {list(eps)}")
    config = next(iter(eps.values())).config
    blueprint = bp.make_blueprint(list(prefixes.values()), config,
                                  [label or None for label in eps])

    def fill(rec: rr.RecordingStream, tmp: str) -> None:
        bp.save_with_blueprint(rec, tmp, blueprint)
        rec.send_recording_name(name or path.stem)
        rec.log("/", bp.annotation_context(), static=True)
        for label, buf in eps.items():
            bp.send_episode(rec, prefixes[label], buf, label)

    return write_atomically(path, fill, application_id, recording_id)


def write_atomically(path: Path, fill: Callable[[rr.RecordingStream, str], None],
                     application_id: str = APPLICATION_ID,
                     recording_id: str | None = None) -> Path:
    """Create a recording stream, let ``fill(rec, tmp)`` start its file sink on ``tmp`` (a
    hidden temporary beside ``path``) and send everything, then rename it to ``path``; on
    any error the temporary is removed and nothing appears under ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphaned_parts(path.parent)
    unnamed = _unnamed_file(path.parent)
    if unnamed is None:
        fd, tmp = create_temp(path.parent, f".{path.name}.{os.getpid()}.", ".part")
        os.close(fd)
    else:
        tmp = f"/proc/self/fd/{unnamed}"  # rerun's sink reopens the unnamed file by this
    rec = rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)
    done = False
    try:
        fill(rec, tmp)
        rec.disconnect()  # flushes, then finalises the file: footer and manifest
        if unnamed is None:
            os.replace(tmp, path)
        else:
            _link_into_place(tmp, path)
        done = True
    finally:
        if not done:
            rec.disconnect()
            if unnamed is None and os.path.exists(tmp):
                os.unlink(tmp)
        if unnamed is not None:
            os.close(unnamed)  # an unnamed file not linked in is freed here
        del rec
        release_streams(force=False)
    return path


def _unnamed_file(folder: Path) -> int | None:
    """A file descriptor of a new unnamed file in ``folder`` (``O_TMPFILE``), or None where
    the system or its file system has none (then a hidden named temporary is used)."""
    flag = getattr(os, "O_TMPFILE", None)
    if flag is None or not os.path.isdir("/proc/self/fd"):
        return None
    try:
        return os.open(folder, flag | os.O_RDWR, 0o666)
    except OSError:  # EOPNOTSUPP, EISDIR on old kernels, ...
        return None


def _link_into_place(source: str, path: Path) -> None:
    """Give the finished unnamed file ``source`` (its /proc/self/fd link) the name ``path``,
    replacing any file there: linked under a hidden ``.part`` name first (what the orphan
    sweep knows, should this process die between the two calls), then renamed."""
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        for _ in range(100):
            name = f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.part"
            try:
                # dst_dir_fd makes Python call linkat, which follows the /proc link.
                os.link(source, name, dst_dir_fd=folder, follow_symlinks=True)
                break
            except FileExistsError:
                continue
        else:
            raise FileExistsError(f"no free temporary name beside {path}")
        os.replace(name, path.name, src_dir_fd=folder, dst_dir_fd=folder)
    finally:
        os.close(folder)


_SWEPT_DIRS: set[Path] = set()


def _remove_orphaned_parts(folder: Path) -> None:
    """Delete the temporaries that killed writers left in ``folder`` (once per folder and
    process): ``.NAME.PID.XXXX.part`` files whose PID is no longer running."""
    folder = folder.resolve()
    if folder in _SWEPT_DIRS:
        return
    _SWEPT_DIRS.add(folder)
    for part in folder.glob(".*.part"):
        fields = part.name.rsplit(".", 3)  # ".NAME", PID, random, "part"
        if len(fields) != 4 or not fields[1].isdigit() or _running(int(fields[1])):
            continue
        with contextlib.suppress(OSError):  # another process got there first, or not ours
            part.unlink()


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user
        return True
    return True


def release_streams(force: bool = True) -> None:
    """Free the native threads and buffers of finished recording streams.

    rerun-sdk 0.41 keeps ~2 threads and ~0.4 MiB per stream after ``disconnect`` until a
    sweep (upstream issue 2116); :func:`write_recording` sweeps every ``SWEEP_EVERY`` files,
    ``force`` sweeps now (e.g. at the end of a run).
    """
    global _unswept
    _unswept += 0 if force else 1
    if _sweep_streams is not None and (force or _unswept >= SWEEP_EVERY):
        _sweep_streams()
        _unswept = 0
