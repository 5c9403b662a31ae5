"""What recording replays costs: time next to the simulation, memory over many files, file size.

    python benchmarks/bench_replays.py [--episodes 12] [--memory-episodes 500]

1. Overhead: the same seeded episodes (heuristic home team against random bots) simulated
   with and without an :class:`replays.EpisodeRecorder` hook, alternating episode by episode
   so both see the same machine load; median wall time per episode of each, and the ratio.
   Done for a one-arena batch (the worst case: the whole batch is recorded) and a 16-arena
   batch recording one slot (what a training script does).
2. Memory: a child process writes ``--memory-episodes`` recordings of played episodes and
   reports its resident-set growth and thread count after the first 50 and at the end.
3. Size of one 150-step recording.

Prints figures, checks nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from arena import VectorArena
from replays import EpisodeRecorder
from selfplay.bots import HeuristicBot, RandomBot


def run_episode(num_arenas: int, seed: int, recorder: EpisodeRecorder | None) -> float:
    """Seconds to play one 150-step episode in every arena, optionally recording slot 0."""
    env = VectorArena(num_arenas, seed=seed)
    home, away = HeuristicBot(), RandomBot(seed)
    rows = np.arange(env.num_agents)
    home_rows, away_rows = rows[rows % 6 < 3], rows[rows % 6 >= 3]
    obs, mask = env.reset(), env.action_mask()
    actions = np.zeros((env.num_agents, 5), np.int64)
    start = time.perf_counter()
    for _ in range(env.config.max_steps):
        actions[home_rows] = home(obs[home_rows], None, mask[home_rows])
        actions[away_rows] = away(obs[away_rows], None, mask[away_rows])
        batch = env.step(actions)
        if recorder is not None:
            recorder.after_step(env, batch)
        obs, mask = batch.obs, batch.action_mask
    return time.perf_counter() - start


def overhead(num_arenas: int, episodes: int, out: Path) -> None:
    run_episode(num_arenas, 999, EpisodeRecorder(out / "warm"))  # imports, caches
    plain, recorded = [], []
    recorder = EpisodeRecorder(out / f"a{num_arenas}")
    for seed in range(episodes):
        plain.append(run_episode(num_arenas, seed, None))
        recorded.append(run_episode(num_arenas, seed, recorder))
    p, r = np.median(plain), np.median(recorded)
    print(f"{num_arenas:3d} arena(s), {episodes} episodes: {p * 1e3:7.1f} ms plain, "
          f"{r * 1e3:7.1f} ms recorded, overhead {100 * (r / p - 1):+5.1f}% "
          f"({(r - p) * 1e3:.1f} ms per recorded episode)")


MEMORY_CHILD = """
import json, os, sys, time
from replays import play_episode, write_recording
from replays.recorder import release_streams
from selfplay.bots import HeuristicBot, RandomBot

def rss():
    return int(open('/proc/self/statm').read().split()[1]) * 4096 / 2**20

n, out = int(sys.argv[1]), sys.argv[2]
bufs = [play_episode([HeuristicBot()] * 3 + [RandomBot(s)] * 3, seed=s) for s in range(4)]
marks = {}
start = time.perf_counter()
for i in range(n):
    write_recording(os.path.join(out, f"m{i % 8}.rrd"), bufs[i % 4])
    if i + 1 in (50, n):
        release_streams()
        marks[i + 1] = (rss(), len(os.listdir('/proc/self/task')))
print(json.dumps({"marks": marks, "write_ms": (time.perf_counter() - start) / n * 1e3}))
"""


def memory(n: int, out: Path) -> None:
    res = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(n), str(out)],
                         capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    data = json.loads(res.stdout.strip().splitlines()[-1])
    marks = {int(k): v for k, v in data["marks"].items()}
    (r50, t50), (rn, tn) = marks[50], marks[n]
    print(f"memory: {n} recordings written in one process, {data['write_ms']:.1f} ms each; "
          f"RSS {r50:.0f} MiB after 50, {rn:.0f} MiB after {n} (growth {rn - r50:+.1f} MiB); "
          f"threads {t50} -> {tn}")


def size(out: Path) -> None:
    from replays import play_episode, write_recording

    path = write_recording(out / "size.rrd",
                           play_episode([HeuristicBot()] * 3 + [RandomBot(0)] * 3, seed=0))
    print(f"size: one 150-step recording is {os.path.getsize(path) / 1024:.0f} KiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12, help="episodes per overhead figure")
    ap.add_argument("--memory-episodes", type=int, default=500,
                    help="recordings written in the memory test (>= 50)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        overhead(1, args.episodes, out)
        overhead(16, max(2, args.episodes // 4), out)
        memory(max(50, args.memory_episodes), out)
        size(out)


if __name__ == "__main__":
    main()
