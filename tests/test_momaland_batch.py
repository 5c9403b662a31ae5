"""arena.momaland_batch: MOMAland parallel envs behind the batched protocol, trained with one
shared contextual policy and inferred with the population as the other agents."""

import numpy as np
import pytest

from arena.protocol import BatchedEnv

pytest.importorskip("momaland")
from arena.momaland_batch import MOMAlandBatch  # noqa: E402


def test_catch_speaks_the_protocol_with_one_row_per_drone():
    env = MOMAlandBatch("catch_v0", num_envs=2)
    assert isinstance(env, BatchedEnv)
    assert env.agents_per_slot == 4 and env.num_agents == 8 and env.action_box.dim == 3
    assert env.unit_names == ("agent_0", "agent_1", "agent_2", "agent_3")
    obs = env.reset(seed=0)
    assert obs.shape == (8, env.observation_size) and env.action_mask().shape == (8, 0)
    env.set_weights(np.tile([[0.2, 0.8]], (8, 1)))
    b = env.step(np.zeros((8, 3)))
    np.testing.assert_allclose(b.rewards, b.subrewards @ np.array([0.2, 0.8]), rtol=1e-5)
    assert b.active.all()


def test_a_slot_plays_what_its_own_seed_gives_and_episodes_restart():
    seqs = np.random.SeedSequence(3).spawn(2)
    a, b = MOMAlandBatch("moitem_gathering_v0", 2), MOMAlandBatch("moitem_gathering_v0", 1)
    np.testing.assert_array_equal(a.reset(seed=seqs)[2:], b.reset(seed=seqs[1:]))
    rng = np.random.default_rng(0)
    starts = 0
    for _ in range(25):  # 10-step episodes: two restarts per slot
        acts = rng.integers(0, 5, (4, 1))
        x = a.step(acts)
        y = b.step(acts[2:])
        np.testing.assert_array_equal(x.subrewards[2:], y.subrewards)
        starts += int(x.episode_start.sum())
        if x.episode_start.any():
            ended = x.terminated | x.truncated
            assert x.final_obs is not None and ended[x.episode_start].all()
    assert starts == 2 * 2 * 2


def test_agents_with_other_spaces_turns_images_and_unknown_names_are_refused():
    with pytest.raises(ValueError, match="other spaces"):
        MOMAlandBatch("mogem_mining_v0", 1)
    with pytest.raises(ValueError, match="unknown MOMAland env 'nope'"):
        MOMAlandBatch("nope", 1)
    with pytest.raises(ValueError, match="turn-based.*'catch_v0'"):  # an AEC env alone
        MOMAlandBatch("moconnect4_v0", 1)
    with pytest.raises(ValueError, match="164,520 features"):  # pistonball's frames
        MOMAlandBatch("mopistonball_v0", 1)
    with pytest.raises(ValueError, match="integers of shape"):
        env = MOMAlandBatch("moitem_gathering_v0", 1)
        env.reset(seed=0)
        env.step(np.zeros((2, 1)))


def test_train_deal_and_infer_every_agent_with_the_population_as_coplayers(tmp_path):
    """selfplay.train --env momaland:NAME, players dealt into matches, the match model's
    mean field (co-players drawn from the population's estimates) at a tiny budget."""
    from irl.compat import env_factory_from_config
    from irl.demos import load_demos, save_demos
    from irl.infer import main as infer_main
    from irl.matches import deal, play_matches
    from selfplay.checkpoint import ContextualPolicy
    from selfplay.train import main as train_main

    out = tmp_path / "run"
    assert train_main(["--env", "momaland:moitem_gathering_v0", "--out", str(out),
                       "--total-steps", "800", "--num-envs", "4", "--evaluate-episodes", "2",
                       "--ppo", "num_epochs=1", "--no-progress"]) == 0  # fmt: skip
    pol = ContextualPolicy.load(out / "policy.pt")
    assert pol.metadata["env_config"]["env"] == "MOMAlandBatch"
    factory = env_factory_from_config(pol.metadata["env_config"])
    ids = np.arange(4)
    w = {int(i): np.array([0.2 + 0.2 * i, 0.3, 0.5 - 0.2 * i]).clip(0) for i in ids}
    w = {i: v / v.sum() for i, v in w.items()}
    lineups = deal(ids, 3, units=2, seed=0)
    assert lineups.shape == (6, 2)
    tr = play_matches(pol, factory, lineups, w, seed=0)
    assert tr.num_episodes == 12 and set(np.unique(tr.lineup)) == {f"player:{i}" for i in ids}
    demos = save_demos(tmp_path / "matches.npz", tr)
    assert load_demos(demos).lineup.shape == (12, 2)
    res = tmp_path / "inferred"
    assert infer_main(["--policy", str(out / "policy.pt"), "--demos", str(demos), "--out",
                       str(res), "--match-model", "--design", "episodes=4", "grid=5",
                       "--no-progress"]) == 0  # fmt: skip
    assert (res / "recovered_weights.json").exists()
    # The experiment on the same policy: every row of its table, figures in range.
    from irl.experiments.momaland import main as experiment_main

    assert experiment_main(["--policy", str(out / "policy.pt"), "--out", str(tmp_path / "x"),
                            "--players", "4", "--rounds", "2", "--seeds", "0",
                            "--gradient-seeds", "0", "--gradient-iterations", "1", "--grid",
                            "5", "--response-episodes", "2", "--match-rounds", "2",
                            "--no-progress"]) == 0  # fmt: skip
    import json

    rows = json.loads((tmp_path / "x" / "results.json").read_text())["rows"]
    assert [r["model"] for r in rows if r["seed"] == 0] == [
        "mean field, round 0", "match model", "match model, and from actions where they fit",
        "gradient, co-players at their estimates"]
    assert all(0.0 <= r["mae"] <= 1.0 for r in rows)
    assert all(0.0 <= r["coverage"] <= 1.0 for r in rows if "coverage" in r)
