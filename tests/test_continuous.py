"""Continuous actions end to end: an ActionBox env, the Gaussian policy, PPO, checkpoints,
IRL's keyed rollouts and demonstrations files."""

import math

import numpy as np
import pytest
import torch

from arena.protocol import ActionBox, action_box, action_width
from irl.rollouts import SlotSeededActor, simulate, simulate_returns
from selfplay.checkpoint import ContextualPolicy, load_policy, save_policy
from selfplay.context import ContextSampler
from selfplay.gaussian_policy import GaussianActorCritic
from selfplay.ppo import PPOTrainer
from selfplay.ppo_config import PPOConfig

pytest.importorskip("mo_gymnasium")
from arena.mo_gymnasium_env import MOGymnasiumBatch  # noqa: E402

ENV = "mo-mountaincarcontinuous-v0"


def env_of(n: int, steps: int = 40) -> MOGymnasiumBatch:
    return MOGymnasiumBatch(ENV, n, max_episode_steps=steps)


def policy_of(env: MOGymnasiumBatch, seed: int = 0, log_std: float = 0.0) -> GaussianActorCritic:
    box = env.action_box
    return GaussianActorCritic(env.observation_size, len(env.subreward_names), box.low,
                               box.high, log_std_init=log_std, seed=seed)


def test_action_box_refuses_bad_bounds_and_round_trips():
    with pytest.raises(ValueError, match="high > low"):
        ActionBox(np.array([1.0]), np.array([1.0]))
    with pytest.raises(ValueError, match="finite"):
        ActionBox(np.array([-np.inf]), np.array([1.0]))
    with pytest.raises(ValueError, match="one non-empty shape"):
        ActionBox(np.array([0.0, 0.0]), np.array([1.0]))
    box = ActionBox(np.array([-1.0, 0.0]), np.array([1.0, 2.0]))
    assert ActionBox.from_dict(box.to_dict()) == box and box.dim == 2
    assert str(box) == "box [-1, 1] x [0, 2]"
    np.testing.assert_array_equal(box.clip(np.array([[-3.0, 3.0]])), [[-1.0, 2.0]])


def test_the_env_takes_float_actions_clips_them_and_refuses_bad_ones():
    env = env_of(2)
    assert env.action_box == ActionBox(np.array([-1.0]), np.array([1.0]))
    assert action_width(env) == 1 and len(env.action_nvec) == 0
    env.reset(seed=0)
    assert env.action_mask().shape == (2, 0)
    b = env.step(np.array([[5.0], [-0.5]]))  # 5 is clipped to 1: fuel -1
    np.testing.assert_allclose(b.subrewards[:, 1], [-1.0, -0.25], rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([[np.nan], [0.0]]))
    # an unbounded Box has no scale to put a Gaussian policy on
    import gymnasium as gym

    from arena.mo_gymnasium_env import action_spec

    with pytest.raises(ValueError, match="finite bounds"):
        action_spec(gym.spaces.Box(-np.inf, np.inf, (1,)))


def test_log_density_and_entropy_are_the_diagonal_gaussian_ones():
    env = env_of(1)
    pol = policy_of(env, log_std=-0.7)
    obs, w = torch.randn(5, env.observation_size), torch.full((5, 2), 0.5)
    action, logp, ent, value = pol.get_action_and_value(obs, w,
                                                        generator=torch.Generator().manual_seed(0))
    loc, scale = pol.distribution(obs, w)
    ref = torch.distributions.Normal(loc, scale)
    torch.testing.assert_close(logp, ref.log_prob(action).sum(-1))
    torch.testing.assert_close(ent, ref.entropy().sum(-1))
    assert value.shape == (5,) and action.dtype == torch.float32
    torch.testing.assert_close(scale, torch.full_like(scale, math.exp(-0.7)))
    again = pol.score_grid(obs, w, action, pol.choice_grid(None))
    torch.testing.assert_close(again[0], logp)
    np.testing.assert_allclose(pol.act(obs.numpy(), w.numpy(), deterministic=True),
                               loc.detach().numpy(), rtol=1e-6)


def test_ppo_trains_the_mean_and_the_spread_and_refuses_a_categorical_policy():
    from selfplay.policy import ContextualActorCritic

    env = env_of(4, steps=30)
    pol = policy_of(env)
    config = PPOConfig.continuous(episode_length=30, num_epochs=2, batch_size=32,
                                  total_steps=10**9)
    before = {k: v.clone() for k, v in pol.state_dict().items()}
    trainer = PPOTrainer(env, pol, config, ContextSampler(2, seed=0), seed=0)
    history = trainer.train(total_steps=2 * trainer.steps_per_update)
    assert all(np.isfinite(s["approx_kl"]) and np.isfinite(s["policy_loss"]) for s in history)
    assert not torch.equal(before["log_std"], pol.log_std.detach())  # the spread learns
    assert not torch.equal(before["actor.0.weight"], pol.actor[0].weight.detach())
    cat = ContextualActorCritic(env.observation_size, 2, [3], seed=0)
    with pytest.raises(ValueError, match="ActionBox"):
        PPOTrainer(env, cat, config, ContextSampler(2, seed=0), seed=0)


