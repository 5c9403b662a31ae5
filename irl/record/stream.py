"""Finished matches to disk as they come: one durable part per flush, one file at the end.

A recording to ``out.npz`` appends to the folder ``out.npz.parts/``
(:func:`irl.demos.parts_folder`): every flush writes ``part_NNNNNN.npz``, a complete
demonstrations file of the matches finished since the last one, with
:func:`irl.demos.save_demos` (a temporary file beside it, validated, fsynced, then renamed)
and then fsyncs the folder, so the part survives a crash of the process or the machine.
Memory holds only the matches in progress. :meth:`DemoStream.close` merges the parts into
``out.npz`` (atomically, validated) and removes the folder.

After a crash (even ``kill -9``) the folder holds every match that was finished: read it
with ``irl.load_demos("out.npz.parts")``, or merge it with :func:`recover` (``python -m
irl.record recover out.npz``). A hidden ``.part_*.tmp`` left by a write cut short is never
read and is removed with the folder.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from irl.demos import PART_GLOB, load_demos, parts_folder, save_demos
from irl.trajectories import Trajectories

__all__ = ["DemoStream", "recover"]


def _fsync_dir(folder: Path) -> None:
    """Make the names in ``folder`` durable (a rename is only on disk once its folder is)."""
    with contextlib.suppress(OSError):  # some filesystems cannot open a folder
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class DemoStream:
    """Appends finished matches to ``<out>.parts/`` and merges them into ``out`` on close.

    Refuses to start where a crashed recording left parts (they would mix): recover them
    with :func:`recover` or delete the folder first.
    """

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)
        self.folder = parts_folder(self.out)
        if self.folder.exists() and any(self.folder.glob(PART_GLOB)):
            raise FileExistsError(f"{self.folder} holds the parts of an unfinished recording: "
                                  f"merge them with `python -m irl.record recover {self.out}` "
                                  "(irl.record.recover) or delete the folder")
        self.parts = 0
        self.episodes = 0
        self.closed = False

    def append(self, traj: Trajectories, user_names: dict[int, str]) -> Path:
        """Write ``traj`` (whole matches) as the next part, durably; returns its path."""
        if self.closed:
            raise RuntimeError(f"{self.out}: the recording is closed")
        self.folder.mkdir(parents=True, exist_ok=True)
        path = save_demos(self.folder / f"part_{self.parts:06d}.npz", traj, user_names)
        _fsync_dir(self.folder)
        self.parts += 1
        self.episodes += traj.num_episodes
        return path

    def close(self) -> Path | None:
        """Merge the parts into ``out`` and remove them; None (nothing written) when no
        match was finished."""
        if self.closed:
            return self.out if self.parts else None
        self.closed = True
        if not self.parts:
            with contextlib.suppress(OSError):
                self.folder.rmdir()  # only ever empty here
            return None
        return recover(self.out)


def recover(out: str | os.PathLike) -> Path:
    """Merge the parts a recording to ``out`` left in ``<out>.parts/`` into ``out``
    (atomically, validated) and remove the folder; returns ``out``."""
    out = Path(out)
    folder = parts_folder(out)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no parts to recover (nothing was streamed to "
                                f"{out}, or it was merged already)")
    save_demos(out, load_demos(folder))
    _fsync_dir(out.parent)
    shutil.rmtree(folder)  # the merged file is durable: the parts are redundant now
    return out
