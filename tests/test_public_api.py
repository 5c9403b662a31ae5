"""The front door: the nouns a user needs at each package's top, cheap to import, one call
from demonstrations to posteriors, a Posterior that writes itself as a table, and the
inference command line built from its option dataclass."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import irl
from arena import VectorArena
from irl.amortised import AmortisedConfig
from irl.infer_options import InferOptions
from irl.population import record_population
from irl.shipped import DEFAULT_POLICY, response_files
from selfplay.bots import HeuristicBot
from selfplay.training import load_arena_policy, policy_arena_config


def test_every_name_irl_exports_resolves() -> None:
    for name in irl.__all__:
        assert getattr(irl, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        irl.nothing  # noqa: B018


def test_the_numpy_estimator_imports_without_torch_tqdm_or_physics() -> None:
    code = ("import sys, irl.amortised, irl.response; from irl.response import ResponseModel; "
            "print(sorted(m for m in ('torch', 'tqdm', 'pymunk') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    assert out.strip() == "[]"


@pytest.fixture(scope="module")
def v2_players(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """Three players of the shipped policy against heuristic bots, 24 episodes each."""
    policy = load_arena_policy(DEFAULT_POLICY)
    config = policy_arena_config(policy)
    w = np.array([[0.9, 0.1], [0.15, 0.85], [0.5, 0.5]])
    pop = record_population(policy, lambda n: VectorArena(n, config), w, 24, seed=11,
                            user_ids=[7, 3, 5], bot=HeuristicBot())  # fmt: skip
    path = irl.save_demos(tmp_path_factory.mktemp("demos") / "players.npz", pop.trajectories)
    return path, w


def test_infer_weights_from_a_file_uses_the_shipped_models(v2_players, tmp_path: Path) -> None:
    path, w = v2_players
    assert len(response_files(DEFAULT_POLICY)) == 2  # sampling and greedy ship beside it
    post = irl.infer_weights(path)
    assert list(post.players) == [3, 5, 7]  # every user, sorted by id
    assert post.subreward_names == ("damage_to_units", "hp_healed")
    assert post.levels == ("sampled", "greedy")
    truth = {7: w[0], 3: w[1], 5: w[2]}
    for j, u in enumerate(post.players):
        assert abs(post.mean[j, 0] - truth[int(u)][0]) < 0.25
    # The table: the CLI's column names, one row per player, written atomically.
    cols = post.columns()
    assert list(cols)[:5] == ["user_id", "w_hat_damage_to_units", "lower_damage_to_units",
                              "upper_damage_to_units", "sd_damage_to_units"]
    assert {"episodes", "wide", "p_sampled", "p_greedy"} <= set(cols)
    out = post.to_csv(tmp_path / "weights.csv")
    rows = list(csv.DictReader(out.open()))
    assert [int(r["user_id"]) for r in rows] == [3, 5, 7]
    assert float(rows[0]["w_hat_damage_to_units"]) == post.mean[0, 0]
    assert rows[0]["wide"] in ("True", "False") and int(rows[0]["episodes"]) == 24
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
    pd = pytest.importorskip("pandas")
    df = post.to_dataframe()
    assert isinstance(df, pd.DataFrame) and list(df.index) == [3, 5, 7]
    assert df.loc[7, "w_hat_damage_to_units"] == post.mean[2, 0]


def test_a_loaded_shipped_policy_finds_its_models_by_its_hash(v2_players) -> None:
    from selfplay.checkpoint import ContextualPolicy

    path, _ = v2_players
    by_file = irl.infer_weights(path)
    by_object = irl.infer_weights(path, policy=ContextualPolicy.load(DEFAULT_POLICY))
    np.testing.assert_array_equal(by_object.mean, by_file.mean)
    assert by_object.levels == ("sampled", "greedy")  # the shipped pair, nothing simulated


def test_infer_weights_in_memory_with_users_and_config(v2_players) -> None:
    path, _ = v2_players
    demos = irl.load_demos(path)
    post = irl.infer_weights(demos, users=[7, 3], config=AmortisedConfig(level=0.5))
    full = irl.infer_weights(demos, config=AmortisedConfig(level=0.5))
    assert list(post.players) == [7, 3] and post.level == 0.5
    np.testing.assert_array_equal(post.mean[0], full.mean[2])  # rows independent of others
    assert len(post.select(np.array([1]))) == 1 and post.select(np.array([1])).players == [3]
    with pytest.raises(ValueError, match=r"users \[99\] have no episodes"):
        irl.infer_weights(demos, users=[99])
    with pytest.raises(ValueError, match="listed twice"):
        irl.infer_weights(demos, users=[3, 3])


def test_infer_weights_refuses_a_policy_of_another_game(v2_players) -> None:
    from irl.shipped import PAPER_PAIR_POLICY

    path, _ = v2_players
    with pytest.raises(ValueError, match="subreward_names"):
        irl.infer_weights(path, policy=PAPER_PAIR_POLICY)


def test_infer_options_take_every_estimator_setting_and_the_old_flags() -> None:
    from irl.infer import build_parser

    def parse(*argv: str) -> InferOptions:
        from arena.cli import from_namespace

        return from_namespace(InferOptions, build_parser().parse_args(
            ["--demos", "d.npz", "--out", "o", *argv]))  # fmt: skip

    opts = parse("--amortised", "covariance=pooled", "samples=64", "--level", "0.8")
    assert opts.amortised_config() == AmortisedConfig(covariance="pooled", samples=64, level=0.8)
    assert opts.chosen_method() == "amortised" and opts.policy == str(DEFAULT_POLICY)
    opts = parse("--response-episodes", "16", "--design", "grid=9", "--seed", "4")
    design = opts.design_config()
    assert (design.episodes, design.grid, design.seed) == (16, 9, 4)
    opts = parse("--n-sim", "4", "--irl", "iterations=7", "--response", "a.npz", "b.npz")
    assert opts.chosen_method() == "gradient" and opts.response == ("a.npz", "b.npz")
    assert (opts.irl_config().n_sim, opts.irl_config().iterations) == (4, 7)
    assert parse("--users", "3", "1").users == (3, 1) and parse("--ray").ray == "local"
    for bad, match in ((("--amortised", "covariance=nope"), "--amortised: covariance"),
                       (("--amortised", "speed=1"), "KEY one of"),
                       (("--design", "episodes=1"), "--design: DesignConfig.episodes"),
                       (("--users", "1", "1"), "more than once"),
                       (("--shard-size", "0"), "shard_size must be a positive"),
                       (("--refine", "-2"), "--refine must be >= 0")):
        with pytest.raises(ValueError, match=match):
            parse(*bad)


def test_infer_help_lists_the_estimator_fields(capsys) -> None:
    from irl.infer import main

    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    for field in ("model_error_at", "epsilon_prior", "max_slots", "n_expert", "--amortised"):
        assert field in text
    assert "usage: python -m irl.infer" in text


def test_infer_cli_bad_setting_exits_2_before_reading_files(tmp_path: Path, capsys) -> None:
    from irl.infer import main

    with pytest.raises(SystemExit) as exit_:
        main(["--demos", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o"),
              "--amortised", "level=2"])
    assert exit_.value.code == 2
    assert "level must lie in (0, 1)" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_infer_cli_default_is_the_shipped_estimator(v2_players, tmp_path: Path) -> None:
    from irl.infer import main

    path, _ = v2_players
    assert main(["--demos", str(path), "--out", str(tmp_path), "--no-progress"]) == 0
    payload = json.loads((tmp_path / "recovered_weights.json").read_text())
    assert payload["summary"]["response"] == [str(p) for p in response_files(DEFAULT_POLICY)]
    post = irl.infer_weights(path)
    got = [r["w_hat_damage_to_units"] for r in payload["users"]]
    np.testing.assert_array_equal(got, post.mean[:, 0])  # the CLI and the API agree
