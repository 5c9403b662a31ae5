"""The main job end to end at a tiny size: table, plots, results and replays are written."""

import json

import numpy as np

from arena import OBSERVATION_NAMES, PAPER
from irl.demo import main
from irl.response import load_response
from irl.shipped import (
    DEFAULT_POLICY,
    PAPER_PAIR_CARD,
    PAPER_PAIR_POLICY,
    SHIPPED_CARD_V2,
    SHIPPED_POLICY,
    SHIPPED_POLICY_V2,
    response_files,
)
from selfplay.checkpoint import save_policy
from selfplay.policy import ContextualActorCritic
from selfplay.train import load_arena_policy


def test_demo_runs_end_to_end(tmp_path, capsys):
    policy = ContextualActorCritic(64, 2, np.array([5, 5, 5, 4, 8]), seed=0)
    ckpt = save_policy(tmp_path / "p.pt", policy, {
        "observation_names": list(OBSERVATION_NAMES), "subreward_names": ["dmg", "heal"],
        "arena_config": PAPER.to_dict()})
    out = tmp_path / "demo"
    code = main(["--policy", str(ckpt), "--out", str(out), "--users-scale", "0.1",
                 "--episodes", "2", "--n-sim", "2", "--iterations", "3", "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "Pearson rho" in printed and "rerun " in printed
    for name in ("recovered_weights.csv", "recovered_weights.json", "summary.json",
                 "population_histograms.png",
                 "cross_plot.png", "demo.json"):
        assert (out / name).stat().st_size > 0, name
    replays = sorted(out.glob("replay_*.rrd"))
    assert [p.name.split("_")[1] for p in replays] == ["attacker", "healer"]
    report = (out / "report.html").read_text()
    assert all(f'href="{p.name}"' in report and f"rerun {p.name}" in report for p in replays)
    assert report.count("<tr><td data-v=") == 4 and ".partial" not in report
    assert "method: gradient" in report
    summary = json.loads((out / "summary.json").read_text())
    assert summary["users"] == 4 and summary["env_steps_per_user"] == 3 * 2 * 150


def test_the_paper_pair_policy_loads_for_the_paper_arena():
    policy = load_arena_policy(PAPER_PAIR_POLICY)
    assert policy.subreward_names == ["dmg", "heal"]
    card = json.loads(PAPER_PAIR_CARD.read_text())
    assert card["command"].startswith("python -m selfplay.train")
    obs = np.zeros((4, 64), np.float32)
    assert policy(obs, np.tile([0.5, 0.5], (4, 1)), None).shape == (4, 5)


def test_demo_amortised_simulates_a_response_model_when_none_is_given(tmp_path, capsys):
    policy = ContextualActorCritic(64, 2, np.array([5, 5, 5, 4, 8]), seed=1)
    arena = PAPER.replace(subrewards=("damage_to_units", "hp_healed"))
    ckpt = save_policy(tmp_path / "p.pt", policy, {
        "observation_names": list(OBSERVATION_NAMES),
        "subreward_names": list(arena.subrewards), "arena_config": arena.to_dict()})
    out = tmp_path / "demo"
    code = main(["--policy", str(ckpt), "--out", str(out), "--users-scale", "0.1",
                 "--episodes", "3", "--method", "amortised", "--grid", "5",
                 "--design-episodes", "2", "--no-progress", "--no-replays"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "Pearson rho(w_damage_to_units)" in printed and "90% intervals cover" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "amortised" and summary["users"] == 4
    assert (out / "response.npz").exists() and (out / "cross_plot.png").stat().st_size > 0
    rows = json.loads((out / "recovered_weights.json").read_text())
    assert "lower_damage_to_units" in json.dumps(rows)
    report = (out / "report.html").read_text()  # the posterior's flags beside the results'
    assert report.count("<tr><td data-v=") == 4 and "<th>wide</th>" in report
    assert "Replays" not in report and "method: amortised" in report  # --no-replays


def test_the_main_jobs_default_is_the_v2_policy_with_its_response_models():
    """The default policy plays the arena its card names, and the response models shipped
    beside it are of this very policy (their sha256 is checked), sampling then greedy."""
    assert DEFAULT_POLICY == SHIPPED_POLICY_V2 == SHIPPED_POLICY != PAPER_PAIR_POLICY
    policy = load_arena_policy(SHIPPED_POLICY_V2)
    card = json.loads(SHIPPED_CARD_V2.read_text())
    assert policy.subreward_names == card["subrewards"] == ["damage_to_units", "hp_healed"]
    assert card["command"].startswith("python -m selfplay.train") and card["train_time_s"] > 0
    files = response_files(SHIPPED_POLICY_V2)
    assert [f.name for f in files] == card["response_models"]
    models = [load_response(f, policy) for f in files]
    assert [bool(m.info["deterministic"]) for m in models] == [False, True]
    assert policy.metadata["env_config"]["subrewards"] == card["subrewards"]


def test_the_default_policy_is_contextual():
    """Damage and healing move in opposite directions between w = (1, 0) and (0, 1), over
    seeded episodes against the heuristic bots (the card has the 64-episode table)."""
    from irl.shipped import DEFAULT_POLICY
    from selfplay.evaluate import evaluate_contextual
    from selfplay.training import policy_arena_config

    policy = load_arena_policy(DEFAULT_POLICY)
    healer, attacker = evaluate_contextual(policy.act, (0.0, 1.0), episodes=16, seed=123,
                                           config=policy_arena_config(policy))
    assert attacker["damage"] > 1.5 * healer["damage"]
    assert healer["healed"] > 2.0 * attacker["healed"]
