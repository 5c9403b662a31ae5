"""Write recordings in a helper process, so that a training or simulation loop does not wait.

Writing a 150-step recording costs ~12 ms of CPU, nearly all of it holding the GIL (column
building in Python, rerun's encoder called from Python), so a writer *thread* only trades
that for GIL contention: measured, it cost the loop more than writing in place. A writer
*process* costs the loop only the copy of the episode into one ``.npz`` blob (~0.3 ms) and
does the rest on another core. :class:`BackgroundWriter` starts one lazily
(``python -m replays.writer_process``), feeds it through a pipe from a sender thread and
collects results on a reader thread; both threads spend their time blocked in I/O.

Guarantees:

- Files appear only when complete (``write_recording`` writes a hidden temporary and renames
  it), so a crash loses at most the recordings in flight and never leaves a broken file.
- Nothing is lost at a normal exit: pending files are finished by an ``atexit`` hook.
- A failed write is raised by the next :meth:`BackgroundWriter.submit` or
  :meth:`BackgroundWriter.wait` as :class:`RecordingError`, with the path that failed.
- At most ``max_pending`` episodes are in flight; a caller that records faster than they are
  written blocks in ``submit`` instead of growing memory.
- Where no helper process can be started, recordings are written in place (and the reason
  is printed once).

The payload is plain data (arrays and JSON, no pickles), and the child process re-imports
nothing of the caller's ``__main__``.
"""

from __future__ import annotations

import atexit
import json
import os
import queue
import subprocess
import sys
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from replays.buffer import EpisodeBuffer

MAX_PENDING = 8  # episodes in flight before submit() blocks (one is ~60 KiB)
_HEADER = 8  # bytes of the little-endian length that starts every frame on the pipe


class RecordingError(RuntimeError):
    """A recording written in the background failed; ``path`` is the file it was for."""

    def __init__(self, path: Path, error: str) -> None:
        super().__init__(f"writing the recording {path} failed: {error}")
        self.path = path


def encode_job(job: int, path: Path, episodes: Any, kwargs: Mapping[str, Any]) -> bytes:
    """One frame: header length, JSON header, then each episode's ``.npz`` blob."""
    if isinstance(episodes, EpisodeBuffer):
        labels, bufs = None, [episodes]
    else:
        labels, bufs = list(episodes), list(episodes.values())
    blobs = [b.to_bytes() for b in bufs]
    header = json.dumps({"id": job, "path": str(path), "labels": labels, "kwargs": dict(kwargs),
                         "sizes": [len(b) for b in blobs]}).encode()
    return b"".join([len(header).to_bytes(_HEADER, "little"), header, *blobs])


