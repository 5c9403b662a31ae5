"""Atomic file writes, used for every checkpoint, dataset, report and recording we write.

The data goes to a temporary file in the destination's directory, is flushed and fsynced,
optionally checked, and only then moved over the destination with ``os.replace``. A crash at
any point leaves either the old file or the new one, never half a file.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import IO


def create_temp(folder: Path, prefix: str, suffix: str) -> tuple[int, str]:
    """A new file ``folder/prefix<random>suffix`` opened for writing, as ``(fd, path)``.

    Unlike ``tempfile.mkstemp`` (mode 0600) it is created with mode 0666, so the process's
    umask gives it the permissions any other new file would get, without reading the umask
    (``os.umask`` can only be read by setting it, a race with threads creating files)."""
    for _ in range(100):
        name = os.path.join(folder, f"{prefix}{secrets.token_hex(4)}{suffix}")
        try:
            return os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), name
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name {prefix}*{suffix} in {folder}")


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None],
                 check: Callable[[Path], None] | None = None) -> Path:
    """``write(f)`` into a temp file beside ``path``, ``check(temp_path)`` if given (it may
    raise to refuse the file), then move it into place. Returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = create_temp(path.parent, f".{path.name}.", ".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if check is not None:
            check(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text.encode()))
