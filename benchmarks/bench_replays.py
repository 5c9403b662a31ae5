"""What recording replays costs: time next to the simulation, memory over many files, file size.

    python benchmarks/bench_replays.py [--episodes 12] [--blocks 12] [--memory-episodes 500]

1. Overhead: the same seeded episodes (heuristic home team against random bots) simulated
   without recording, with an :class:`replays.EpisodeRecorder` writing in the background
   (the default) and with one writing synchronously, in alternating blocks so all see the
   same machine load; a recorded block's time ends when its last file is on disk (so the
   background writer's last file, written while nothing else runs, counts in full). Median
   wall time per episode of each, and the overhead. Done for a one-arena batch (the worst
   case: the whole batch is recorded) and a 16-arena batch recording one slot (what a
   training script does).
2. Memory: a child process writes ``--memory-episodes`` recordings of played episodes and
   reports its resident-set growth and thread count after the first 50 and at the end; then
   the same through the background writer, with the writer process's resident set too.
3. Size of one 150-step recording.

Prints figures, checks nothing. Every episode is of the paper's set-up (``arena.PAPER``), as
for the docs' figures: the sub-rewards recorded change a file's size.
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

from arena import PAPER, VectorArena
from replays import EpisodeRecorder
from selfplay.bots import HeuristicBot, RandomBot


def run_episode(num_arenas: int, seed: int, recorder: EpisodeRecorder | None) -> None:
    """Play one 150-step episode in every arena, optionally recording slot 0."""
    env = VectorArena(num_arenas, PAPER, seed=seed)
    home, away = HeuristicBot(), RandomBot(seed)
    rows = np.arange(env.num_agents)
    home_rows, away_rows = rows[rows % 6 < 3], rows[rows % 6 >= 3]
    obs, mask = env.reset(), env.action_mask()
    actions = np.zeros((env.num_agents, 5), np.int64)
    for _ in range(env.config.max_steps):
        actions[home_rows] = home(obs[home_rows], None, mask[home_rows])
        actions[away_rows] = away(obs[away_rows], None, mask[away_rows])
        batch = env.step(actions)
        if recorder is not None:
            recorder.after_step(env, batch)
        obs, mask = batch.obs, batch.action_mask


def timed_block(num_arenas: int, seeds: range, recorder: EpisodeRecorder | None) -> float:
    """Seconds per episode of a block of episodes, every file on disk at the end."""
    start = time.perf_counter()
    for seed in seeds:
        run_episode(num_arenas, seed, recorder)
    if recorder is not None:
        recorder.wait()
    return (time.perf_counter() - start) / len(seeds)


def overhead(num_arenas: int, episodes: int, blocks: int, out: Path) -> None:
    """Blocks of ``episodes`` episodes, plain, recorded in the background and recorded
    synchronously, in turn, so all three see the same machine load; medians over blocks."""
    run_episode(num_arenas, 999, EpisodeRecorder(out / "warm", background=False))  # imports
    times: dict[str, list[float]] = {"plain": [], "background": [], "synchronous": []}
    for b in range(blocks):
        seeds = range(b * episodes, (b + 1) * episodes)
        times["plain"].append(timed_block(num_arenas, seeds, None))
        for mode in ("background", "synchronous"):
            rec = EpisodeRecorder(out / f"a{num_arenas}_{mode}", background=mode == "background")
            times[mode].append(timed_block(num_arenas, seeds, rec))
    p = float(np.median(times["plain"]))
    line = f"{num_arenas:3d} arena(s), {blocks} x {episodes} episodes: {p * 1e3:6.1f} ms plain"
    for mode in ("background", "synchronous"):
        r = float(np.median(times[mode]))
        line += f"; {mode} {r * 1e3:6.1f} ms ({100 * (r / p - 1):+5.1f}%, {(r - p) * 1e3:+.1f} ms)"
    print(line + " per episode")


MEMORY_CHILD = """
import json, os, sys, time
from arena import PAPER
from replays import play_episode, write_recording
from replays.background import background_writer
from replays.writer import release_streams
from selfplay.bots import HeuristicBot, RandomBot

def rss(pid='self'):
    return int(open(f'/proc/{pid}/statm').read().split()[1]) * 4096 / 2**20

n, out, mode = int(sys.argv[1]), sys.argv[2], sys.argv[3]
bufs = [play_episode([HeuristicBot()] * 3 + [RandomBot(s)] * 3, PAPER, seed=s)
        for s in range(4)]
writer = background_writer()
marks = {}
start = time.perf_counter()
for i in range(n):
    path = os.path.join(out, f"{mode}{i % 8}.rrd")
    if mode == "direct":
        write_recording(path, bufs[i % 4])
    else:
        writer.submit(path, bufs[i % 4])
    if i + 1 in (50, n):
        if mode == "direct":
            release_streams()
            marks[i + 1] = (rss(), len(os.listdir('/proc/self/task')))
        else:
            writer.wait()
            marks[i + 1] = (rss(), rss(writer.process_id))
print(json.dumps({"marks": marks, "write_ms": (time.perf_counter() - start) / n * 1e3}))
"""


def memory(n: int, out: Path) -> None:
    """RSS over ``n`` recordings written in place, then ``n`` handed to the writer process."""
    for mode in ("direct", "background"):
        res = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(n), str(out), mode],
                             capture_output=True, text=True, check=True,
                             cwd=Path(__file__).resolve().parents[1])
        data = json.loads(res.stdout.strip().splitlines()[-1])
        marks = {int(k): v for k, v in data["marks"].items()}
        (a50, b50), (an, bn) = marks[50], marks[n]
        if mode == "direct":
            print(f"memory: {n} recordings written in one process, {data['write_ms']:.1f} ms "
                  f"each; RSS {a50:.0f} MiB after 50, {an:.0f} MiB after {n} (growth "
                  f"{an - a50:+.1f} MiB); threads {b50} -> {bn}")
        else:
            print(f"memory: {n} recordings through the writer process, {data['write_ms']:.1f} "
                  f"ms each; caller RSS {a50:.0f} -> {an:.0f} MiB ({an - a50:+.1f}), writer "
                  f"RSS {b50:.0f} -> {bn:.0f} MiB ({bn - b50:+.1f}) from 50 to {n}")


def size(out: Path) -> None:
    from replays import play_episode, write_recording

    path = write_recording(out / "size.rrd",
                           play_episode([HeuristicBot()] * 3 + [RandomBot(0)] * 3, PAPER,
                                        seed=0))
    print(f"size: one 150-step recording is {os.path.getsize(path) / 1024:.0f} KiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12,
                    help="episodes per timed block (one arena; a third of it for 16 arenas)")
    ap.add_argument("--blocks", type=int, default=12, help="blocks per overhead figure")
    ap.add_argument("--memory-episodes", type=int, default=500,
                    help="recordings written in the memory test (>= 50)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        overhead(1, args.episodes, args.blocks, out)
        overhead(16, max(2, args.episodes // 3), args.blocks, out)
        if args.memory_episodes:
            memory(max(50, args.memory_episodes), out)
        size(out)


if __name__ == "__main__":
    main()
