"""arena.mo_gymnasium_env: MO-Gymnasium environments behind the batched protocol."""

import json

import numpy as np
import pytest

from arena.protocol import BatchedEnv

mo_gymnasium = pytest.importorskip("mo_gymnasium")
from arena.mo_gymnasium_env import MOGymnasiumBatch  # noqa: E402

UP, DOWN = 0, 1  # deep-sea-treasure: the submarine starts at (0, 0); the first treasure is
# straight below it (0.7), and moving up from the surface goes nowhere


def test_deep_sea_treasure_speaks_the_protocol():
    env = MOGymnasiumBatch("deep-sea-treasure-v0", num_envs=3)
    assert isinstance(env, BatchedEnv)
    assert env.observation_size == 2 and env.observation_names == ("obs_0", "obs_1")
    np.testing.assert_array_equal(env.action_nvec, [4])
    assert env.subreward_names == ("objective_0", "objective_1")
    assert env.config.max_steps == 100 and env.metadata["autoreset_mode"].value == "SameStep"
    json.dumps(env.config_dict())
    obs = env.reset(seed=0)
    assert obs.shape == (3, 2) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs, -1.0)  # (0, 0) of a Box(0, 11) scaled to [-1, 1]
    assert env.action_mask().shape == (3, 4) and env.action_mask().all()


def test_steps_give_the_vector_reward_weighted_and_auto_reset_with_final_obs():
    env = MOGymnasiumBatch("deep-sea-treasure-v0", num_envs=2)
    env.reset(seed=0)
    env.set_weights(np.array([[0.5, 0.5], [0.9, 0.1]]))
    b = env.step(np.array([[DOWN], [UP]]))
    np.testing.assert_allclose(b.subrewards, [[0.7, -1.0], [0.0, -1.0]])
    np.testing.assert_allclose(b.rewards, [0.5 * 0.7 - 0.5, -0.1], rtol=1e-6)
    np.testing.assert_array_equal(b.terminated, [True, False])
    np.testing.assert_array_equal(b.episode_start, [True, False])
    assert b.active.all() and not b.truncated.any()
    np.testing.assert_allclose(b.final_obs[0], [1 / 5.5 - 1, -1.0])  # (1, 0): the treasure
    np.testing.assert_array_equal(b.obs[0], [-1.0, -1.0])  # back at the start
    np.testing.assert_array_equal(b.final_obs[1], b.obs[1])  # not reset: final == obs
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([[4], [0]]))


def test_the_time_limit_truncates():
    env = MOGymnasiumBatch("deep-sea-treasure-v0", num_envs=1, max_episode_steps=5)
    assert env.config.max_steps == 5
    env.reset(seed=0)
    ends = [env.step(np.array([[UP]])) for _ in range(5)]
    assert [bool(b.truncated[0]) for b in ends] == [False] * 4 + [True]
    assert ends[-1].episode_start[0] and not ends[-1].terminated[0]


def test_a_slot_plays_what_its_own_seed_gives():
    """Continuous-state mountain car: the start depends on the seed, slot by slot."""
    seqs = np.random.SeedSequence(5).spawn(3)
    big = MOGymnasiumBatch("mo-mountaincar-v0", num_envs=3)
    one = MOGymnasiumBatch("mo-mountaincar-v0", num_envs=1)
    obs = big.reset(seed=5)
    np.testing.assert_array_equal(one.reset(seed=[seqs[2]]), obs[2:])
    assert len({tuple(o) for o in obs}) == 3
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.integers(0, 3, size=(3, 1))
        b, c = big.step(a), one.step(a[2:])
        np.testing.assert_array_equal(b.obs[2:], c.obs)
        np.testing.assert_array_equal(b.subrewards[2:], c.subrewards)


def test_irl_simulate_runs_a_contextual_policy_on_deep_sea_treasure():
    from irl.rollouts import simulate
    from selfplay.policy import ContextualActorCritic

    env = MOGymnasiumBatch("deep-sea-treasure-v0", num_envs=4, max_episode_steps=30)
    policy = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    w = np.array([[1.0, 0.0], [0.7, 0.3], [0.3, 0.7], [0.0, 1.0]])
    tr = simulate(env, policy, w, episodes=2, seed=0)
    assert tr.obs.shape == (8, 30, 2) and tr.actions.shape == (8, 30, 1)
    assert np.all((tr.lengths >= 1) & (tr.lengths <= 30))
    np.testing.assert_array_equal(tr.weights, np.repeat(w, 2, axis=0))
    # The second objective is the time penalty: -1 per step, so its return is -length.
    np.testing.assert_allclose(tr.subrewards[..., 1].sum(axis=1), -tr.lengths)
    assert tr.metadata["env_config"]["env_id"] == "deep-sea-treasure-v0"
    again = simulate(env, policy, w, episodes=2, seed=0)
    np.testing.assert_array_equal(again.actions, tr.actions)
    np.testing.assert_array_equal(again.subrewards, tr.subrewards)


