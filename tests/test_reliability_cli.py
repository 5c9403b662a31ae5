"""Issue 24, the command lines: every bad argument, output location and input is refused
with exit code 2 and one line naming it, before any work; a result set is written whole,
replaced whole (--overwrite) and never mixed by two runs at once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from arena.navigation import NavConfig, VectorNavigation
from arena.outputs import MARKER, ResultFolder
from irl.demos import save_demos
from irl.infer import main as infer_main
from irl.population import record_population
from irl.response.__main__ import main as response_main
from irl.trajectories import env_config_dict
from selfplay.checkpoint import save_policy
from selfplay.policy import ContextualActorCritic

ROOT = Path(__file__).resolve().parents[1]
NAV = NavConfig(dims=2, num_goals=2, max_steps=20)


def nav_factory(n: int) -> VectorNavigation:
    return VectorNavigation(n, NAV)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A navigation policy, its response model and two players' demonstrations."""
    root = tmp_path_factory.mktemp("inputs")
    env = nav_factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=2)
    meta = {"observation_names": list(env.observation_names),
            "subreward_names": list(env.subreward_names), "env_config": env_config_dict(env)}
    policy = save_policy(root / "pol.pt", pol, meta)
    response = root / "models" / "pol.response.npz"  # not beside the policy: given
    assert response_main(["--policy", str(policy), "--out", str(response), "--episodes", "6",
                          "--grid", "5", "--degree", "2", "--no-progress"]) == 0
    pop = record_population(pol, nav_factory, np.array([[0.2, 0.8], [0.7, 0.3]]), episodes=5,
                            seed=0, user_ids=[4, 9])
    demos = save_demos(root / "demos.npz", pop.trajectories)
    # The same episodes, the metadata also listing user 11, who has none.
    with np.load(demos, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    head = json.loads(str(arrays["metadata_json"]))
    head["user_ids"].append(11)
    head["user_names"].append("eleven")
    arrays["metadata_json"] = np.array(json.dumps(head))
    listed = root / "listed.npz"
    np.savez(listed, **arrays)
    return {"policy": policy, "response": response, "demos": demos, "listed": listed,
            "root": root}


def _args(inputs: dict[str, Path], out: Path, *more: str) -> list[str]:
    return ["--policy", str(inputs["policy"]), "--demos", str(inputs["demos"]), "--out",
            str(out), "--no-progress", *more]


def _refused(capsys: pytest.CaptureFixture, call, *said: str) -> str:
    """``call()`` exits 2 (returned or raised by argparse) with one line naming the fault."""
    try:
        code = call()
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    for text in said:
        assert text in err, err
    return err


@pytest.mark.parametrize(("more", "said"), [
    (("--shard-size", "0"), "shard_size must be a positive"),
    (("--shard-size", "-2"), "shard_size must be a positive"),
    (("--refine", "-2"), "--refine must be >= 0"),
    (("--users", "4", "4"), "--users lists [4] more than once"),
    (("--users", "4", "7"), "--users [7]: no episodes"),
    (("--learner-unit", "9"), "--learner-unit 9: expected 0"),
    (("--response-grid", "3"), "degree 3 needs at least 4"),
    (("--refine", "2", "--preset", "derk"), "expected --method amortised"),
    (("--response", "missing.npz"), "missing.npz: no response model"),
])
def test_infer_refuses_bad_arguments_before_any_work(inputs, tmp_path, capsys, more, said):
    out = tmp_path / "out"
    _refused(capsys, lambda: infer_main(_args(inputs, out, *more)), said)
    assert not out.exists()


def test_infer_refuses_an_output_that_is_a_file_or_not_writable(inputs, tmp_path, capsys):
    _refused(capsys, lambda: infer_main(_args(inputs, inputs["demos"])), "is a file")
    _refused(capsys, lambda: infer_main(_args(inputs, Path("/proc/crlirl/out"))),
             "cannot write in /proc")
    if os.geteuid() != 0:  # root writes anywhere: the mode bits say nothing to it
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        _refused(capsys, lambda: infer_main(_args(inputs, locked / "out")), "cannot write")


def test_a_user_listed_without_episodes_is_named(inputs, tmp_path, capsys):
    args = _args(inputs, tmp_path / "out", "--response", str(inputs["response"]))
    args[3] = str(inputs["listed"])
    assert infer_main(args) == 0
    assert "users [11] are listed" in capsys.readouterr().err
    summary = json.loads((tmp_path / "out" / "recovered_weights.json").read_text())["summary"]
    assert any("[11]" in n for n in summary["coplayers"]["notes"])


def test_results_are_replaced_whole_or_not_at_all(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    assert infer_main(_args(inputs, out, "--response", str(inputs["response"]))) == 0
    assert (out / "intervals.png").exists() and (out / MARKER).exists()
    before = (out / "recovered_weights.json").read_bytes()
    _refused(capsys, lambda: infer_main(_args(inputs, out, "--method", "gradient",
                                              "--iterations", "2")), "already holds results",
             "--overwrite")
    assert (out / "recovered_weights.json").read_bytes() == before
    # --overwrite: the gradient run's set replaces the amortised one whole.
    assert infer_main(_args(inputs, out, "--method", "gradient", "--iterations", "2",
                            "--overwrite")) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "intervals.png" not in names and "convergence_user_4.png" in names
    # Nothing of the staging is left beside it; a folder of other files is never replaced.
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.lock", "out"]
    _refused(capsys, lambda: infer_main(_args(inputs, inputs["root"], "--overwrite")),
             "not results of this tool")
    # An input inside the folder --overwrite replaces is refused too.
    own = out / "own.response.npz"
    own.write_bytes(inputs["response"].read_bytes())
    _refused(capsys, lambda: infer_main(_args(inputs, out, "--overwrite", "--response",
                                              str(own))), "lies inside it")


def test_response_models_simulated_by_infer_are_part_of_the_set(inputs, tmp_path):
    out = tmp_path / "out"
    assert infer_main(_args(inputs, out, "--response-episodes", "3", "--response-grid",
                            "4")) == 0
    assert (out / "response_model.npz").exists()
    summary = json.loads((out / "recovered_weights.json").read_text())["summary"]
    assert summary["response"] == [str(out / "response_model.npz")]


def test_a_design_given_is_simulated_even_for_a_policy_with_shipped_models(tmp_path, capsys):
    """--response-grid on the shipped policy simulates that design; the shipped 41 x 256
    models were once used instead while the summary named a file never written."""
    from arena import VectorArena
    from irl.shipped import DEFAULT_POLICY
    from selfplay.bots import HeuristicBot
    from selfplay.checkpoint import ContextualPolicy
    from selfplay.training import policy_arena_config

    policy = ContextualPolicy.load(DEFAULT_POLICY)
    config = policy_arena_config(policy)
    pop = record_population(policy, lambda n: VectorArena(n, config), np.array([[0.8, 0.2]]),
                            episodes=2, seed=0, bot=HeuristicBot())
    demos = save_demos(tmp_path / "demos.npz", pop.trajectories)
    out = tmp_path / "out"
    assert infer_main(["--demos", str(demos), "--out", str(out), "--response-grid", "5",
                       "--response-episodes", "2", "--returns-only", "--no-progress"]) == 0
    assert "a design of your own given: simulating one (5 design points" in capsys.readouterr().out
    summary = json.loads((out / "recovered_weights.json").read_text())["summary"]
    assert summary["response"] == [str(out / "response_model.npz")]
    assert [(i["grid"], i["episodes"]) for i in summary["response_info"]] == [(5, 2)]
    assert (out / "response_model.npz").exists()


def test_a_second_run_to_a_locked_folder_fails_at_once(inputs, tmp_path):
    """A real second process: while this one holds --out, it exits 2 naming the lock."""
    out = tmp_path / "out"
    with ResultFolder(out, tool="test") as held:
        (held.path / "recovered_weights.json").write_text("{}")
        res = subprocess.run([sys.executable, "-m", "irl.infer", *_args(inputs, out),
                              "--response", str(inputs["response"])], cwd=ROOT,
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 2, res.stderr
        assert "another run is writing there" in res.stderr and ".out.lock" in res.stderr
        assert not out.exists()
        held.commit()
    assert json.loads((out / "recovered_weights.json").read_text()) == {}


def test_two_concurrent_runs_never_mix_their_files(inputs, tmp_path):
    """Two real processes to one --out at once: each finishes (one after the other) or
    fails clearly, and the folder holds exactly one run's whole set."""
    out = tmp_path / "out"
    amortised = [*_args(inputs, out), "--overwrite", "--response", str(inputs["response"])]
    gradient = [*_args(inputs, out), "--overwrite", "--method", "gradient", "--iterations",
                "2"]
    procs = [subprocess.Popen([sys.executable, "-m", "irl.infer", *a], cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for a in (amortised, gradient)]
    results = [(p.wait(timeout=300), p.communicate()[1]) for p in procs]
    assert any(code == 0 for code, _ in results), results
    for code, err in results:
        assert code == 0 or (code == 2 and "another run is writing there" in err), err
    names = {p.name for p in out.iterdir()}
    method = json.loads((out / "recovered_weights.json").read_text())["summary"].get("method")
    if method == "amortised":
        assert "intervals.png" in names and not any(n.startswith("convergence") for n in names)
    else:
        assert "intervals.png" not in names and "convergence_user_4.png" in names
    assert not [p for p in tmp_path.iterdir() if p.name.endswith((".partial", ".old"))]


def test_response_cli_checks_its_output_and_design_first(inputs, tmp_path, capsys):
    base = ["--policy", str(inputs["policy"]), "--episodes", "3", "--no-progress"]
    _refused(capsys, lambda: response_main([*base, "--out", str(tmp_path)]), "is a folder")
    _refused(capsys, lambda: response_main([*base, "--out", str(tmp_path / "r.npz"), "--grid",
                                            "3"]), "degree 3 needs at least 4")
    _refused(capsys, lambda: response_main([*base, "--out", str(tmp_path / "r.npz"), "--grid",
                                            "2500"]), "expected at most 2,000 points: grid <= 2000")
    _refused(capsys, lambda: response_main([*base, "--out", str(tmp_path / "r.npz"),
                                            "--learner-unit", "9"]), "--learner-unit 9")
    assert not (tmp_path / "r.npz").exists()


def test_a_design_too_large_for_its_k_is_refused_with_the_grid_that_fits():
    """The lattice grows as grid^(K-1): the default 41 per axis is 12,341 points for K = 4
    and 1.2 million for K = 6 (fruit-tree), which would simulate for days."""
    from irl.infer_options import check_design
    from irl.response import DesignConfig
    from irl.response.design import design_size, finest_grid, lattice_grid

    check_design(DesignConfig(grid=21), 4)  # 1,771 points
    with pytest.raises(ValueError, match=r"1,221,759 design points for K = 6.*grid <= 9 "
                                         r"\(1,287 points\)"):
        check_design(DesignConfig(), 6)
    for k in (2, 3, 4, 6):
        grid = finest_grid(k)
        assert design_size(k, grid) <= 2000 < design_size(k, grid + 1)
    assert [lattice_grid(k) for k in (3, 4, 5, 6)] == [21, 21, 13, 9]  # the CLIs' default



def test_a_simulated_design_takes_the_lattice_for_its_k_unless_a_grid_is_given():
    """irl.infer's model of its own: 41 points for K = 2, 21 per axis for K = 3 (231 points,
    not the 861 of 41 per axis: four-room-v0's first run simulated for 10 minutes), and
    within the size limit beyond; a grid given wins."""
    from irl.infer import parse_options
    from irl.infer_options import check_design

    opts = parse_options(["--demos", "d.npz", "--out", "o"])
    assert [opts.design_config(k).grid for k in (2, 3, 4, 6)] == [41, 21, 21, 9]
    for k in (2, 3, 4, 6):
        check_design(opts.design_config(k), k)
    given = parse_options(["--demos", "d.npz", "--out", "o", "--response-grid", "5"])
    assert given.design_config(3).grid == 5
    given = parse_options(["--demos", "d.npz", "--out", "o", "--design", "grid=7"])
    assert given.design_config(6).grid == 7


def test_diagnose_and_demo_check_first_and_replace_whole(inputs, tmp_path, capsys):
    from irl.demo import main as demo_main
    from irl.diagnose import main as diagnose_main

    base = ["--policy", str(inputs["policy"]), "--episodes", "3", "--no-progress"]
    _refused(capsys, lambda: diagnose_main([*base, "--grid", "3", "--out", str(tmp_path / "d")]),
             "degree 3 needs at least 4")
    assert diagnose_main([*base, "--grid", "3", "--degree", "1", "--out",
                          str(tmp_path / "d")]) == 0
    _refused(capsys, lambda: diagnose_main([*base, "--grid", "3", "--degree", "1", "--out",
                                            str(tmp_path / "d")]), "already holds results")
    assert diagnose_main([*base, "--grid", "3", "--degree", "1", "--out", str(tmp_path / "d"),
                          "--overwrite"]) == 0
    _refused(capsys, lambda: demo_main(["--out", str(inputs["demos"])]), "is a file")
    _refused(capsys, lambda: demo_main(["--grid", "3"]), "degree 3 needs at least 4")


@pytest.mark.parametrize(("argv", "said"), [
    (("--out", "FILE"), "is a file, expected a folder"),
    (("--out", "/proc/crlirl/run"), "cannot write in /proc"),
    (("--eval-every", "-1"), "--eval-every: expected an integer >= 0"),
    (("--hidden", "0"), "--hidden: expected positive layer widths"),
    (("--seed", "-3"), "--seed: expected an integer >= 0"),
])
def test_train_refuses_before_building_anything(inputs, tmp_path, capsys, argv, said):
    from selfplay.train import main as train_main

    argv = [str(inputs["demos"]) if a == "FILE" else a for a in argv]
    if "--out" not in argv:
        argv = ["--out", str(tmp_path / "run"), *argv]
    _refused(capsys, lambda: train_main(argv), said)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("argv", "said"), [
    (("--out", "FILE"), "is a file, expected a folder"),
    (("--seed", "-1"), "--seed: expected an integer >= 0"),
    (("--name", "a/b"), "--name: expected a plain file name prefix"),
    (("--episodes", "0"), "--episodes: expected a positive number"),
])
def test_replay_record_refuses_with_exit_2(inputs, tmp_path, capsys, argv, said):
    from replays.__main__ import main as replay_main

    argv = [str(inputs["demos"]) if a == "FILE" else a for a in argv]
    if "--out" not in argv:
        argv = ["--out", str(tmp_path / "rec"), *argv]
    _refused(capsys, lambda: replay_main(["record", *argv]), said)
    assert not (tmp_path / "rec").exists()