def test_training_is_seeded_and_resumes_exactly():
    env_a, env_b = env_of(2, steps=20), env_of(2, steps=20)
    config = PPOConfig.continuous(episode_length=20, num_epochs=1, batch_size=16,
                                  total_steps=10**9)
    a = PPOTrainer(env_a, policy_of(env_a), config, ContextSampler(2, seed=1), seed=1)
    b = PPOTrainer(env_b, policy_of(env_b), config, ContextSampler(2, seed=1), seed=1)
    a.train(total_steps=2 * a.steps_per_update)
    b.train(total_steps=2 * b.steps_per_update)
    for (k, x), y in zip(a.policy.state_dict().items(), b.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(x, y), k


def test_checkpoint_round_trip(tmp_path):
    env = env_of(1)
    pol = policy_of(env, seed=3, log_std=-1.0)
    save_policy(tmp_path / "p.pt", pol, {"env_config": env.config_dict()})
    back, meta = load_policy(tmp_path / "p.pt")
    assert isinstance(back, GaussianActorCritic) and back.action_box == env.action_box
    assert meta["architecture"]["action_low"] == [-1.0]
    obs, w = np.random.default_rng(0).normal(size=(3, 2)), np.full((3, 2), 0.5)
    np.testing.assert_array_equal(back.act(obs, w, deterministic=True),
                                  pol.act(obs, w, deterministic=True))
    assert ContextualPolicy(back).action_box == env.action_box


def test_keyed_rollouts_shard_identically_and_greedy_is_the_mean():
    w = np.array([[0.2, 0.8], [0.6, 0.4], [0.9, 0.1], [0.5, 0.5]])
    pol = policy_of(env_of(1), seed=1)
    seqs = np.random.SeedSequence(7).spawn(4)
    whole = simulate_returns(env_of(4), pol, w, episodes=2, seed=seqs)
    parts = [simulate_returns(env_of(2), pol, w[i:i + 2], episodes=2, seed=seqs[i:i + 2])
             for i in (0, 2)]
    np.testing.assert_array_equal(whole.returns, np.concatenate([p.returns for p in parts]))
    greedy = simulate(env_of(1), pol, w[:1], episodes=1, seed=0, deterministic=True)
    env = env_of(1)
    obs = env.reset(seed=list(np.random.SeedSequence(0).spawn(1)))
    first = pol.act(obs, w[:1], deterministic=True)
    np.testing.assert_allclose(greedy.actions[0, 0], first[0], rtol=1e-5)
    sampled = simulate(env_of(1), pol, w[:1], episodes=1, seed=0)
    assert not np.allclose(sampled.actions, greedy.actions)


def test_random_acting_is_uniform_in_the_box():
    from irl.response.rationality import RandomActing

    pol = policy_of(env_of(1), log_std=-5.0)  # a near-deterministic policy
    rand = RandomActing(pol, 1.0)
    assert action_box(rand) == pol.action_box
    actor = SlotSeededActor(rand, np.arange(4000, dtype=np.uint64), deterministic=False)
    a = actor(np.zeros((4000, 2), np.float32), np.full((4000, 2), 0.5))
    assert a.min() >= -1.0 and a.max() <= 1.0
    counts = np.histogram(a, bins=4, range=(-1, 1))[0]
    assert counts.min() > 850  # 1000 expected per quarter
    plain = rand(np.zeros((500, 2), np.float32), np.full((500, 2), 0.5), None)
    assert plain.min() >= -1.0 and plain.max() <= 1.0 and plain.std() > 0.4


def test_demos_keep_float_actions_and_refuse_bad_ones(tmp_path):
    from irl.demos import load_demos, save_demos

    pol = policy_of(env_of(1), seed=2)
    tr = simulate(env_of(2), pol, np.full((2, 2), 0.5), episodes=1, seed=0)
    assert tr.actions.dtype == np.float32 and tr.metadata["action_box"]["high"] == [1.0]
    path = save_demos(tmp_path / "d.npz", tr)
    back = load_demos(path)
    np.testing.assert_array_equal(back.actions, tr.actions)
    assert back.metadata["action_box"] == {"low": [-1.0], "high": [1.0]}
    with np.load(path) as f:
        arrays = dict(f)
    arrays["actions"][0, 0, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(ValueError, match="actions has a non-finite value"):
        load_demos(tmp_path / "nan.npz")


def test_recorders_write_continuous_actions_both_ways(tmp_path):
    import mo_gymnasium

    from irl.demos import load_demos
    from irl.record import RecordDemos, record_policy

    pol = policy_of(env_of(1), seed=4)
    path = record_policy(lambda n: env_of(n, steps=12), tmp_path / "batched.npz", pol,
                         [[1.0, 0.0], [0.3, 0.7]], 2)
    d = load_demos(path)
    assert d.actions.dtype == np.float32 and d.actions.shape[-1] == 1
    assert d.metadata["action_box"] == {"low": [-1.0], "high": [1.0]}
    env = RecordDemos(mo_gymnasium.make(ENV, max_episode_steps=12), tmp_path / "gym.npz",
                      true_weights=[0.5, 0.5])
    env.reset(seed=0)
    taken = []
    for t in range(12):
        a = np.array([0.9 if t % 2 else -0.4], np.float32)
        taken.append(a)
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    env.close()
    g = load_demos(tmp_path / "gym.npz")
    np.testing.assert_array_equal(g.actions[0, :len(taken)], np.stack(taken))
    np.testing.assert_allclose(g.subrewards[0, :len(taken), 1],
                               -np.stack(taken)[:, 0] ** 2, rtol=1e-6)


def test_the_airl_baseline_refuses_continuous_actions_by_name():
    from irl.airl import AIRL, AIRLConfig

    pol = policy_of(env_of(1), seed=2)
    expert = simulate(env_of(1), pol, np.full((1, 2), 0.5), episodes=1, seed=0)
    with pytest.raises(ValueError, match="AIRL baseline takes discrete actions"):
        AIRL(expert, lambda n: env_of(n), AIRLConfig())


def test_reward_scale_is_gymnasiums_running_return_normaliser():
    from gymnasium.wrappers.utils import RunningMeanStd

    from selfplay.ppo_batch import RewardScale

    rng = np.random.default_rng(0)
    scale, rms = RewardScale(3, 0.99), RunningMeanStd(shape=())
    ret = np.zeros(3)
    for _ in range(50):
        r = rng.normal(0, 100, 3)
        done = rng.random(3) < 0.1
        got = scale(r, done, np.ones(3, bool))
        ret = ret * 0.99 + r
        rms.update(ret)
        np.testing.assert_allclose(got, r / np.sqrt(rms.var + 1e-8), rtol=1e-6)
        ret[done] = 0.0
    assert 50 < np.sqrt(scale.var) < 2000


def test_training_with_scaled_rewards_resumes_exactly():
    config = PPOConfig.continuous(episode_length=20, num_epochs=1, batch_size=16,
                                  total_steps=10**9, norm_reward=True)
    env_a, env_b = env_of(2, steps=20), env_of(2, steps=20)
    a = PPOTrainer(env_a, policy_of(env_a), config, ContextSampler(2, seed=1), seed=1)
    a.train(total_steps=a.steps_per_update)
    state = a.state_dict()
    assert "reward_scale" in state
    b = PPOTrainer(env_b, policy_of(env_b, seed=5), config, ContextSampler(2, seed=9), seed=9)
    b.load_state_dict(state)
    assert b.reward_scale.state_dict()["moments"].tolist() == \
        a.reward_scale.state_dict()["moments"].tolist()  # fmt: skip
    np.testing.assert_array_equal(b.reward_scale.returns, a.reward_scale.returns)


def test_observation_statistics_are_the_running_mean_and_variance():
    env = env_of(1)
    box = env.action_box
    pol = GaussianActorCritic(2, 2, box.low, box.high, obs_norm=True, seed=0)
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 5.0, size=(n, 2)) for n in (7, 50, 1)]
    for x in batches:
        pol.update_observation_stats(torch.as_tensor(x))
    rows = np.concatenate(batches)
    np.testing.assert_allclose(pol.obs_mean.numpy(), rows.mean(0), rtol=1e-5)
    np.testing.assert_allclose(pol.obs_var.numpy(), rows.var(0), rtol=1e-4)
    # the network sees standardised features: what it plays at x is what a network without
    # normalisation, with the same weights, plays at (x - mean) / sd
    plain = GaussianActorCritic(2, 2, box.low, box.high, seed=0)
    obs, w = rows[:4], np.full((4, 2), 0.5)
    z = (obs - rows.mean(0)) / rows.std(0)
    np.testing.assert_allclose(pol.act(obs, w, deterministic=True),
                               plain.act(z, w, deterministic=True), rtol=1e-4, atol=1e-6)


