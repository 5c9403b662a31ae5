"""Where a command writes: checked before any work, written as one set, swapped in whole.

:func:`check_output_file` and :func:`check_output_folder` are the one check of an output
location, run before a command simulates or trains: not a file where a folder is wanted (or
the other way round), a parent that can be created, a folder this process can write in, and
no earlier results replaced unless the user said ``--overwrite``.

:class:`ResultFolder` writes a command's whole result set: it takes a lock beside the folder
(a second run to the same folder fails at once, naming the lock, instead of mixing files
with the first), gives the command a fresh hidden staging folder beside it, and on
:meth:`ResultFolder.commit` swaps the staging folder in for the old one (an atomic exchange
where the kernel offers ``renameat2(RENAME_EXCHANGE)``, else two renames), so a reader sees
the old set or the new one, never a mix, and no file of an earlier run survives.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fnmatch
import json
import os
import secrets
import shutil
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

from arena.atomic import atomic_write_text, create_temp

__all__ = ["MARKER", "ResultFolder", "check_inputs_outside", "check_output_dir",
           "check_output_file", "check_output_folder"]

MARKER = ".crlirl-results"
"""The hidden file that marks a folder as a result set written by :class:`ResultFolder`."""


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _check_creatable(folder: Path, option: str, target: Path) -> None:
    """``folder`` exists or can be created, and this process can write in it."""
    base = _nearest_existing(folder.absolute())
    if not base.is_dir():
        raise ValueError(f"{option} {target}: {base} is a file, so the folder {folder} cannot "
                         "be created; expected a path under a folder")
    try:  # a real write: permission bits say nothing for root or a read-only mount
        fd, probe = create_temp(base, ".crlirl-probe.", ".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{option} {target}: cannot write in {base} "
                         f"({exc.strerror or exc}); expected a writable location") from None


def check_output_file(path: str | os.PathLike, option: str = "--out") -> Path:
    """Raise ValueError unless a file can be written at ``path`` (not a folder; its parent
    creatable and writable). Returns ``path`` as a Path."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {p}: is a folder, expected a file name (e.g. "
                         f"{p / 'model.npz'})")
    _check_creatable(p.parent, option, p)
    return p


def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """Raise ValueError unless files can be written into the folder ``path`` (not a file;
    it or its parent creatable and writable): a folder a run keeps adding to (a training
    run), with no result set to swap. Returns the Path."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {p}: is a file, expected a folder")
    _check_creatable(p, option, p)
    return p


def _is_result_set(folder: Path, known: Sequence[str]) -> bool:
    """Written by :class:`ResultFolder` (its marker), or (an older run) holding only files
    whose names match the command's ``known`` output patterns."""
    if (folder / MARKER).exists():
        return True
    names = [p.name for p in folder.iterdir()]
    return bool(names) and all(any(fnmatch.fnmatch(n, pat) for pat in known) for n in names)


