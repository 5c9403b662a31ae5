"""progress.csv and TensorBoard scalars of a training run, one row per PPO update."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from arena.atomic import atomic_write_text


def csv_fields(names: tuple[str, ...]) -> tuple[str, ...]:
    """progress.csv's columns for sub-rewards ``names``: ``{a}_archetype_r_{k}`` is the mean
    return of sub-reward k in episodes whose w is one-hot on a (own sub-reward first)."""
    arch = [f"{a}_archetype_r_{a}" for a in names]
    arch += [f"{a}_archetype_r_{k}" for a in names for k in names if k != a]
    return ("update", "global_step", "env_steps", "time_s", "sps", "episode_return",
            "episode_length", *arch, "win_rate_vs_heuristic", "policy_loss", "value_loss",
            "entropy", "approx_kl", "clipfrac", "explained_variance", "opponent_refreshes")


CSV_FIELDS = csv_fields(("dmg", "heal"))
"""The paper's columns (``csv_fields`` of dmg, heal)."""


class Logger:
    """progress.csv (appended on resume, without the rows after the checkpoint) + TensorBoard."""

    def __init__(self, out: Path, resume_update: int, fields: tuple[str, ...] = CSV_FIELDS,
                 resume_step: int = 0) -> None:
        self.path, self.fields = out / "progress.csv", fields
        rows = []
        if resume_update and self.path.exists():
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["update"]) <= resume_update]
        text = io.StringIO()
        w = csv.DictWriter(text, fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(self.path, text.getvalue())
        self.file = self.path.open("a", newline="")
        self.writer = csv.DictWriter(self.file, fields)
        try:
            from torch.utils.tensorboard import SummaryWriter

            # Every run drops the scalars logged after its starting point (by a run that
            # died later: after the checkpoint it resumes from, or before any checkpoint
            # existed), as progress.csv drops their rows, so no step appears twice.
            self.tb = SummaryWriter(str(out / "tb"), purge_step=resume_step + 1)
        except ImportError:  # tensorboard is optional: the CSV has every figure
            self.tb = None

    def log(self, row: dict) -> None:
        self.writer.writerow({k: row.get(k, "") for k in self.fields})
        self.file.flush()
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("update", "global_step") and isinstance(v, float | int) \
                        and math.isfinite(v):
                    self.tb.add_scalar(k, v, row["global_step"])

    def close(self) -> None:
        self.file.close()
        if self.tb is not None:
            self.tb.close()