def test_contextual_ppo_trains_on_deep_sea_treasure():
    """The toolkit's contextual PPO, unchanged, on an environment nobody here wrote (an
    integration check: two updates, far too few to learn the treasures)."""
    from selfplay.context import ContextSampler
    from selfplay.policy import ContextualActorCritic
    from selfplay.ppo import PPOTrainer
    from selfplay.ppo_config import PPOConfig

    env = MOGymnasiumBatch("deep-sea-treasure-v0", num_envs=8, max_episode_steps=30)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    config = PPOConfig.nav5d(episode_length=30, episodes_per_update=2, num_epochs=2,
                             total_steps=10**9)
    trainer = PPOTrainer(env, pol, config, ContextSampler(2, seed=0), seed=0)
    history = trainer.train(total_steps=2 * trainer.steps_per_update)
    assert len(history) == 2
    assert all(s["num_episodes"] >= 16 for s in history)  # episodes end and auto-reset
    for key in ("approx_kl", "explained_variance", "policy_loss", "value_loss",
                "episode_return_mean"):
        assert all(np.isfinite(s[key]) for s in history), key


@pytest.mark.parametrize("env_id,k", [("deep-sea-treasure-v0", 2), ("mo-mountaincar-v0", 3),
                                      ("mo-mountaincarcontinuous-v0", 2)])
def test_train_then_infer_end_to_end(tmp_path, capsys, env_id: str, k: int):
    grid = "4" if k == 2 else "5"  # the fewest design points a cubic response model takes
    """``selfplay.train --env mo-gymnasium:ID``, then the IRL experiment and ``irl.infer`` on
    the policy's own checkpoint, at a tiny budget: every piece runs unchanged on an env
    nobody here wrote, and a demos file of another env is refused."""
    from irl.demos import save_demos
    from irl.experiments.mo_gymnasium import main as experiment_main
    from irl.infer import main as infer_main
    from irl.population import record_population
    from selfplay.checkpoint import ContextualPolicy
    from selfplay.train import main as train_main

    out = tmp_path / "run"
    assert train_main(["--env", f"mo-gymnasium:{env_id}", "--out", str(out), "--total-steps",
                       "600", "--num-envs", "4", "--max-episode-steps", "25",
                       "--evaluate-episodes", "2", "--ppo", "num_epochs=1",
                       "episodes_per_update=1", "--no-progress"]) == 0  # fmt: skip
    pol = ContextualPolicy.load(out / "policy.pt")
    assert pol.metadata["env_config"] == {"env": "MOGymnasiumBatch", "env_id": env_id,
                                          "max_steps": 25, "env_kwargs": {},
                                          "scale_observations": True}
    assert len(pol.metadata["evaluation"]) == k + 1  # the corners and the centre
    assert "mean returns by w" in capsys.readouterr().out
    assert experiment_main(["--policy", str(out / "policy.pt"), "--out", str(tmp_path / "irl"),
                            "--users", "3", "--episodes", "3", "--seeds", "0",
                            "--gradient-seeds", "0", "--gradient-iterations", "2",
                            "--grid", grid, "--response-episodes", "3",
                            "--no-progress"]) == 0  # fmt: skip
    res = json.loads((tmp_path / "irl" / "results.json").read_text())
    assert res["env_id"] == env_id and res["gradient"]["seeds"] == 1
    assert 0.0 <= res["amortised"]["coverage"][0] <= 1.0
    # The players who act like the policy are read from their actions too.
    assert 0.0 <= res["actions"]["from_actions"][0] <= 1.0
    assert np.isfinite(res["floor"]["median_floor"])
    # irl.infer on demonstrations recorded in the same env, and refused for another one.
    env = MOGymnasiumBatch(env_id, 1, max_episode_steps=25)
    factory = lambda n: MOGymnasiumBatch(env_id, n, max_episode_steps=25)  # noqa: E731
    pop = record_population(pol, factory, np.full((2, k), 1.0 / k), episodes=3, seed=0)
    demos = save_demos(tmp_path / "demos.npz", pop.trajectories)
    args = ["--policy", str(out / "policy.pt"), "--demos", str(demos), "--out",
            str(tmp_path / "inferred"), "--response-episodes", "3", "--response-grid", grid,
            "--no-progress"]  # fmt: skip
    assert infer_main(args) == 0
    rows = json.loads((tmp_path / "inferred" / "recovered_weights.json").read_text())["users"]
    assert len(rows) == 2 and all(r["lower_objective_0"] <= r["upper_objective_0"]
                                  for r in rows)  # fmt: skip
    other = MOGymnasiumBatch(env_id, 1, max_episode_steps=40)
    factory40 = lambda n: MOGymnasiumBatch(env_id, n, max_episode_steps=40)  # noqa: E731
    pop40 = record_population(pol, factory40, np.full((1, k), 1.0 / k), episodes=2, seed=0)
    demos40 = save_demos(tmp_path / "demos40.npz", pop40.trajectories)
    assert infer_main([*args[:2], "--demos", str(demos40), *args[4:]]) == 2
    assert "max_steps" in capsys.readouterr().err
    env.close(), other.close()


