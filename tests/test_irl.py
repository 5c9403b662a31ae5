"""Population IRL (irl/gradient.py), rollouts, populations, plots and the CLIs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from arena import VectorArena
from arena.config import PRESETS as PRESETS_ARENA
from arena.navigation import NavConfig, VectorNavigation
from irl.demos import save_demos
from irl.gradient import PRESETS, IRLConfig, irl_loss, shard, solve_population
from irl.metrics import skl, skl_baseline
from irl.population import DERK_POPULATION, record_population, sample_weights
from irl.rollouts import simulate, simulate_returns
from selfplay.bots import HeuristicBot, RandomBot
from selfplay.checkpoint import ContextualPolicy, save_policy
from selfplay.context import ContextSampler
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PPOConfig, PPOTrainer

NAV = NavConfig(dims=2, num_goals=3, max_steps=30)  # K = 3 goals in 2-D: w is identifiable



@pytest.fixture(scope="module")
def nav_policy() -> ContextualActorCritic:
    """Contextual PPO on the 2-D, 3-goal task: 16 updates (~16 s on one core). Real run
    (seed 0): mean return -18.2 -> -0.63."""
    env = VectorNavigation(256, NAV, seed=0)
    pol = ContextualActorCritic(env.observation_size, 3, env.action_nvec, seed=0)
    cfg = PPOConfig.nav5d(episode_length=30, episodes_per_update=2, num_epochs=10,
                          total_steps=10**9)  # fmt: skip
    trainer = PPOTrainer(env, pol, cfg, ContextSampler(3, seed=0), seed=0)
    history = trainer.train(total_steps=16 * trainer.steps_per_update)
    assert history[-1]["episode_return_mean"] > -2.0
    return pol


def nav_factory(n: int) -> VectorNavigation:
    return VectorNavigation(n, NAV)


# ---- the known problem ---------------------------------------------------------------------
def test_recovers_known_weights_on_navigation(nav_policy: ContextualActorCritic) -> None:
    true_w = np.random.default_rng(5).dirichlet(np.ones(3), size=8)
    pop = record_population(nav_policy, nav_factory, true_w, episodes=32, seed=1, lean=True)
    assert pop.returns.shape == (8, 32, 3) and pop.trajectories is None
    cfg = IRLConfig.nav5d(iterations=150, lr=0.1, n_sim=4, n_w=8)  # clamped, U_IRL = 2
    res = solve_population(pop.expert_returns(), nav_policy, nav_factory, cfg, seed=0,
                           progress=False)  # fmt: skip
    rec = res.recovered(last=20)
    err = np.abs(rec - true_w)
    print("MAE", err.mean(), "max", err.max(), "sKL", skl(true_w, rec).mean())
    # Real run: MAE 0.008, max error 0.025, mean sKL 0.002; the uniform guess has MAE ~0.2
    # and sKL ~ skl_baseline(1, 3) ~ 0.4.
    assert err.mean() < 0.03 and err.max() < 0.08
    assert skl(true_w, rec).mean() < 0.02 < skl_baseline(1.0, 3, samples=20_000) / 10
    assert np.abs(res.w_history[0] - true_w).mean() > 0.1  # it started far away (random nu)
    assert res.w_history.shape == (151, 8, 3) and res.loss_history.shape == (150, 8)
    np.testing.assert_array_equal(res.env_steps, 150 * 4 * 30)
    np.testing.assert_array_equal(res.learner_steps, 150 * 4 * 30)


# ---- the loss and its gradient -------------------------------------------------------------
def test_gradient_is_sim_minus_expert_through_softmax() -> None:
    g = torch.Generator().manual_seed(0)
    nu = torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    sim, expert = torch.randn(4, 3, generator=g, dtype=torch.float64), torch.randn(
        4, 3, generator=g, dtype=torch.float64)
    irl_loss(nu, sim, expert).sum().backward()
    w = torch.softmax(nu.detach(), -1)
    # dL/dw = E_sim - E_expert (minus eq. 6); through the softmax: J^T (sim - expert),
    # J = diag(w) - w w^T.
    d = sim - expert
    jac = torch.diag_embed(w) - w[:, :, None] * w[:, None, :]
    np.testing.assert_allclose(nu.grad, (jac.transpose(1, 2) @ d[..., None])[..., 0], atol=1e-12)
    w_leaf = w.clone().requires_grad_(True)
    (w_leaf * d).sum().backward()
    np.testing.assert_allclose(w_leaf.grad, d)
    # Central finite differences on nu.
    h, fd = 1e-6, torch.zeros_like(nu)
    for i in range(4):
        for k in range(3):
            e = torch.zeros_like(nu)
            e[i, k] = h
            lp = irl_loss(nu.detach() + e, sim, expert).sum()
            lm = irl_loss(nu.detach() - e, sim, expert).sum()
            fd[i, k] = (lp - lm) / (2 * h)
    np.testing.assert_allclose(nu.grad, fd, atol=1e-8)
    # A descent step moves weight towards the sub-reward the expert collects more of.
    w_new = torch.softmax(nu.detach() - 0.1 * nu.grad, -1)
    more = torch.argmax(expert - sim, dim=1)
    assert torch.all(w_new.gather(1, more[:, None]) > w.gather(1, more[:, None]))


def test_clamp_zeroes_the_gradient_below_zero() -> None:
    nu = torch.zeros(2, 2, dtype=torch.float64, requires_grad=True)
    sim = torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=torch.float64)
    loss = irl_loss(nu, sim, torch.zeros(2, 2, dtype=torch.float64), clamp=True)
    np.testing.assert_allclose(loss.detach(), [0.5, 0.0])
    loss.sum().backward()
    assert torch.all(nu.grad[1] == 0) and torch.all(nu.grad[0] != 0)


def test_one_adam_on_u_by_k_equals_u_independent_adams() -> None:
    rng = np.random.default_rng(0)
    grads = rng.normal(size=(25, 5, 3)) * rng.uniform(0.01, 100, size=(1, 5, 1))
    init = rng.normal(size=(5, 3))
    joint = torch.tensor(init, requires_grad=True)
    opt = torch.optim.Adam([joint], lr=0.1)
    single = [torch.tensor(init[u:u + 1], requires_grad=True) for u in range(5)]
    opts = [torch.optim.Adam([p], lr=0.1) for p in single]
    for g in grads:
        joint.grad = torch.tensor(g)
        opt.step()
        for u, (p, o) in enumerate(zip(single, opts, strict=True)):
            p.grad = torch.tensor(g[u:u + 1])
            o.step()
    np.testing.assert_allclose(joint.detach(), torch.cat(single).detach(), rtol=0, atol=1e-14)


def test_presets_match_table_2() -> None:
    d, n = IRLConfig.derk(), IRLConfig.nav5d()
    assert (d.iterations, d.lr, d.n_sim, d.n_w, d.n_expert, d.updates_per_iteration,
            d.clamp) == (40, 0.1, 32, 32, 32, 1, False)  # fmt: skip
    assert (n.iterations, n.lr, n.n_sim, n.n_w, n.n_expert, n.updates_per_iteration,
            n.clamp) == (1200, 0.01, 1, 8, 32, 2, True)  # fmt: skip
    assert {"derk": d, "nav5d": n} == PRESETS and d.init == "random"
    with pytest.raises(ValueError, match="n_w"):
        IRLConfig(n_w=0)
    with pytest.raises(ValueError, match="init"):
        IRLConfig(init="zeros")


# ---- batching, shards and seeds ------------------------------------------------------------
def _random_experts(k: int, users: int, seed: int = 0) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {10 + 3 * u: rng.normal(-5, 1, size=(int(rng.integers(5, 40)), k))
            for u in range(users)}  # fmt: skip


def test_population_equals_one_by_one_and_shards_navigation() -> None:
    env = nav_factory(1)
    pol = ContextualActorCritic(env.observation_size, 3, env.action_nvec, seed=1)
    experts = _random_experts(3, 5)
    cfg = IRLConfig.nav5d(iterations=12, n_sim=2, n_w=3, lr=0.1, clamp=False)
    whole = solve_population(experts, pol, nav_factory, cfg, seed=7, progress=False)
    ids = list(experts)
    for u in ids[:2]:
        alone = solve_population(experts, pol, nav_factory, cfg, seed=7, user_ids=[u],
                                 progress=False)  # fmt: skip
        np.testing.assert_allclose(alone.w_history[:, 0], whole.w_history[:, whole.for_user(u)],
                                   rtol=0, atol=1e-12)  # fmt: skip
    sharded = solve_population(experts, pol, nav_factory, cfg, seed=7, shard_size=2,
                               progress=False)  # fmt: skip
    np.testing.assert_allclose(sharded.w_history, whole.w_history, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sharded.env_steps, whole.env_steps)
    # Round-robin shards in another order still give each user its result.
    part = solve_population(experts, pol, nav_factory, cfg, seed=7,
                            user_ids=shard(ids, 2, 1), progress=False)  # fmt: skip
    for j, u in enumerate(part.user_ids):
        np.testing.assert_allclose(part.weights[j], whole.weights[whole.for_user(u)], atol=1e-12)
    other = solve_population(experts, pol, nav_factory, cfg, seed=8, progress=False)
    assert not np.allclose(other.weights, whole.weights)
    assert np.abs(whole.w_history[-1] - whole.w_history[0]).max() > 0.01  # it did move


def test_population_equals_one_by_one_arena() -> None:
    env = VectorArena(1)
    pol = ContextualActorCritic(64, 2, env.action_nvec, seed=0)
    experts = _random_experts(2, 2, seed=1)
    cfg = IRLConfig.derk(iterations=2, n_sim=2, n_w=2, n_expert=4)

    def factory(n: int) -> VectorArena:
        return VectorArena(n)

    whole = solve_population(experts, pol, factory, cfg, seed=3, bot=HeuristicBot(),
                             progress=False)  # fmt: skip
    u = list(experts)[1]
    alone = solve_population(experts, pol, factory, cfg, seed=3, user_ids=[u],
                             bot=HeuristicBot(), progress=False)  # fmt: skip
    np.testing.assert_allclose(alone.w_history[:, 0], whole.w_history[:, 1], atol=1e-12)
    np.testing.assert_array_equal(whole.env_steps, 2 * 2 * 150)
    assert np.all(whole.learner_steps <= whole.env_steps)


def test_arena_rollout_learner_unit_episodes() -> None:
    env = VectorArena(3)
    pol = ContextualActorCritic(64, 2, env.action_nvec, seed=0)
    w = np.array([[0.9, 0.1], [0.5, 0.5], [0.1, 0.9]])
    tr = simulate(env, pol, w, episodes=2, bot=HeuristicBot(), seed=11)
    assert tr.obs.shape == (6, 150, 64) and tr.observation_names[0] == "Hitpoints"
    assert np.all((tr.lengths >= 1) & (tr.lengths <= 150))
    assert np.all(tr.obs[~tr.valid()] == 0)  # nothing recorded after a death
    lean = simulate_returns(env, pol, w, episodes=2, bot=HeuristicBot(), seed=11)
    np.testing.assert_allclose(lean.returns.reshape(6, 2), tr.returns(), atol=1e-9)
    np.testing.assert_array_equal(lean.lengths.reshape(-1), tr.lengths)
    # Arena 1 of the batch plays the same episodes alone with its slot seed.
    alone = simulate_returns(VectorArena(1), pol, w[1:2], episodes=2, bot=HeuristicBot(),
                             seed=[np.random.SeedSequence(11).spawn(3)[1]])  # fmt: skip
    np.testing.assert_array_equal(alone.returns[0], lean.returns[1])
    with pytest.raises(ValueError, match="bot"):
        simulate_returns(env, pol, w, episodes=1)


# ---- populations, CLIs ---------------------------------------------------------------------
def test_derk_population_default() -> None:
    assert [(s.name, s.size, s.params) for s in DERK_POPULATION] == [
        ("pop1", 20, (127.2, 31.8)), ("pop2", 25, (9.6, 17.8))]
    w, labels = sample_weights(DERK_POPULATION, 2, seed=0)
    assert w.shape == (45, 2) and labels.count("pop1") == 20
    np.testing.assert_allclose(w.sum(1), 1.0)
    assert w[:20, 0].mean() > 0.7 > 0.45 > w[20:, 0].mean()  # means 0.8 and 0.35
    with pytest.raises(ValueError, match="K = 2"):
        sample_weights(DERK_POPULATION, 3)


def test_infer_cli_end_to_end_and_mismatch(tmp_path: Path, capsys) -> None:
    from irl.infer import main

    env = nav_factory(1)
    pol = ContextualActorCritic(env.observation_size, 3, env.action_nvec, seed=2)
    meta = {"observation_names": list(env.observation_names),
            "subreward_names": list(env.subreward_names)}  # fmt: skip
    ckpt = save_policy(tmp_path / "pol.pt", pol, meta)
    pop = record_population(ContextualPolicy(pol), nav_factory, np.array([[0.2, 0.3, 0.5],
                            [0.6, 0.2, 0.2]]), episodes=4, seed=0, user_ids=[4, 9])  # fmt: skip
    demos = save_demos(tmp_path / "demos.npz", pop.trajectories)
    out = tmp_path / "out"
    args = ["--policy", str(ckpt), "--demos", str(demos), "--out", str(out), "--preset",
            "nav5d", "--iterations", "3", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "w_goal_0" in printed and "true_goal_2" in printed
    rows = json.loads((out / "recovered_weights.json").read_text())["users"]
    assert [r["user_id"] for r in rows] == [4, 9] and rows[1]["w_true_goal_0"] == 0.6
    assert (out / "recovered_weights.csv").read_text().startswith("user_id,name,env_steps")
    for u in (4, 9):
        assert (out / f"convergence_user_{u}.png").read_bytes()[:4] == b"\x89PNG"
    report = (out / "report.html").read_text()  # irl.report's page of the same rows
    assert str(out / "report.html") in printed and "method: gradient" in report
    assert report.count("<tr><td data-v=") == 2 and "true_goal_2" in report
    # A policy trained on other sub-rewards is refused with a clear message.
    bad = save_policy(tmp_path / "bad.pt", pol, {**meta, "subreward_names": ["a", "b", "c"]})
    assert main([*args[:1], str(bad), *args[2:]]) == 2
    assert "subreward_names" in capsys.readouterr().err


def test_derk_experiment_smoke(tmp_path: Path, capsys) -> None:
    from irl.experiments.derk import main
    from selfplay.training import RECOMMENDED, train_policy

    trained = train_policy(tmp_path / "t", mode="frozen", ppo=(), arenas=1, total_steps=600,
                           eval_episodes=1, eval_every=0, quiet=True)
    # train_policy trains on the recommended sub-rewards (the shipped policy's: issue 12).
    assert ContextualPolicy.load(trained).subreward_names == list(RECOMMENDED["subrewards"])
    pol = ContextualActorCritic(64, 2, VectorArena(1).action_nvec, seed=0)
    ckpt = save_policy(tmp_path / "derk.pt", pol, {"subreward_names": ["dmg", "heal"]})
    out = tmp_path / "run"
    assert main(["--out", str(out), "--policy", str(ckpt), "--users-scale", "0.05",
                 "--episodes", "2", "--iterations", "1", "--n-sim", "2",
                 "--no-progress"]) == 0  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["users"] == 2 and summary["env_steps_per_user"] == 2 * 150
    for name in ("population_histograms.png", "cross_plot.png", "recovered_weights.csv"):
        assert (out / name).exists(), name
    assert "rho_w_dmg" in capsys.readouterr().out


@pytest.mark.parametrize("bot", [HeuristicBot(), RandomBot(seed=5)], ids=["heuristic", "random"])
def test_a_players_episodes_do_not_depend_on_the_batch_for_every_bot(bot) -> None:
    pol = ContextualActorCritic(64, 2, VectorArena(1).action_nvec, seed=0)
    w = np.array([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]])
    seeds = np.random.SeedSequence(4).spawn(3)
    whole = simulate_returns(VectorArena(3), pol, w, bot=bot, seed=seeds)
    alone = simulate_returns(VectorArena(1), pol, w[1:2], bot=bot, seed=seeds[1:2])
    np.testing.assert_array_equal(alone.returns[0], whole.returns[1])
    np.testing.assert_array_equal(alone.lengths[0], whole.lengths[1])


def test_gradient_irl_tells_two_far_apart_arena_players_apart() -> None:
    """The shipped policy plays a damage dealer (w_dmg 0.95) and a healer (0.05); gradient
    IRL at a small seeded budget must put the dealer's w_dmg above the healer's, each on
    its own side of 0.5."""
    from irl.shipped import SHIPPED_POLICY
    from selfplay.checkpoint import ContextualPolicy

    policy = ContextualPolicy.load(SHIPPED_POLICY)
    w = np.array([[0.95, 0.05], [0.05, 0.95]])
    played = simulate_returns(VectorArena(2), policy, w, episodes=16, bot=HeuristicBot(),
                              seed=1)
    experts = {0: played.returns[0], 1: played.returns[1]}
    cfg = IRLConfig.derk(iterations=8, n_sim=4, n_w=8, n_expert=16)
    res = solve_population(experts, policy, lambda n: VectorArena(n), cfg, seed=2,
                           bot=HeuristicBot(), progress=False)
    dealer, healer = res.weights[res.for_user(0), 0], res.weights[res.for_user(1), 0]
    assert dealer > 0.5 > healer


def test_infer_refuses_demonstrations_of_another_arena_naming_every_field(tmp_path: Path,
                                                                         capsys) -> None:
    from irl.infer import main
    from irl.shipped import SHIPPED_POLICY
    from selfplay.checkpoint import ContextualPolicy

    other = PRESETS_ARENA["pistol"].replace(max_steps=60, move_speed=10.0)
    played = simulate(VectorArena(1, other), ContextualPolicy.load(SHIPPED_POLICY),
                      np.array([0.5, 0.5]), episodes=1, bot=HeuristicBot(), seed=0)
    demos = save_demos(tmp_path / "pistol.npz", played)
    assert main(["--policy", str(SHIPPED_POLICY), "--demos", str(demos), "--out",
                 str(tmp_path / "out"), "--method", "gradient", "--no-progress"]) == 2
    err = capsys.readouterr().err
    for field in ("loadout", "max_steps", "move_speed"):
        assert field in err, err
    assert not (tmp_path / "out" / "recovered_weights.csv").exists()


def test_derk_experiment_refuses_an_arena_the_policy_was_not_trained_in(tmp_path: Path,
                                                                        capsys) -> None:
    from irl.experiments.derk import main

    assert main(["--out", str(tmp_path / "run"), "--arena", "pistol", "--users-scale",
                 "0.05", "--episodes", "1", "--iterations", "1", "--n-sim", "1",
                 "--no-progress"]) == 2
    assert "loadout" in capsys.readouterr().err