def check_output_folder(path: str | os.PathLike, option: str = "--out", overwrite: bool = False,
                        known: Sequence[str] = ()) -> Path:
    """Raise ValueError unless a result set can go to the folder ``path``: not a file, its
    parent creatable and writable, and either new, empty, or a result set (see
    :class:`ResultFolder`; ``known``: the name patterns of the command's outputs, which mark
    an older run's folder) that ``overwrite`` allows to be replaced. Returns the Path."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {p}: is a file, expected a folder (new, empty, or results "
                         "to replace with --overwrite)")
    _check_creatable(p.parent, option, p)
    if p.is_dir() and any(p.iterdir()):
        names = sorted(q.name for q in p.iterdir() if q.name != MARKER)
        shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
        if not _is_result_set(p, known):
            raise ValueError(f"{option} {p}: holds files that are not results of this tool "
                             f"({shown}); expected a new or empty folder")
        if not overwrite:
            raise ValueError(f"{option} {p}: already holds results ({shown}); expected a new "
                             "or empty folder, or --overwrite to replace them all")
    return p


def check_inputs_outside(out: str | os.PathLike, inputs: Sequence[str | os.PathLike | None],
                         option: str = "--out") -> None:
    """Raise ValueError if an input file lies inside the folder ``out`` that a run replaces
    (it would vanish with the old results)."""
    root = Path(out).resolve()
    for item in inputs:
        if item is None:
            continue
        p = Path(item).resolve()
        if p != root and root in p.parents and p.exists():
            raise ValueError(f"{option} {out}: the input {item} lies inside it and would be "
                             "replaced with the old results; expected inputs outside --out")


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False if this system
    has no such call, so the caller falls back to two renames."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, f"cannot swap {a} and {b}: {os.strerror(err)}")


class ResultFolder:
    """A result set written whole: ``with ResultFolder(out, overwrite=...) as rf:`` write
    every file under ``rf.path`` (a fresh hidden folder beside ``out``), then
    ``rf.commit()``. Leaving the block without a commit (an error) removes the staging folder
    and leaves ``out`` as it was.

    Entering checks the location (:func:`check_output_folder`) and takes the lock
    ``.<name>.lock`` beside ``out`` without waiting: a second run to the same folder raises
    ValueError naming the lock, before it does any work. Staging folders of runs that were
    killed (``.<name>.*.partial``) are removed then, under the lock."""

    def __init__(self, out: str | os.PathLike, option: str = "--out", overwrite: bool = False,
                 known: Sequence[str] = (), tool: str = "") -> None:
        self.out, self.option, self.overwrite = Path(out), option, overwrite
        self.known, self.tool = tuple(known), tool
        self.path = self.out  # the staging folder once entered
        self._lock = None
        self.committed = False

    def __enter__(self) -> ResultFolder:
        from filelock import FileLock, Timeout

        check_output_folder(self.out, self.option, self.overwrite, self.known)
        parent, name = self.out.absolute().parent, self.out.name
        parent.mkdir(parents=True, exist_ok=True)
        lock_path = parent / f".{name}.lock"
        lock = FileLock(str(lock_path), timeout=0)
        try:
            lock.acquire()
        except Timeout:
            raise ValueError(f"{self.option} {self.out}: another run is writing there (lock "
                             f"{lock_path}); expected one run per folder: wait for it or "
                             "choose another folder") from None
        self._lock = lock
        try:
            # Checked again under the lock: a run that held it may have written results.
            check_output_folder(self.out, self.option, self.overwrite, self.known)
            for stale in [*parent.glob(f".{name}.*.partial"), *parent.glob(f".{name}.*.old")]:
                shutil.rmtree(stale, ignore_errors=True)  # only the lock holder makes them
            self.path = parent / f".{name}.{os.getpid()}.{secrets.token_hex(4)}.partial"
            self.path.mkdir()
        except BaseException:
            self._release()
            raise
        return self

    def relocate(self, *names: str) -> None:
        """In the staged text files ``names`` (those that exist), write the final folder
        where the staging folder's path was recorded (e.g. a response model simulated into
        it, named in a summary), so no result names a folder that is gone after the swap."""
        staged, final = str(self.path), str(self.out)
        for name in names:
            path = self.path / name
            if path.is_file():
                text = path.read_text()
                if staged in text:
                    atomic_write_text(path, text.replace(staged, final))

    def commit(self) -> Path:
        """Move the staged result set into place (replacing the old one whole); returns the
        final folder."""
        atomic_write_text(self.path / MARKER, json.dumps({"tool": self.tool}) + "\n")
        out = self.out.absolute()
        if out.exists() and _exchange(self.path, out):
            shutil.rmtree(self.path)  # now the old set
        else:
            old = None
            if out.exists():
                old = out.parent / f".{out.name}.{os.getpid()}.{secrets.token_hex(4)}.old"
                os.replace(out, old)
            os.replace(self.path, out)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        self.committed = True
        self.path = self.out
        return self.out

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            if not self.committed and self.path != self.out:
                with contextlib.suppress(OSError):
                    shutil.rmtree(self.path)
                self.path = self.out
        finally:
            self._release()
