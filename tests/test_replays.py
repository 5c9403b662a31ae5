"""Replays: what a recording holds (read back with rerun's own reader), that files are
complete or absent, that recording can be turned off, side by side, and the CLI."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

import arena
from arena import VectorArena
from replays import (
    EpisodeRecorder,
    RecordingParallelEnv,
    play_episode,
    record_episodes,
    write_recording,
)
from replays.background import BackgroundWriter, RecordingError
from replays.blueprint import UNIT_NAMES, paths, reward_series
from replays.buffer import EpisodeBuffer
from replays.writer import _unnamed_file
from selfplay.bots import HeuristicBot, RandomBot

ROOT = Path(__file__).resolve().parents[1]
RERUN = Path(sys.executable).with_name("rerun")
SEED = 3  # heuristic home team against random bots: units die in this episode


def read(path: Path, store=None) -> dict[str, list]:
    """{entity path: [record batches]} of the file's first recording (or ``store``)."""
    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream(store=store):
        batch = chunk.to_record_batch()
        out.setdefault(batch.schema.metadata[b"rerun:entity_path"].decode(), []).append(batch)
    return out


def column(batches: list, name: str, timed: bool = True) -> list:
    """Rows of one component over the batches that hold it (temporal ones unless not timed)."""
    rows = []
    for b in batches:
        if name in b.schema.names and (("step" in b.schema.names) == timed):
            rows.extend(b.column(name).to_pylist())
    return rows


def play_and_capture(out_dir: Path, autoreset: bool, seed: int = SEED):
    """Heuristic home vs random away in a 2-arena batch, slot 1 recorded by the hook; returns
    the path and the positions, HP and deaths of that arena, captured from the env."""
    env = VectorArena(2, seed=seed, autoreset=autoreset)
    home, away = HeuristicBot(), RandomBot(seed)
    recorder = EpisodeRecorder(out_dir, slot=1)
    obs, mask = env.reset(), env.action_mask()
    pos, hp, died, written = [], [], [], []
    acts = np.zeros((12, 5), np.int64)
    h, a = np.arange(12) % 6 < 3, np.arange(12) % 6 >= 3
    for _ in range(env.config.max_steps):
        acts[h], acts[a] = home(obs[h], None, mask[h]), away(obs[a], None, mask[a])
        batch = env.step(acts)
        state = batch.info["final_state"] if batch.episode_start[6] else env.state
        pos.append(state.pos[1].copy())
        hp.append(state.hp[1].copy())
        died.append(batch.info["events"].died[1].copy())
        path = recorder.after_step(env, batch)
        if path is not None:
            written.append(path)
        obs, mask = batch.obs, batch.action_mask
    assert len(written) == 1 and recorder.paths == written
    recorder.wait()  # written in the background
    return written[0], np.array(pos), np.array(hp), np.array(died)


def test_recording_holds_the_episode(tmp_path):
    path, pos, hp, died = play_and_capture(tmp_path, autoreset=True)
    data = read(path)
    p = paths("")
    units = data[p["units"]]
    steps = column(units, "step")
    assert steps == list(range(1, 151))
    positions = np.array(column(units, "Points2D:positions"))
    assert positions.shape == (150, 6, 2)
    np.testing.assert_allclose(positions, pos[:, :6], atol=1e-4)  # incl. the last step
    trails = np.array(column(data[p["trails"]], "LineStrips2D:strips"))
    assert trails.shape == (150, 6, 10, 2)  # every unit's last 10 positions, newest last
    np.testing.assert_allclose(trails[:, :, -1], pos[:, :6], atol=1e-4)
    np.testing.assert_allclose(trails[20:, :, 0], pos[11:-9, :6], atol=1e-4)
    np.testing.assert_allclose(np.array(column(data[p["hp"]], "Scalars:scalars")), hp,
                               atol=1e-4)
    labels = column(units, "Points2D:labels")
    assert labels[0][0].startswith("home_0 ")
    assert len(column(data[p["rewards/home_0"]], "Scalars:scalars")) == 150
    names = column(data[p["rewards/home_0"]], "SeriesLines:names", timed=False)
    assert names == [reward_series(arena.DEFAULT.subrewards)]  # the default game's
    # Every death that happened is in the event log, at its step.
    assert died.any(), "pick a SEED in which somebody dies"
    texts = [row[0] for row in column(data[p["events"]], "TextLog:text")]
    ev_steps = column(data[p["events"]], "step")
    for t, e in zip(*np.nonzero(died), strict=True):
        name = (*UNIT_NAMES, "home_statue", "away_statue")[e]
        assert (t + 1, f"DEATH {name} died") in set(zip(ev_steps, texts, strict=True))
    assert any(x.startswith("KILL ") for x in texts)
    assert any(x.startswith("ATTACK ") for x in texts)
    assert texts[-1].startswith("END ")
    props = data["/__properties/episode"][0]
    assert props.column("slot").to_pylist() == [[1]]
    assert props.column("episode").to_pylist() == [[0]]
    assert "/__properties/config" in data


