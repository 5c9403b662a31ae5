"""The navigation experiment pipeline (irl/experiments/navigation.py) at a tiny size."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from irl.experiments.nav_airl import steps_to_reach
from irl.experiments.navigation import build_parser, main

TINY = ["--quick", "--ks", "2", "3", "--users", "3", "--episodes", "8", "--pretrain-steps",
        "20000", "--irl-iterations", "30", "--smooth", "5", "--regret-episodes", "4",
        "--airl-users", "2", "--airl-iterations", "4", "--warm-iterations", "3",
        "--warmstart-iteration", "2", "--no-progress"]  # fmt: skip


def test_pipeline_end_to_end(tmp_path: Path, capsys) -> None:
    out = tmp_path / "nav"
    assert main(["--out", str(out), *TINY]) == 0
    printed = capsys.readouterr().out
    assert "median sKL" in printed and "break-even" in printed
    for name in ("skl_per_user.csv", "skl_summary.csv", "skl_vs_interactions.csv",
                 "regret.csv", "pretraining.csv", "fig2_middle_skl_vs_K.png",
                 "fig2_right_skl_vs_interactions.png", "fig6_pretraining.png",
                 "fig7_regret.png", "convergence_K3_user0.png", "airl_warmstart.pt"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    assert (out / "fig7_regret.png").read_bytes()[:4] == b"\x89PNG"
    s = json.loads((out / "summary.json").read_text())
    assert [r["K"] for r in s["skl_table"]] == [2, 3]
    for r in s["skl_table"]:
        assert r["irl_env_steps_per_user"] == 30 * 150  # I * N_sim * 150: IRL steps only
        assert r["amortised_model_env_steps"] > 0 and np.isfinite(r["amortised_median_skl"])
        assert r["baseline_1_over_K"] > 0.3  # what recovery is measured against (below)
    a = s["airl_comparison"]
    assert a["airl"]["users"] == [0, 1] and a["warm"]["users"] == [1]
    assert a["pretrain_steps"] >= 20000 and "break-even" in a["note"]
    lines = (out / "skl_vs_interactions.csv").read_text().splitlines()
    assert lines[0] == "method,env_steps,q25,q50,q75"
    airl_rows = [x for x in lines if x.startswith("AIRL,")]
    assert len(airl_rows) == 5 and airl_rows[-1].split(",")[1] == str(4 * 8 * 150)
    assert len((out / "skl_per_user.csv").read_text().splitlines()) == 1 + 2 * 3
    # A rerun reuses the cached policies and response models (no new files in
    # OUT/policies, the files untouched, the same numbers), here in one process where the
    # first run had one per CPU.
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "policies").iterdir()}
    assert sorted(stamps) == ["nav5d_K2.response16.npz", "nav5d_K2_20000.pt",
                              "nav5d_K3.response16.npz", "nav5d_K3_20000.pt"]
    assert main(["--out", str(out), *TINY, "--airl-users", "0", "--workers", "1"]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "policies").iterdir()} == stamps
    s2 = json.loads((out / "summary.json").read_text())
    for key in ("median_skl", "amortised_median_skl"):
        np.testing.assert_allclose([r[key] for r in s2["skl_table"]],
                                   [r[key] for r in s["skl_table"]])  # fmt: skip
    assert "airl_comparison" not in s2


@pytest.mark.slow  # about 40 s; tests/test_irl.py recovers navigation weights in the suite
def test_recovers_the_weights_at_a_small_budget(tmp_path: Path) -> None:
    """K = 2 with enough pretraining (100k steps): the recovered weights are far closer to
    the truth than the 1/K guess, and nearly as good as the true ones by the regret.

    Bounds from real runs of this budget, seeds 0-2, with the trainer before and after the
    one-pass learner: gradient IRL's median sKL 0.028-0.115 (the 1/K guess: 0.495),
    normalised regret 0.945-1.034 (4 episodes a user), amortised sKL 0.001-0.047."""
    out = tmp_path / "nav"
    assert main(["--out", str(out), "--quick", "--ks", "2", "--users", "4", "--episodes", "8",
                 "--pretrain-steps", "100000", "--irl-iterations", "40", "--smooth", "5",
                 "--regret-episodes", "4", "--airl-users", "0", "--no-progress"]) == 0
    (row,) = json.loads((out / "summary.json").read_text())["skl_table"]
    assert row["median_skl"] < 0.3 * row["baseline_1_over_K"]
    assert 0.9 < row["normalised_regret_mean"] < 1.1
    # Amortised IRL from the same expert returns (a 21-point model of 16 episodes each).
    assert row["amortised_median_skl"] < 0.2 * row["baseline_1_over_K"]
    assert 0.0 <= row["amortised_coverage"] <= 1.0 and row["amortised_width"] > 0


def test_steps_to_reach_and_help(capsys) -> None:
    steps = np.array([0.0, 150.0, 300.0, 450.0])
    assert steps_to_reach(steps, np.array([1.0, 0.5, 0.2, 0.1]), 0.3) == 300.0
    assert np.isnan(steps_to_reach(steps, np.array([1.0, 0.9, 0.8, 0.7]), 0.3))
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    text = capsys.readouterr().out
    for opt in ("--quick", "--pretrain-steps", "--airl-users", "--warmstart-iteration"):
        assert opt in text
