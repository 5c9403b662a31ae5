"""Issue 24, deterministic evaluation: two runs of one training command, and a run killed
with SIGKILL and resumed (from a checkpoint, or before any existed), give the same
progress.csv, TensorBoard scalars and eval.json as an uninterrupted run, but for the
wall-clock figures; TensorBoard, read back, has every step once."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UPDATES = 5
TRAIN = [sys.executable, "-m", "selfplay.train", "--arenas", "1", "--mode", "shared",
         "--total-steps", str(UPDATES * 900), "--eval-every", "1", "--eval-episodes", "1",
         "--quiet", "--ppo", "episodes_per_update=1", "num_epochs=1"]
CLOCK = ("time_s", "sps")  # wall-clock figures: the only ones two runs may differ in


def _rows(folder: Path) -> list[dict[str, str]]:
    path = folder / "progress.csv"
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: v for k, v in row.items() if k not in CLOCK} for row in csv.DictReader(f)]


def _scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder / "tb"), size_guidance={"scalars": 0})
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)]
            for tag in events.Tags()["scalars"] if tag not in CLOCK}


def _report(folder: Path) -> dict:
    report = json.loads((folder / "eval.json").read_text())
    report.pop("train_time_s")
    return report


def _run(out: Path, *more: str) -> None:
    subprocess.run([*TRAIN, "--out", str(out), *more], cwd=ROOT, check=True, timeout=600)


def _killed(out: Path, after: int, *more: str) -> None:
    """Start a run and SIGKILL it once ``after`` updates are logged."""
    proc = subprocess.Popen([*TRAIN, "--out", str(out), *more], cwd=ROOT)
    deadline = time.monotonic() + 300
    while len(_rows(out)) < after and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert after <= len(_rows(out)) < UPDATES, "the run should have been killed part way"
    assert not (out / "eval.json").exists()


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("straight") / "run"
    _run(out, "--checkpoint-every", "2")
    return out


def test_two_runs_of_one_command_log_the_same_figures(straight, tmp_path):
    again = tmp_path / "again"
    _run(again, "--checkpoint-every", "2")
    rows = _rows(straight)
    assert len(rows) == UPDATES and all(r["win_rate_vs_heuristic"] != "" for r in rows)
    assert _rows(again) == rows
    assert _scalars(again) == _scalars(straight)
    assert "win_rate_vs_heuristic" in _scalars(straight)
    assert _report(again) == _report(straight)


def test_a_run_killed_after_a_checkpoint_resumes_to_the_same_files(straight, tmp_path):
    killed = tmp_path / "killed"
    _killed(killed, 3, "--checkpoint-every", "2")
    _run(killed, "--checkpoint-every", "2", "--resume")
    assert _rows(killed) == _rows(straight)
    scalars = _scalars(killed)
    for tag, points in scalars.items():  # (a tag is missing where its figure was NaN)
        steps = [s for s, _ in points]
        assert steps == sorted(set(steps)), tag
    assert len(scalars["episode_return"]) == UPDATES
    assert scalars == _scalars(straight)
    assert _report(killed) == _report(straight)


def test_a_run_killed_before_any_checkpoint_leaves_no_duplicate_steps(straight, tmp_path):
    killed = tmp_path / "early"
    _killed(killed, 2, "--checkpoint-every", "100")  # no checkpoint until the last update
    assert not (killed / "checkpoint.pt").exists()
    _run(killed, "--checkpoint-every", "2", "--resume")  # starts afresh: nothing to resume
    assert _rows(killed) == _rows(straight)
    assert _scalars(killed) == _scalars(straight)  # the killed run's steps are purged
    assert _report(killed) == _report(straight)