def test_autoreset_and_plain_batches_record_the_same(tmp_path):
    a, *_ = play_and_capture(tmp_path / "a", autoreset=True)
    b, *_ = play_and_capture(tmp_path / "b", autoreset=False)
    pa = column(read(a)[paths("")["units"]], "Points2D:positions")
    pb = column(read(b)[paths("")["units"]], "Points2D:positions")
    assert pa == pb
    ids = {RrdReader(x).recordings()[0].recording_id for x in (a, b)}
    assert len(ids) == 2, "every recording has its own id"


def test_rerun_verify_accepts_the_file_and_the_blueprint_is_embedded(tmp_path):
    path = write_recording(tmp_path / "e.rrd", play_episode(HeuristicBot(), seed=0))
    res = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1
    assert reader.blueprints()[0].application_id == reader.recordings()[0].application_id
    assert len(list(reader.stream(store=reader.blueprints()[0]))) > 5


CRASH = """
import os, signal
import replays.blueprint as bp
from replays import play_episode, write_recording
from selfplay.bots import HeuristicBot

real = bp._send_series
def send_then_die(rec, p, buf):
    real(rec, p, buf)
    rec.flush()
    os.kill(os.getpid(), signal.SIGKILL)
bp._send_series = send_then_die
write_recording({path!r}, play_episode(HeuristicBot(), seed=0))
"""


