"""The helper process of :mod:`replays.background`: reads jobs from stdin, writes files.

Each job is a frame (an 8-byte little-endian length, a JSON header, the episodes' ``.npz``
blobs); a zero length ends the process. One JSON line per job goes back on the original
stdout: ``{"id": ..., "error": null or the error}``. Anything else that would print to stdout
goes to stderr, so it cannot corrupt the results.
"""

from __future__ import annotations

import json
import os
import sys


def main() -> None:
    if hasattr(os, "nice"):
        os.nice(10)  # background work: the simulation it serves comes first
    results = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # stray prints (ours, rerun's) must not reach the results pipe
    jobs = sys.stdin.buffer
    from replays.buffer import EpisodeBuffer
    from replays.writer import release_streams, write_recording

    while True:
        head = jobs.read(8)
        size = int.from_bytes(head, "little") if len(head) == 8 else 0
        if size == 0:
            break
        header = json.loads(jobs.read(size))
        blobs = [jobs.read(n) for n in header["sizes"]]
        try:
            bufs = [EpisodeBuffer.from_bytes(b) for b in blobs]
            episodes = bufs[0] if header["labels"] is None else dict(
                zip(header["labels"], bufs, strict=True))
            write_recording(header["path"], episodes, **header["kwargs"])
            error = None
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
            error = f"{type(exc).__name__}: {exc}"
        results.write(json.dumps({"id": header["id"], "error": error}) + "\n")
        results.flush()
    release_streams()


if __name__ == "__main__":
    main()
