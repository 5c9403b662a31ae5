"""A recording killed with SIGKILL in the middle of a match keeps every match it finished:
the parts load, nothing is half-written, and ``python -m irl.record recover`` merges them."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import arena
from irl.demos import PART_GLOB, load_demos, parts_folder
from irl.record import RecordDemosParallel
from irl.record.__main__ import main as record_main
from selfplay.bots import HeuristicBot

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import sys
import arena
from irl.record import RecordDemosParallel
from selfplay.bots import HeuristicBot

bot = HeuristicBot()
env = RecordDemosParallel(arena.parallel_env(max_cycles=20), sys.argv[1],
                          units=["home_0", "away_0"], others=bot,
                          players=lambda match, unit: 2 * match + (unit == "away_0"))
match = 0
while True:  # until killed
    obs, infos = env.reset(seed=match)
    while env.agents:
        obs, _, _, _, infos = env.step(env.act(bot, obs, infos))
    print(f"finished {match}", flush=True)
    match += 1
"""


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """A child recording matches, killed with SIGKILL after it said it finished three."""
    out = tmp_path_factory.mktemp("crash") / "players.npz"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(out)], cwd=ROOT,
                             stdout=subprocess.PIPE, text=True)  # fmt: skip
    announced = -1
    try:
        for line in child.stdout:
            announced = int(line.split()[1])
            if announced >= 2:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)  # our own child, by its id
        child.wait()
    assert child.returncode == -signal.SIGKILL
    return out, announced


def test_every_finished_match_survives_a_kill(killed: tuple[Path, int]) -> None:
    out, announced = killed
    folder = parts_folder(out)
    assert not out.exists()  # the merge never ran
    parts = sorted(folder.glob(PART_GLOB))
    for part in parts:  # each one whole: written elsewhere, then renamed into place
        assert load_demos(part).metadata["schema_version"] == 2
    d = load_demos(folder)
    matches = sorted(set(d.matches.tolist()))
    # Every match announced is there (it was on disk before the child said so), in order,
    # and nothing else: at most the matches finished between the last line and the kill.
    assert matches == list(range(len(matches))) and len(matches) > announced
    assert len(parts) == len(matches)
    np.testing.assert_array_equal(d.users, 2 * d.matches + (d.units == 3))


def test_recover_merges_the_parts_and_leaves_nothing_behind(killed: tuple[Path, int],
                                                             capsys) -> None:
    out, _ = killed
    folder = parts_folder(out)
    episodes = load_demos(folder).num_episodes
    # A write cut short leaves a hidden temporary file: never read, removed with the parts.
    (folder / ".part_000999.npz.dead.tmp").write_bytes(b"PK\x03\x04 half an archive")
    with pytest.raises(FileExistsError, match="recover"):  # never mixed with a new session
        RecordDemosParallel(arena.parallel_env(), out)
    assert record_main(["recover", str(out)]) == 0
    assert f"recovered {episodes} episodes" in capsys.readouterr().out
    assert load_demos(out).num_episodes == episodes
    assert not folder.exists()
    assert [p.name for p in out.parent.iterdir()] == [out.name]
    assert record_main(["recover", str(out)]) == 2  # nothing left to recover
    assert "no parts to recover" in capsys.readouterr().err


def test_parts_of_two_recordings_do_not_merge(tmp_path: Path) -> None:
    bot = HeuristicBot()
    for name, steps in (("a.npz", 5), ("b.npz", 6)):
        env = RecordDemosParallel(arena.parallel_env(max_cycles=steps), tmp_path / name,
                                  units=["home_0"], others=bot)  # fmt: skip
        obs, infos = env.reset(seed=0)
        while env.agents:
            obs, _, _, _, infos = env.step(env.act(bot, obs, infos))
        # never closed, as if killed: the part stays unmerged
    shutil.copy(parts_folder(tmp_path / "b.npz") / "part_000000.npz",
                parts_folder(tmp_path / "a.npz") / "part_000001.npz")
    with pytest.raises(ValueError, match=r"\['env_config'\] differ"):
        load_demos(parts_folder(tmp_path / "a.npz"))