def test_a_killed_process_leaves_no_file_under_the_final_name(tmp_path):
    final = tmp_path / "crash.rrd"
    res = subprocess.run([sys.executable, "-c", CRASH.format(path=str(final))], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert not final.exists()
    leftovers = os.listdir(tmp_path)
    probe = _unnamed_file(tmp_path)
    if probe is not None:  # unnamed files (O_TMPFILE): the killed writer left nothing
        os.close(probe)
        assert leftovers == []
        dead = tmp_path / ".crash.rrd.999999999.dead00.part"  # as a writer without them would
        dead.write_bytes(b"cut short")
    else:
        assert leftovers and all(n.startswith(".crash.rrd.") and n.endswith(".part")
                                 for n in leftovers)
    # The next write into the folder removes what a dead writer left, not a live one's.
    live = tmp_path / f".other.rrd.{os.getpid()}.abc123.part"
    live.write_bytes(b"in progress")
    write_recording(tmp_path / "next.rrd", play_episode(HeuristicBot(), seed=0))
    assert sorted(os.listdir(tmp_path)) == sorted(["next.rrd", live.name])
    assert RrdReader(tmp_path / "next.rrd").recordings()  # linked in whole, readable


def test_disabled_recording_writes_nothing(tmp_path, monkeypatch):
    env = VectorArena(1, seed=0, autoreset=False)
    off = EpisodeRecorder(tmp_path / "flag", enabled=False)
    env.reset()
    for _ in range(env.config.max_steps):
        assert off.after_step(env, env.step(np.zeros((6, 5), np.int64))) is None
    assert not (tmp_path / "flag").exists() and off.paths == []
    assert record_episodes(HeuristicBot(), out_dir=tmp_path / "f2", enabled=False) == []
    monkeypatch.setenv("RERUN", "off")
    assert not EpisodeRecorder(tmp_path / "env").enabled
    assert write_recording(tmp_path / "env" / "x.rrd", play_episode(HeuristicBot())) is None
    assert record_episodes(HeuristicBot(), out_dir=tmp_path / "env") == []
    pz = RecordingParallelEnv(arena.parallel_env(max_cycles=5), tmp_path / "pz")
    pz.reset(seed=0)
    while pz.agents:
        pz.step({a: np.zeros(5, np.int64) for a in pz.agents})
    assert not any(tmp_path.iterdir())


def test_side_by_side_in_one_recording(tmp_path):
    expert = play_episode(HeuristicBot(), seed=1)
    inferred = play_episode(RandomBot(1), seed=1)
    path = write_recording(tmp_path / "cmp.rrd", {"expert": expert, "inferred": inferred})
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    data = read(path)
    for label, buf in (("expert", expert), ("inferred", inferred)):
        got = np.array(column(data[paths(f"/{label}")["units"]], "Points2D:positions"))
        np.testing.assert_allclose(got, buf.pos[:buf.n, :6], atol=1e-4)
        assert f"/__properties/episode_{label}" in data
    assert not np.allclose(expert.pos[-1], inferred.pos[-1])
    with pytest.raises(ValueError, match="labels"):
        write_recording(tmp_path / "bad.rrd", {"": expert, "b": inferred})


def test_pettingzoo_wrapper_records_every_nth_episode(tmp_path):
    env = RecordingParallelEnv(arena.parallel_env(max_cycles=12), tmp_path, every=2)
    assert env.possible_agents == list(UNIT_NAMES)
    for seed in range(3):
        env.reset(seed=seed)
        while env.agents:
            env.step({a: env.action_space(a).sample() for a in env.agents})
    env.close()  # waits for the background writer
    assert [p.name for p in env.paths] == ["episode_00000.rrd", "episode_00002.rrd"]
    assert sorted(os.listdir(tmp_path)) == ["episode_00000.rrd", "episode_00002.rrd"]
    data = read(env.paths[1])
    assert column(data[paths("")["units"]], "step") == list(range(1, 13))
    assert data["/__properties/episode"][0].column("seed").to_pylist() == [[2]]
    # A reset in the middle of an episode drops it; the next one is recorded with its seed.
    env = RecordingParallelEnv(arena.parallel_env(max_cycles=6), tmp_path / "mid")
    env.reset(seed=9)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    env.reset(seed=4)
    while env.agents:
        env.step({a: env.action_space(a).sample() for a in env.agents})
    env.close()
    assert [p.name for p in env.paths] == ["episode_00000.rrd"]
    data = read(env.paths[0])
    assert data["/__properties/episode"][0].column("seed").to_pylist() == [[4]]
    assert column(data[paths("")["units"]], "step") == list(range(1, 7))


def test_many_recordings_keep_threads_flat(tmp_path):
    buf = play_episode(HeuristicBot(), seed=0)
    write_recording(tmp_path / "warm.rrd", buf)
    before = len(os.listdir("/proc/self/task"))
    for i in range(40):
        write_recording(tmp_path / f"{i % 2}.rrd", buf)
    assert len(os.listdir("/proc/self/task")) <= before + 2 * 16 + 2  # one sweep interval


def test_cli_records_bots_and_a_policy(tmp_path):
    from selfplay.checkpoint import save_policy
    from selfplay.policy import ContextualActorCritic

    ckpt = save_policy(tmp_path / "p.pt", ContextualActorCritic(64, 2, arena.ACTION_NVEC,
                                                                (16,), seed=0),
                       {"subreward_names": ["dmg", "heal"], "note": "test"})
    cmd = [sys.executable, "-m", "replays", "record", "--episodes", "1", "--seed", "5"]
    res = subprocess.run(cmd + ["--out", str(tmp_path / "a"), "--policy", str(ckpt),
                                "--weights", "0.8,0.2", "--bots", "random"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    path = tmp_path / "a" / "episode_0000_seed5.rrd"
    assert f"rerun {path}" in res.stdout
    data = read(path)
    assert data["/__properties/policy"][0].column("note").to_pylist() == [["test"]]
    weights = np.array(column(data[paths("")["rewards/home_0"]], "Scalars:scalars"))[:, 3:]
    np.testing.assert_allclose(weights, np.tile([0.8, 0.2], (150, 1)), atol=1e-6)
    bad = subprocess.run(cmd + ["--out", str(tmp_path / "b"), "--weights", "0.5,0.6"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "summing to 1" in bad.stderr
    helptext = subprocess.run([sys.executable, "-m", "replays", "record", "--help"], cwd=ROOT,
                              capture_output=True, text=True, timeout=60).stdout
    for option in ("--policy", "--weights", "--units", "--bots", "--episodes", "--seed",
                   "--preset", "--out", "--name"):
        assert option in helptext


def test_background_writer_matches_direct_writes_and_reports_failures(tmp_path):
    bufs = [play_episode(HeuristicBot(), seed=s) for s in range(3)]
    writer = BackgroundWriter(max_pending=1)  # the queue is full at once: submit must block
    queued = [writer.submit(tmp_path / f"bg{i}.rrd", b) for i, b in enumerate(bufs)]
    direct = write_recording(tmp_path / "direct.rrd", bufs[2])
    writer.wait()
    assert writer.pending == 0 and all(p.exists() for p in queued)
    got = column(read(queued[2])[paths("")["units"]], "Points2D:positions")
    assert got == column(read(direct)[paths("")["units"]], "Points2D:positions")
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".part")]
    (tmp_path / "not_a_dir").write_text("x")
    writer.submit(tmp_path / "not_a_dir" / "x.rrd", bufs[0])
    with pytest.raises(RecordingError, match="not_a_dir"):
        writer.wait()
    writer.wait()  # reported once; the writer goes on working
    assert writer.submit(tmp_path / "after.rrd", bufs[0]).name == "after.rrd"
    writer.close()
    assert (tmp_path / "after.rrd").exists()


def test_background_writer_outlives_its_process(tmp_path):
    buf = play_episode(HeuristicBot(), seed=0)
    writer = BackgroundWriter()
    writer.submit(tmp_path / "first.rrd", buf)
    writer.wait()
    pid = writer.process_id
    os.kill(pid, signal.SIGSTOP)  # the job below is surely pending when the process dies
    writer.submit(tmp_path / "lost.rrd", buf)
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(RecordingError, match="lost.rrd"):
        writer.wait()  # fails, does not hang
    assert not (tmp_path / "lost.rrd").exists()
    writer.submit(tmp_path / "again.rrd", buf)  # a new process takes over
    writer.close()
    assert writer.process_id is None and (tmp_path / "again.rrd").exists()


def test_episode_buffer_round_trips_through_bytes():
    buf = play_episode(HeuristicBot(), seed=SEED, info={"policy": {"name": "bots"}, "seed": 7})
    copy = EpisodeBuffer.from_bytes(buf.to_bytes())
    assert copy.n == buf.n == 150 and copy.info == buf.info and copy.config == buf.config
    for name in EpisodeBuffer._ARRAYS:
        np.testing.assert_array_equal(getattr(copy, name)[:150], getattr(buf, name)[:150])
    assert copy.events == buf.events and any(e[2].startswith("DEATH") for e in buf.events)
    with pytest.raises(ValueError, match="left over"):
        EpisodeBuffer.from_bytes(buf.to_bytes() + b"x")


def test_relative_folders_resolve_where_the_caller_is(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rec = EpisodeRecorder("rel")  # background writer: its process runs elsewhere
    env = VectorArena(1, seed=0)
    obs, mask = env.reset(), env.action_mask()
    bot = HeuristicBot()
    for _ in range(env.config.max_steps):
        b = env.step(bot(obs, None, mask))
        rec.after_step(env, b)
        obs, mask = b.obs, b.action_mask
    rec.wait()
    assert rec.paths and all(p.is_absolute() and p.exists() for p in rec.paths)
    assert rec.paths[0].parent == tmp_path / "rel"


def test_files_get_the_permissions_of_the_umask(tmp_path):
    from arena.atomic import atomic_write_text

    old = os.umask(0o027)
    try:
        text = atomic_write_text(tmp_path / "a.txt", "x")
        rrd = write_recording(tmp_path / "e.rrd", play_episode(HeuristicBot(), seed=0))
    finally:
        os.umask(old)
    assert text.stat().st_mode & 0o777 == 0o640
    assert rrd.stat().st_mode & 0o777 == 0o640


def test_time_series_replay_of_any_batched_env(tmp_path):
    """replays.series on the navigation task (an env with nothing to draw): every step's
    sub-rewards, reward and actions land in the file, per episode label."""
    from arena.navigation import NavConfig, VectorNavigation
    from replays.series import play_series, write_series
    from selfplay.policy import ContextualActorCritic

    env = VectorNavigation(2, NavConfig(dims=2, num_goals=2))
    net = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    eps = {f"w{i}": play_series(env, net.act, w, seed=i)
           for i, w in enumerate(([1.0, 0.0], [0.2, 0.8]))}
    for ep in eps.values():
        np.testing.assert_allclose(ep.rewards, ep.subrewards @ ep.weights, rtol=1e-5,
                                   atol=1e-6)
    path = write_series(tmp_path / "nav.rrd", eps)
    data = read(path)
    for label, ep in eps.items():
        got = np.array(column(data[f"/{label}/subrewards/{ep.subreward_names[1]}"],
                              "Scalars:scalars")).ravel()
        np.testing.assert_allclose(got, ep.subrewards[:, 1], rtol=1e-6)
        assert column(data[f"/{label}/reward"], "step") == list(range(len(ep.rewards)))
    assert not list(tmp_path.glob(".*.part"))
    with pytest.raises(ValueError, match="expected 2 values"):
        play_series(env, net.act, [1.0, 0.0, 0.0])
