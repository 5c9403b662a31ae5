"""Ray: RLlib training of the contextual policy and its export, and inference on Ray tasks.

Everything runs on a local Ray of 2 CPUs started once for the module. Training is one RLlib
iteration of one episode (the point is that the pieces fit, not that it learns); inference
on Ray must give exactly the numbers of the local run for the same seed.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from arena import ArenaConfig
from arena.navigation import NavConfig, VectorNavigation
from arena.pettingzoo_env import AGENT_NAMES, parallel_env
from irl.amortised import AmortisedEstimator, Posterior
from irl.compat import check_match, env_factory_from_config
from irl.gradient import IRLConfig, solve_population
from irl.response import DesignConfig, build_response, simulate_points
from irl.trajectories import env_config_dict
from selfplay.checkpoint import ContextualPolicy
from selfplay.context import ContextSampler
from selfplay.policy import ContextualActorCritic
from selfplay.ray_import import INSTALL, require_ray
from selfplay.rllib_env import ContextualArenaEnv
from selfplay.training import load_arena_policy, policy_arena_config

ray = pytest.importorskip("ray", reason=f"the Ray extra is not installed ({INSTALL})")

NAV = NavConfig(dims=2, num_goals=3, max_steps=20)
# A factory Ray can ship: irl.compat's, built from the env's own config (a function of the
# test module would be pickled by reference and not be importable on a worker).
NAV_FACTORY = env_factory_from_config(env_config_dict(VectorNavigation(1, NAV)))


@pytest.fixture(scope="module")
def local_ray():
    torch.set_num_threads(1)  # as the Ray tasks run: the same float arithmetic
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    if started:
        ray.shutdown()


def test_missing_extra_names_the_install_command() -> None:
    with pytest.raises(ImportError, match=r"pip install 'crlirl\[ray\]'"):
        require_ray("a test", "ray.no_such_module_here")


def test_contextual_env_draws_w_per_episode_and_scalarises() -> None:
    config = ArenaConfig(subrewards=("damage_to_units", "hp_healed"))
    env = ContextualArenaEnv(config, ContextSampler(2, alpha=1.0, seed=3))
    obs, infos = env.reset(seed=0)
    first = env.weights.copy()
    for i, a in enumerate(AGENT_NAMES):
        assert env.observation_space(a).contains(obs[a])
        np.testing.assert_array_equal(obs[a]["observations"][-2:], first[i].astype(np.float32))
        np.testing.assert_array_equal(infos[a]["weights"], first[i])
    steps, ended_together = 0, False
    while env.agents:
        actions = {a: env.action_space(a).sample(infos[a]["action_mask"]) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        for a in rewards:
            w = first[AGENT_NAMES.index(a)]
            assert rewards[a] == pytest.approx(float(w @ infos[a]["subrewards"]))
            mask = obs[a]["action_mask"]
            assert mask.shape == (27,) and set(np.unique(mask)) <= {0.0, 1.0}
        steps += 1
        ended_together = not env.agents and all(truncs.values())
    assert steps == config.max_steps and ended_together  # the episode ends for RLlib too
    env.reset(seed=1)
    assert not np.array_equal(env.weights, first)  # a fresh context every episode


@pytest.mark.parametrize("api", ["vector", pytest.param("multi_agent", marks=pytest.mark.slow)])
def test_rllib_trains_and_the_export_loads_and_acts(local_ray, tmp_path, api) -> None:
    from selfplay.rllib_training import RLlibConfig, train_rllib

    config = RLlibConfig(out=str(tmp_path / "run"), env_runners=1, envs_per_runner=1,
                         api=api, iterations=1, train_batch=150, minibatch=150, epochs=1,
                         eval_episodes=1, subrewards=("damage_to_units", "hp_healed"),
                         quiet=True)  # fmt: skip
    report = train_rllib(config, command="test")
    assert report["env_steps"] >= 150  # arena steps on either route
    policy = ContextualPolicy.load(tmp_path / "run" / "policy.pt")
    meta = policy.metadata
    assert meta["trainer"] == "rllib" and meta["mode"] == "shared"
    assert meta["subreward_names"] == ["damage_to_units", "hp_healed"]
    assert meta["env_config"]["env"] == "VectorArena"
    # What irl.infer, irl.diagnose and the replays do with a checkpoint:
    arena_policy = load_arena_policy(tmp_path / "run" / "policy.pt")
    arena_config = policy_arena_config(arena_policy)
    check_match(arena_policy, env_factory_from_config(meta["env_config"]))
    env = parallel_env(config=arena_config)
    obs, infos = env.reset(seed=0)
    steps = 0
    while env.agents:
        obs, _, _, _, infos = env.step(env.act(arena_policy, obs, infos))
        steps += 1
    assert steps == arena_config.max_steps
    # The export is the learner's network, not a fresh initialisation.
    fresh = ContextualActorCritic(64, 2, policy.module.action_nvec, seed=0)
    assert any(not torch.equal(a, b) for a, b in zip(fresh.state_dict().values(),
                                                     policy.module.state_dict().values(),
                                                     strict=True))  # fmt: skip


def _nav_policy() -> ContextualActorCritic:
    env = NAV_FACTORY(1)
    return ContextualActorCritic(env.observation_size, 3, env.action_nvec, seed=1).eval()


def test_gradient_irl_on_ray_equals_local(local_ray) -> None:
    from irl import distributed

    rng = np.random.default_rng(0)
    experts = {10 + 3 * u: rng.normal(-5, 1, size=(int(rng.integers(5, 30)), 3))
               for u in range(5)}  # fmt: skip
    cfg = IRLConfig.nav5d(iterations=8, n_sim=2, n_w=3, lr=0.1, clamp=False)
    policy = _nav_policy()
    local = solve_population(experts, policy, NAV_FACTORY, cfg, seed=7, progress=False)
    remote = distributed.solve_population(experts, policy, NAV_FACTORY, cfg, seed=7,
                                          num_shards=2, progress=False)
    for name in ("user_ids", "weights", "nu", "w_history", "loss_history", "env_steps",
                 "learner_steps"):
        np.testing.assert_array_equal(getattr(remote, name), getattr(local, name), err_msg=name)


def test_response_model_and_amortised_on_ray_equal_local(local_ray) -> None:
    from irl import distributed

    policy = _nav_policy()
    design = DesignConfig(episodes=8, grid=5, degree=2, seed=3, max_slots=40)
    local = build_response(policy, NAV_FACTORY, design, progress=False)
    remote = build_response(policy, NAV_FACTORY, design, progress=False,
                            simulate=distributed.RaySimulator(simulate_points, num_shards=3))
    np.testing.assert_array_equal(remote.design, local.design)
    np.testing.assert_array_equal(remote.returns, local.returns)
    assert remote.policy_sha256 == local.policy_sha256
    assert remote.info["env_steps"] == local.info["env_steps"]
    est = AmortisedEstimator(local)
    rng = np.random.default_rng(1)
    players = [local.returns[rng.integers(0, len(local.design)), rng.integers(0, 8, 6)]
               for _ in range(40)]
    stats = est.stats(players)
    whole = est.infer(stats)
    sharded = distributed.infer_posteriors(est, stats, num_shards=3, progress=False)
    for name in Posterior.ARRAYS:
        np.testing.assert_array_equal(getattr(sharded, name), getattr(whole, name), err_msg=name)
    assert sharded.levels == whole.levels
    # A fitted prior over the levels travels to the shards (one level here: it is 1).
    prior = est.fit_level_prior(stats)
    np.testing.assert_allclose(prior, [1.0])
    again = distributed.infer_posteriors(est, stats, num_shards=2, progress=False,
                                         level_prior=prior)  # fmt: skip
    np.testing.assert_array_equal(again.mean, whole.mean)


def test_grid_distribution_scores_and_samples_like_per_component_categoricals() -> None:
    from selfplay.rllib_module import GridMultiCategorical

    net = ContextualActorCritic(6, 2, [3, 2, 4], seed=0)
    gen = torch.Generator().manual_seed(0)
    obs, w = torch.randn(5, 6, generator=gen), torch.softmax(torch.randn(5, 2, generator=gen), -1)
    mask = torch.rand(5, 9, generator=gen) > 0.3
    mask[0, 3:5] = False  # a fully masked component: uniform, as log_probs has it
    dist = GridMultiCategorical.from_logits(net.grid_log_probs(obs, w, mask).flatten(-2),
                                            grid=(3, 4))  # fmt: skip
    other = GridMultiCategorical.from_logits(net.grid_log_probs(obs, 1 - w, mask).flatten(-2),
                                             grid=(3, 4))  # fmt: skip
    parts = [torch.distributions.Categorical(logits=lp) for lp in net.log_probs(obs, w, mask)]
    parts_other = [torch.distributions.Categorical(logits=lp)
                   for lp in net.log_probs(obs, 1 - w, mask)]  # fmt: skip
    torch.manual_seed(1)
    action = torch.stack([p.sample() for p in parts], dim=-1)
    expected = sum(p.log_prob(a) for p, a in zip(parts, action.T, strict=True))
    torch.testing.assert_close(dist.logp(action), expected)
    torch.testing.assert_close(dist.entropy(), sum(p.entropy() for p in parts))
    torch.testing.assert_close(dist.kl(other), sum(
        torch.distributions.kl_divergence(p, q) for p, q in zip(parts, parts_other, strict=True)))
    torch.manual_seed(0)
    draws = dist.sample(sample_shape=(4000,))  # (4000, 5, 3)
    for c, n in enumerate((3, 2, 4)):  # masked choices never drawn: probability 0
        freq = torch.stack([(draws[:, :, c] == j).float().mean(0) for j in range(n)], -1)
        torch.testing.assert_close(freq, parts[c].probs, atol=0.04, rtol=0)
    greedy = dist.to_deterministic().sample()
    torch.testing.assert_close(greedy, torch.stack([p.probs.argmax(-1) for p in parts], -1))


def test_rllib_learner_has_our_recipes_two_optimisers(local_ray) -> None:
    from selfplay.rllib_training import RLlibConfig, algorithm_config

    config = RLlibConfig(out="unused", env_runners=0, envs_per_runner=1, train_batch=150,
                         minibatch=150, epochs=1, lr=0.003, critic_lr=0.005,
                         subrewards=("damage_to_units", "hp_healed"))  # fmt: skip
    algo = algorithm_config(config).build_algo()
    try:
        learner = algo.learner_group._learner
        module = learner.module[config.module_id]
        before = {k: v.clone() for k, v in module.net.state_dict().items()}
        optimisers = dict(learner.get_optimizers_for_module(config.module_id))
        assert set(optimisers) == {"actor", "critic"}
        assert optimisers["actor"].param_groups[0]["lr"] == pytest.approx(0.003)
        assert optimisers["critic"].param_groups[0]["lr"] == pytest.approx(0.005)
        actor = {id(p) for p in module.net.actor_parameters()}
        assert {id(p) for p in optimisers["actor"].param_groups[0]["params"]} == actor
        assert not actor & {id(p) for p in optimisers["critic"].param_groups[0]["params"]}
        algo.train()
        after = module.net.state_dict()
        assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith("actor"))
        assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith("critic"))
    finally:
        algo.stop()