def test_an_unknown_env_id_is_refused_before_training(tmp_path, capsys):
    from selfplay.train import main as train_main

    with pytest.raises(SystemExit):
        train_main(["--env", "mo-gymnasium:no-such-env-v0", "--out", str(tmp_path)])
    assert "no-such-env-v0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_main(["--env", "atari", "--out", str(tmp_path)])
    assert "expected derk, mo-gymnasium:ENV_ID or momaland:NAME" in capsys.readouterr().err
    try:  # an env whose own package is not installed: named, with what to install
        import highway_env  # noqa: F401
    except ImportError:
        with pytest.raises(SystemExit):
            train_main(["--env", "mo-gymnasium:mo-highway-v0", "--out", str(tmp_path)])
        assert "pip install highway-env" in capsys.readouterr().err


def test_an_image_observation_is_refused_before_any_buffer_is_sized(tmp_path, capsys):
    """minecart-rgb-v0's frames (480 x 480 x 3) once asked the trainer for a 133 GB rollout
    buffer; now the env is refused by name, with the count, before a folder is made."""
    from selfplay.train import main as train_main

    with pytest.raises(ValueError, match="691,200 features"):
        MOGymnasiumBatch("minecart-rgb-v0", num_envs=1)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        train_main(["--env", "mo-gymnasium:minecart-rgb-v0", "--out", str(out)])
    assert stop.value.code == 2 and "ObservationWrapper" in capsys.readouterr().err
    assert not out.exists()


def test_bad_ppo_settings_are_refused_before_any_folder_is_made(tmp_path, capsys):
    from selfplay.train import main as train_main

    out = tmp_path / "run"
    for ppo, says in (["bogus=1"], "expected KEY=VALUE"), (["norm_obs=true"], "discrete"):
        with pytest.raises(SystemExit) as stop:
            train_main(["--env", "mo-gymnasium:deep-sea-treasure-v0", "--out", str(out),
                        "--ppo", *ppo])
        assert stop.value.code == 2 and says in capsys.readouterr().err
        assert not out.exists()


def test_training_resumes_from_its_checkpoint(tmp_path):
    """A run killed after its last checkpoint continues from it: the counters and the
    learning curve go on where they stopped instead of starting over."""
    from selfplay.checkpoint import ContextualPolicy, load_trainer_state
    from selfplay.train import main as train_main

    args = ["--env", "mo-gymnasium:deep-sea-treasure-v0", "--out", str(tmp_path),
            "--num-envs", "2", "--max-episode-steps", "10", "--evaluate-episodes", "1",
            "--checkpoint-every", "1", "--ppo", "num_epochs=1", "episodes_per_update=1",
            "--no-progress"]  # fmt: skip
    assert train_main([*args, "--total-steps", "40"]) == 0
    first = load_trainer_state(tmp_path / "checkpoint.pt")
    assert int(first["trainer"]["update"]) == 2 and len(first["curve"]) == 2
    assert train_main([*args, "--total-steps", "80", "--resume"]) == 0
    pol = ContextualPolicy.load(tmp_path / "policy.pt")
    assert pol.metadata["total_steps"] == 80
    assert len(load_trainer_state(tmp_path / "checkpoint.pt")["curve"]) == 4


def test_the_action_test_scores_every_component_of_an_env_without_masks():
    import torch

    from irl.policy_fit import policy_fit, scored_components
    from irl.rollouts import simulate
    from selfplay.policy import ContextualActorCritic

    env = MOGymnasiumBatch("mo-mountaincar-v0", num_envs=6, max_episode_steps=100)
    policy = ContextualActorCritic(env.observation_size, 3, env.action_nvec, seed=0)
    with torch.no_grad():  # a decided policy (a fresh head is almost uniform)
        policy.actor[-1].weight.mul_(300.0)
    other = ContextualActorCritic(env.observation_size, 3, env.action_nvec, seed=1)
    w = np.random.default_rng(0).dirichlet(np.ones(3), size=6)
    users = np.repeat(np.arange(6), 4)
    own = simulate(env, policy, w, episodes=4, seed=0, users=np.arange(6))
    assert scored_components(own.metadata["env_config"], 1) == (0,)
    fit = policy_fit(policy, own, np.arange(6), w)
    assert not fit.unlike.any() and np.all(fit.steps == 400)
    np.testing.assert_array_equal(own.users, users)
    stranger = simulate(env, other, w, episodes=4, seed=0, users=np.arange(6))
    assert policy_fit(policy, stranger, np.arange(6), w).unlike.mean() > 0.5
