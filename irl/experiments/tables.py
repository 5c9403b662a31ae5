"""What the experiments' result folders share: tables of mean +- sd over seeds, and the
atomic writes of ``results.json`` (every seed's figures, rewritten after every run, so an
interrupted experiment keeps what it finished) and ``results.md``."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from arena.atomic import atomic_write_text


def mean_sd_cells(scores: Sequence[dict[str, Any]], keys: Sequence[tuple[str, str]]
                  ) -> list[str]:
    """One ``mean +- sd`` cell per (key, format) over ``scores`` (one dict per seed); empty
    where no seed has the key."""
    cells = []
    for key, fmt in keys:
        v = np.array([s.get(key, np.nan) for s in scores], np.float64)
        cells.append("" if np.all(np.isnan(v)) else f"{v.mean():{fmt}} +- {v.std():{fmt}}")
    return cells


def save_rows(out: Path, config: Any, rows: list[dict[str, Any]]) -> None:
    """``out/results.json``: the experiment's options and every row so far."""
    atomic_write_text(out / "results.json", json.dumps(
        {"config": asdict(config), "rows": rows}, indent=1))  # fmt: skip


def save_table(out: Path, text: str) -> None:
    """``out/results.md``, and the table printed."""
    atomic_write_text(out / "results.md", text + "\n")
    print(text)