def test_normalised_observations_train_seeded_and_travel_in_checkpoints(tmp_path):
    config = PPOConfig.continuous(episode_length=20, num_epochs=1, batch_size=16,
                                  total_steps=10**9, norm_obs=True)
    env_a, env_b = env_of(2, steps=20), env_of(2, steps=20)

    def normalising(env: MOGymnasiumBatch, seed: int) -> GaussianActorCritic:
        box = env.action_box
        return GaussianActorCritic(env.observation_size, 2, box.low, box.high,
                                   obs_norm=True, seed=seed)

    a = PPOTrainer(env_a, normalising(env_a, 0), config, ContextSampler(2, seed=1), seed=1)
    b = PPOTrainer(env_b, normalising(env_b, 0), config, ContextSampler(2, seed=1), seed=1)
    a.train(total_steps=a.steps_per_update)
    assert a.policy.obs_count.item() > 2 * 20 - 1  # every active row of the rollout
    a.train(total_steps=2 * a.steps_per_update)
    b.train(total_steps=2 * b.steps_per_update)
    for (k, x), y in zip(a.policy.state_dict().items(), b.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(x, y), k
    resumed = PPOTrainer(env_of(2, steps=20), normalising(env_b, 5), config,
                         ContextSampler(2, seed=9), seed=9)
    resumed.load_state_dict(a.state_dict())  # the trainer's state carries the statistics
    assert torch.equal(resumed.policy.obs_var, a.policy.obs_var)
    save_policy(tmp_path / "p.pt", a.policy, {"env_config": env_a.config_dict()})
    back, meta = load_policy(tmp_path / "p.pt")
    assert back.obs_norm and meta["architecture"]["obs_norm"] is True
    assert torch.equal(back.obs_mean, a.policy.obs_mean)
    obs, w = np.random.default_rng(0).normal(size=(3, 2)), np.full((3, 2), 0.5)
    np.testing.assert_array_equal(back.act(obs, w, deterministic=True),
                                  a.policy.act(obs, w, deterministic=True))


def test_spread_follows_w_and_travels_in_checkpoints(tmp_path):
    env = env_of(1)
    box = env.action_box
    pol = GaussianActorCritic(2, 2, box.low, box.high, std_from_w=True, seed=0)
    obs = torch.zeros(2, 2)
    w = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    _, sd = pol.distribution(obs, w)
    assert torch.equal(sd[0], sd[1])  # W starts at zero: CleanRL's one spread
    assert any(p is pol.log_std_w for p in pol.actor_parameters())
    with torch.no_grad():
        pol.log_std_w.copy_(torch.tensor([[0.0], [-1.0]]))
    _, sd = pol.distribution(obs, w)
    np.testing.assert_allclose((sd[1] / sd[0]).detach().numpy(), [np.exp(-1.0)], rtol=1e-6)
    action = torch.tensor([[0.3], [0.3]])
    _, logp, _, _ = pol.get_action_and_value(obs, w, action=action)
    loc, _ = pol.distribution(obs, w)
    expect = torch.distributions.Normal(loc, sd).log_prob(action).sum(-1)
    torch.testing.assert_close(logp, expect.to(logp.dtype))
    save_policy(tmp_path / "p.pt", pol, {"env_config": env.config_dict()})
    back, meta = load_policy(tmp_path / "p.pt")
    assert back.std_from_w and meta["architecture"]["std_from_w"] is True
    torch.testing.assert_close(back.distribution(obs, w)[1], sd)


def test_a_mujoco_env_trains_and_simulates_end_to_end():
    """The MuJoCo family (the ``mujoco`` extra): unbounded observations, a 6-D action box and
    a control-cost sub-reward, through one PPO update and a seeded rollout."""
    from irl.rollouts import simulate_returns

    env = MOGymnasiumBatch("mo-halfcheetah-v5", 2, max_episode_steps=10)
    assert env.action_box.dim == 6 and len(env.subreward_names) == 2
    box = env.action_box
    policy = GaussianActorCritic(env.observation_size, 2, box.low, box.high, obs_norm=True,
                                 std_from_w=True, seed=0)
    config = PPOConfig.continuous(episode_length=10, num_epochs=1, batch_size=8,
                                  total_steps=10**9, norm_obs=True, std_from_w=True)
    trainer = PPOTrainer(env, policy, config, ContextSampler(2, seed=0), seed=0)
    trainer.train(total_steps=trainer.steps_per_update)
    assert policy.obs_count.item() >= 20 and torch.isfinite(policy.obs_var).all()
    env_b = MOGymnasiumBatch("mo-halfcheetah-v5", 2, max_episode_steps=10)
    res = simulate_returns(env_b, policy, np.array([[1.0, 0.0], [0.0, 1.0]]), episodes=2,
                           seed=3)
    assert res.returns.shape == (2, 2, 2) and np.all(res.lengths == 10)
    assert np.all(res.returns[..., 1] < 0)  # a control cost never pays
