"""Faults a run meets in practice, each with what happens (docs/faults.md).

A training process killed with SIGKILL and resumed; a file write that fails for lack of space
(a file-size limit makes the disk "full" for one process, without a special file system).
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
TRAIN = [sys.executable, "-m", "selfplay.train", "--arenas", "1", "--mode", "shared",
         "--total-steps", str(12 * 900), "--checkpoint-every", "1", "--eval-every", "0",
         "--eval-episodes", "1", "--quiet", "--ppo", "episodes_per_update=1", "num_epochs=2"]


def _updates(folder: Path) -> list[int]:
    path = folder / "progress.csv"
    if not path.exists():
        return []
    with path.open() as f:
        return [int(row["update"]) for row in csv.DictReader(f)]


def _params(path: Path) -> list[torch.Tensor]:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    state = payload.get("state_dict", payload)
    return [state[k] for k in sorted(state) if torch.is_tensor(state[k])]


def test_training_killed_mid_run_resumes_to_the_uninterrupted_result(tmp_path: Path) -> None:
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    subprocess.run([*TRAIN, "--out", str(straight)], cwd=ROOT, check=True, timeout=600)
    proc = subprocess.Popen([*TRAIN, "--out", str(killed)], cwd=ROOT)
    deadline = time.monotonic() + 300
    while len(_updates(killed)) < 4 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = _updates(killed)
    assert 4 <= len(done) < 12, "the run should have been killed part way"
    assert not (killed / "policy.pt").exists()
    # At most the update in flight is lost: the checkpoint holds every logged update.
    subprocess.run([*TRAIN, "--out", str(killed), "--resume"], cwd=ROOT, check=True, timeout=600)
    assert _updates(killed) == list(range(1, 13))  # no update twice, none missing
    # TensorBoard agrees: the killed run's scalars after its checkpoint are purged.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(killed / "tb"))
    events.Reload()
    steps = [e.step for e in events.Scalars("sps")]
    assert steps == sorted(set(steps)) and len(steps) == 12
    for a, b in zip(_params(straight / "policy.pt"), _params(killed / "policy.pt"), strict=True):
        assert torch.equal(a, b)


FULL_DISK = textwrap.dedent("""
    import os, resource, signal, sys
    from pathlib import Path
    from arena.atomic import atomic_write_bytes
    from replays import play_episode, write_recording
    from selfplay.bots import HeuristicBot
    out = Path(sys.argv[1])
    buf = play_episode(HeuristicBot(), seed=0)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, resource.RLIM_INFINITY))
    for name, write in (("big.bin", lambda p: atomic_write_bytes(p, b"x" * 100_000)),
                        ("episode.rrd", lambda p: write_recording(p, buf))):
        try:
            write(out / name)
            print(name, "written")
        except Exception as exc:
            print(name, "failed:", type(exc).__name__)
""")


def test_a_full_disk_fails_the_write_and_leaves_the_old_file(tmp_path: Path) -> None:
    (tmp_path / "big.bin").write_bytes(b"old")
    out = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=300,
                         env={**os.environ, "RERUN": "on"})
    assert out.returncode == 0, out.stderr
    assert "big.bin failed" in out.stdout and "episode.rrd failed" in out.stdout, out.stdout
    assert (tmp_path / "big.bin").read_bytes() == b"old"  # the old file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.bin"]  # no temporaries left
