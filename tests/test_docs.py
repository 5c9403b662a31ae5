"""The README and the docs site teach what runs: every Python block of them is executed as
written, each in a folder of its own, and every docs page is in the site's navigation.

A block runs in this process (the imports are paid once for the whole suite) with a fresh
namespace; what it changes of torch's thread count is put back after it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
FENCE = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)


def python_blocks() -> list[tuple[str, str]]:
    found = []
    for page in PAGES:
        text = page.read_text()
        for match in FENCE.finditer(text):
            line = text[: match.start()].count("\n") + 1
            found.append((f"{page.relative_to(ROOT)}:{line}", match.group(1)))
    return found


BLOCKS = python_blocks()


def test_the_pages_have_python_blocks() -> None:
    """The collector sees the README's quickstarts (a broken fence would silently test
    nothing)."""
    readme = [name for name, _ in BLOCKS if name.startswith("README.md")]
    assert len(readme) >= 3, readme


@pytest.mark.parametrize(("where", "code"), BLOCKS, ids=[name for name, _ in BLOCKS])
def test_block_runs_as_written(where: str, code: str, tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))  # SB3 logs to /tmp by default
    threads = torch.get_num_threads()
    try:
        exec(compile(code, where, "exec"), {"__name__": "__main__"})
    finally:
        torch.set_num_threads(threads)


def test_every_page_is_in_the_site_navigation() -> None:
    """A page left out of ``mkdocs.yml``'s nav is built but unreachable."""
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    missing = sorted(p for p in pages if p not in nav)
    assert not missing, f"docs pages missing from mkdocs.yml's nav: {missing}"


def test_every_public_name_is_in_the_api_reference() -> None:
    """Each package's ``__all__`` is documented on its reference page."""
    import importlib

    for package in ("arena", "selfplay", "irl", "replays"):
        page = (ROOT / "docs" / "reference" / f"{package}.md").read_text()
        documented = set(re.findall(r"^::: [\w.]+\.(\w+)$", page, re.MULTILINE))
        missing = sorted(set(importlib.import_module(package).__all__) - documented)
        assert not missing, f"docs/reference/{package}.md lacks {missing}"


def test_readme_links_resolve() -> None:
    """Every relative link of the README and the docs points at a file that exists."""
    broken = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#:\s]+)(?:#[^)]*)?\)", page.read_text()):
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not broken, broken


def test_site_builds_strict(tmp_path: Path) -> None:
    """``mkdocs build --strict``: a broken reference, link or docstring fails the suite."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "site" / "reference" / "irl" / "index.html").exists()
