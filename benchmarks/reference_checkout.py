"""A git worktree of another commit, for benchmarks that run old and new code side by side."""

from __future__ import annotations

import os
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@contextmanager
def reference_checkout(ref: str) -> Iterator[Path]:
    """A detached worktree of ``ref``, removed afterwards."""
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "ref"
        subprocess.run(["git", "worktree", "add", "--detach", str(old), ref], cwd=ROOT,
                       check=True, capture_output=True)
        try:
            yield old
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT,
                           check=False, capture_output=True)


def env_for(checkout: Path) -> dict[str, str]:
    """The environment of a subprocess whose ``python -m`` imports come from ``checkout``."""
    return {**os.environ, "PYTHONPATH": str(checkout)}
