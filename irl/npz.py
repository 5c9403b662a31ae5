"""Checks of an ``.npz`` archive from its zip directory and npy headers alone, before any
array is read, for every loader of files a user hands us (demonstrations, response models).

A header edited to claim (48, 10^9, 64) would otherwise be allocated before anything says
the file is wrong. numpy only.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

__all__ = ["MAX_ARRAY_BYTES", "check_npz"]


MAX_ARRAY_BYTES = 64 * 2**30
"""The most bytes one member may claim, whatever the machine's memory (64 GiB)."""
_DEFLATE_MAX_RATIO = 1100  # deflate cannot expand data more than ~1032 times


def _memory_bytes() -> int:
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):  # not POSIX: the fixed cap alone
        return MAX_ARRAY_BYTES


def check_npz(path: Path, what: str = "demos archive") -> None:
    """Refuse an archive from its zip directory and npy headers alone, before any array is
    read: empty, not a zip, encrypted or oddly compressed members, and headers that claim
    more bytes than the member holds, than :data:`MAX_ARRAY_BYTES` or than this machine's
    memory (a header edited to claim (48, 10^9, 64) would otherwise be allocated first)."""
    from numpy.lib import format as npy

    bad = f"not a readable {what}: "  # every message says so first, then why
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"{path}: {bad}file is empty (0 bytes); expected a {what} (.npz)")
    if not zipfile.is_zipfile(path):
        with path.open("rb") as f:
            starts_as_zip = f.read(4) == b"PK\x03\x04"
        if starts_as_zip:  # a zip's directory is at its end: a cut-off copy has none
            raise ValueError(f"{path}: {bad}truncated at byte {size} (a zip archive without its "
                             f"directory); expected a whole {what}")
        raise ValueError(f"{path}: {bad}not a zip archive ({size} bytes); expected a {what} (.npz "
                         "written by numpy.savez)")
    cap = min(MAX_ARRAY_BYTES, _memory_bytes())
    total = 0
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            names = [i.filename for i in infos]
            twice = sorted({n for n in names if names.count(n) > 1})
            if twice:
                raise ValueError(f"{path}: {bad}members {twice} appear more than once; "
                                 "expected one each")
            for info in infos:
                name = info.filename
                if info.flag_bits & 0x1:
                    raise ValueError(f"{path}: {bad}member {name} is encrypted; expected plain npy")
                if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                    raise ValueError(f"{path}: {bad}member {name} uses compression method "
                                     f"{info.compress_type}; expected stored or deflated (numpy)")
                stored = info.compress_type == zipfile.ZIP_STORED
                if (stored and info.file_size != info.compress_size) or (
                        info.file_size > _DEFLATE_MAX_RATIO * max(info.compress_size, 1)):
                    raise ValueError(f"{path}: {bad}member {name} claims {info.file_size} "
                                     f"bytes from {info.compress_size} in the archive: corrupt")
                if not name.endswith(".npy"):
                    continue  # np.load lists only .npy members; _read refuses unknown ones
                try:
                    with zf.open(info) as f:
                        version = npy.read_magic(f)
                        read = {(1, 0): npy.read_array_header_1_0,
                                (2, 0): npy.read_array_header_2_0}.get(version)
                        if read is None:
                            raise ValueError(f"{path}: {bad}member {name} has npy version "
                                             f"{version}; expected 1.0 or 2.0")
                        shape, _, dtype = read(f)
                        offset = f.tell()
                except (zlib.error, zipfile.BadZipFile, EOFError, OSError) as exc:
                    raise ValueError(f"{path}: {bad}member {name} does not decompress "
                                     f"({type(exc).__name__}: {exc}): corrupt") from None
                if dtype.hasobject:
                    raise ValueError(f"{path}: {bad}member {name} holds pickled (object) data; "
                                     "expected numeric or string arrays")
                claimed = int(np.prod(shape, dtype=object)) * dtype.itemsize
                held = info.file_size - offset
                if claimed > held:
                    raise ValueError(f"{path}: {bad}member {name} claims shape {tuple(shape)} of "
                                     f"{dtype} ({claimed:,} bytes) but holds {held:,}: truncated "
                                     "or corrupt")
                total += claimed
                if total > cap:
                    raise ValueError(f"{path}: {bad}its arrays claim {total:,} bytes, more "
                                     f"than the {cap:,} this reader allows (min of 64 GiB and "
                                     "this machine's memory)")
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, RuntimeError,
            NotImplementedError) as exc:  # a damaged directory or member header
        raise ValueError(f"{path}: {bad}its zip structure is corrupt "
                         f"({type(exc).__name__}: {exc})") from None