class BackgroundWriter:
    """Recordings written by one helper process, in submission order (see the module doc)."""

    def __init__(self, max_pending: int = MAX_PENDING) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending: expected a positive integer, got {max_pending}")
        self.max_pending = max_pending
        self._reset()

    def _reset(self) -> None:
        """No process, nothing pending (also what a forked child needs: the parent's helper
        and threads do not belong to it, and its locks may have been held at the fork)."""
        self._pid = os.getpid()
        self._proc: subprocess.Popen | None = None
        self._proc_alive = False  # until its reader thread sees it end (under the lock)
        self._frames: queue.Queue = queue.Queue()  # to the sender thread of the process
        self._in_place = False
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._slots = threading.BoundedSemaphore(self.max_pending)
        self._pending: dict[int, Path] = {}
        self._errors: list[RecordingError] = []
        self._next_id = 0

    # ----------------------------------------------------------------------- interface
    def submit(self, path: str | os.PathLike, episodes: Any, **kwargs: Any) -> Path:
        """Queue ``write_recording(path, episodes, **kwargs)``; return ``path`` at once.

        The episodes are copied here, so the caller may reuse its buffers right away.
        """
        if self._pid != os.getpid():
            self._reset()
        self._raise_errors()
        path = Path(path).absolute()  # the writer process runs in another folder
        if self._proc is not None and self._proc.poll() is not None:
            self._proc = None  # it died (its jobs have failed): start a new one
        if not self._in_place and self._proc is None:
            self._start()
        if self._in_place:
            from replays.writer import write_recording

            write_recording(path, episodes, **kwargs)
            return path
        self._slots.acquire()
        with self._lock:
            job, self._next_id = self._next_id, self._next_id + 1
        try:
            frame = encode_job(job, path, episodes, kwargs)
        except BaseException:
            self._slots.release()
            raise
        with self._lock:
            if not self._proc_alive:  # it died since the check above: fail, do not hang
                self._errors.append(RecordingError(path, "the writer process exited"))
                self._slots.release()
            else:
                self._pending[job] = path
        self._raise_errors()
        # A sender thread writes the frame: the caller never blocks on a full pipe, and an
        # interrupt in the caller can never cut a frame in half.
        self._frames.put(frame)
        return path

    def wait(self) -> None:
        """Block until every submitted recording is on disk; raise the first failure."""
        if self._pid != os.getpid():
            self._reset()
        with self._lock:
            while self._pending:  # the reader thread fails them all if the process dies
                self._changed.wait(timeout=1.0)
        self._raise_errors()

    def close(self) -> None:
        """Finish the pending files and stop the helper process (a later submit restarts it)."""
        try:
            self.wait()
        finally:
            proc, self._proc = self._proc, None
            if proc is not None and self._pid == os.getpid():
                self._frames.put(None)  # the sender ends the stream: "no more jobs"
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()

    @property
    def process_id(self) -> int | None:
        """The writer process's pid, or None before the first submit (or when writing in
        place)."""
        return None if self._proc is None else self._proc.pid

    @property
    def pending(self) -> int:
        """Recordings submitted and not yet written."""
        with self._lock:
            return len(self._pending)

    # ----------------------------------------------------------------------- internals
    def _start(self) -> None:
        root = str(Path(__file__).resolve().parents[1])  # where the packages are importable
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "replays.writer_process"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, env=env, cwd=root)
        except OSError as error:
            print(f"replays: no writer process ({error!r}); writing recordings in place",
                  file=sys.stderr, flush=True)
            self._in_place = True
            return
        self._frames = queue.Queue()
        self._proc_alive = True
        threading.Thread(target=self._send_frames, args=(self._proc, self._frames),
                         name="replays-writer-jobs", daemon=True).start()
        threading.Thread(target=self._read_results, args=(self._proc,),
                         name="replays-writer-results", daemon=True).start()

    def _send_frames(self, proc: subprocess.Popen, frames: queue.Queue) -> None:
        while True:
            frame = frames.get()
            try:
                if frame is None:
                    proc.stdin.write((0).to_bytes(_HEADER, "little"))
                    proc.stdin.close()
                    return
                proc.stdin.write(frame)
                proc.stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                return  # the process is gone; the reader thread fails what was pending

    def _read_results(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            result = json.loads(line)
            with self._lock:
                path = self._pending.pop(result["id"], None)
                if path is not None:
                    if result["error"] is not None:
                        self._errors.append(RecordingError(path, result["error"]))
                    self._slots.release()
                self._changed.notify_all()
        code = proc.wait()
        with self._lock:  # one critical section, so no job can slip in after it
            if proc is self._proc:
                self._proc_alive = False
            for path in self._pending.values():
                self._errors.append(RecordingError(path, f"the writer process exited with "
                                                         f"code {code}"))
                self._slots.release()
            self._pending.clear()
            self._changed.notify_all()

    def _raise_errors(self) -> None:
        with self._lock:
            if self._errors:
                error, self._errors = self._errors[0], []
                raise error


_WRITER = BackgroundWriter()


def background_writer() -> BackgroundWriter:
    """The process's shared writer (its pending files are finished at exit)."""
    return _WRITER


def submit(path: str | os.PathLike, episodes: Any,
           kwargs: Mapping[str, Any] | None = None) -> Path:
    """Queue one recording on the shared writer (see :meth:`BackgroundWriter.submit`)."""
    return _WRITER.submit(path, episodes, **dict(kwargs or {}))


def wait() -> None:
    """Block until every recording queued on the shared writer is on disk."""
    _WRITER.wait()


def _finish_at_exit() -> None:
    try:
        _WRITER.close()
    except RecordingError as error:  # at exit there is nobody left to raise to
        print(f"replays: {error}", file=sys.stderr, flush=True)


atexit.register(_finish_at_exit)
