"""Tests of the contextual policy, contextual PPO and policy checkpoints (irl/)."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
import torch

from arena.navigation import NavConfig, VectorNavigation, optimal_position
from arena.protocol import StepBatch
from selfplay.checkpoint import (
    ContextualPolicy,
    load_policy,
    load_trainer_state,
    save_policy,
    save_trainer_state,
)
from selfplay.context import ContextSampler
from selfplay.policy import ContextualActorCritic
from selfplay.ppo import PRESETS, PPOConfig, PPOTrainer

TINY = NavConfig(dims=2, num_goals=2, max_steps=30)
# Threshold picked from real runs (seed 0, 256 envs, 2 episodes/update, 10 epochs): the mean
# episode return went -17.7 (update 1) -> -9.2 (4) -> -3.4 (8) -> -2.3 (10) -> -0.9 (15).
LEARN_UPDATES, LEARN_THRESHOLD = 12, -4.0


def tiny_config(**kw: object) -> PPOConfig:
    base = {"episode_length": 30, "episodes_per_update": 2, "num_epochs": 10}
    return PPOConfig.nav5d(**{**base, "total_steps": 10**9, **kw})


# ---- policy ---------------------------------------------------------------------------------
@pytest.mark.parametrize("masked", [False, True])
def test_multidiscrete_logprob_entropy_match_joint_enumeration(masked: bool) -> None:
    nvec = [3, 2, 2]
    pol = ContextualActorCritic(4, 2, nvec, hidden_sizes=(8, 8), seed=0)
    with torch.no_grad():  # make the distribution far from uniform
        pol.actor[-1].weight.normal_(0, 2.0, generator=torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(2)
    obs, w = torch.randn(5, 4, generator=g), torch.softmax(torch.randn(5, 2, generator=g), -1)
    mask = torch.ones(5, 7, dtype=torch.bool)
    if masked:
        mask[:, 0] = False  # component 0 choice 0 forbidden for every row
        mask[1, 4] = False  # row 1: component 1 choice 1 forbidden, forced to 0
    logits = pol.actor(torch.cat([obs, w], -1)).detach().double()
    joint = list(itertools.product(*[range(n) for n in nvec]))
    offsets = np.cumsum([0, *nvec[:-1]])
    for row in range(5):
        # Brute force: the joint logit is the sum of component logits; softmax over all 12.
        jl = torch.tensor(
            [
                sum(float(logits[row, o + a]) for o, a in zip(offsets, act, strict=True))
                for act in joint
            ],
            dtype=torch.float64,
        )
        allowed = torch.tensor(
            [
                all(bool(mask[row, o + a]) for o, a in zip(offsets, act, strict=True))
                for act in joint
            ]
        )
        jl[~allowed] = -math.inf
        p = torch.softmax(jl, 0)
        entropy = -(p[allowed] * p[allowed].log()).sum()
        acts = torch.tensor(joint)
        _, logp, ent, _ = pol.get_action_and_value(
            obs[row].expand(12, 4), w[row].expand(12, 2), acts, mask[row].expand(12, 7)
        )
        np.testing.assert_allclose(logp[allowed].exp().detach(), p[allowed], rtol=1e-5)
        assert torch.all(logp[~allowed] < -1e6)
        np.testing.assert_allclose(ent[0].item(), float(entropy), rtol=1e-5)
    # Sampling never picks a masked choice; empirical frequencies follow the joint.
    sampled = pol.act(obs.numpy(), w.numpy(), mask.numpy(), generator=g)
    assert sampled.shape == (5, 3) and sampled.dtype == np.int64
    if masked:
        many = pol.act(
            np.repeat(obs[:2].numpy(), 500, 0),
            np.repeat(w[:2].numpy(), 500, 0),
            np.repeat(mask[:2].numpy(), 500, 0),
            generator=g,
        )
        assert np.all(many[:, 0] != 0) and np.all(many[500:, 1] == 0)


def test_policy_init_and_shapes() -> None:
    pol = ContextualActorCritic(12, 3, [6, 4, 2], hidden_sizes=(32, 16), seed=0)
    same = ContextualActorCritic(12, 3, [6, 4, 2], hidden_sizes=(32, 16), seed=0)
    for a, b in zip(pol.parameters(), same.parameters(), strict=True):
        assert torch.equal(a, b)
    w0 = pol.actor[0].weight
    assert torch.allclose(w0.T @ w0, 2 * torch.eye(15), atol=1e-5)  # orthogonal, gain sqrt 2
    head = pol.actor[-1].weight
    assert torch.allclose(head @ head.T, 1e-4 * torch.eye(12), atol=1e-7)  # gain 0.01
    obs, w = torch.zeros(7, 12), torch.full((7, 3), 1 / 3)
    assert pol.get_value(obs, w).shape == (7,)
    assert pol.act(obs.numpy(), np.array([1.0, 0, 0]), deterministic=True).shape == (7, 3)
    with pytest.raises(ValueError, match="expected obs"):
        pol.get_value(torch.zeros(7, 11), w)


def _per_component(pol: ContextualActorCritic, obs: torch.Tensor, w: torch.Tensor,
                   act: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
    """The reference: log-prob, entropy and value from log_probs, one component at a time."""
    logps = pol.log_probs(obs, w, mask)
    logp = sum(lp.gather(-1, act[:, i:i + 1]).squeeze(-1) for i, lp in enumerate(logps))
    ent = -sum(torch.where(lp.exp() > 0, lp.exp() * lp, 0.0).sum(-1) for lp in logps)
    return logp, ent, pol.get_value(obs, w)


@pytest.mark.parametrize("masked", [False, True])
def test_learner_score_equals_per_component_scoring(masked: bool) -> None:
    """get_action_and_value and score_grid (one log-softmax over a padded grid, -inf masking)
    give the log-probability, entropy, value and gradients of log_probs' per-component path,
    a fully masked component included (uniform in both)."""
    pol = ContextualActorCritic(6, 2, [5, 3, 4], hidden_sizes=(16,), seed=0)
    g = torch.Generator().manual_seed(1)
    obs, w = torch.randn(300, 6, generator=g), torch.rand(300, 2, generator=g)
    mask = (torch.rand(300, 12, generator=g) > 0.4) if masked else None
    if masked:
        mask[:, 5] = True  # every row keeps a choice of the second component ...
        mask[:20, 5:8] = False  # ... except 20 rows, where it is fully masked
    act, *_ = pol.get_action_and_value(obs, w, mask=mask, generator=g)
    reference = _per_component(pol, obs, w, act, mask)
    scored = pol.score_grid(obs, w, act, pol.choice_grid(mask))
    torch.testing.assert_close(pol.get_action_and_value(obs, w, act, mask)[1:], scored)
    grads = []
    for logp, ent, value in (reference, scored):
        pol.zero_grad()
        (logp.sum() + ent.sum() + value.sum()).backward(retain_graph=True)
        grads.append([p.grad.clone() for p in pol.parameters()])
    for ref, new in zip(reference, scored, strict=True):
        torch.testing.assert_close(new, ref, rtol=1e-5, atol=1e-5)
    for ref, new in zip(*grads, strict=True):
        assert torch.isfinite(new).all()
        torch.testing.assert_close(new, ref, rtol=1e-4, atol=1e-4)
    if masked:  # the fully masked component is uniform over its three choices
        torch.testing.assert_close(scored[1][:20] - reference[1][:20], torch.zeros(20))


def test_per_context_normalisation_and_minibatches() -> None:
    from selfplay.ppo_batch import Batch, normalise_per_context

    g = torch.Generator().manual_seed(0)
    adv = torch.randn(101, generator=g) * 5 + 3
    group = torch.tensor([0] * 60 + [2] * 40 + [1])[torch.randperm(101, generator=g)]
    w = torch.eye(3)[group] * 0.7 + 0.1  # archetype = argmax; group 1 has one sample
    out = normalise_per_context(adv, w)
    for k in range(3):
        a = adv[group == k]
        expect = (a - a.mean()) / (a.std() + 1e-8) if a.numel() > 1 else torch.zeros(1)
        torch.testing.assert_close(out[group == k], expect)
    pol = ContextualActorCritic(4, 3, [2, 3], hidden_sizes=(8,), seed=0)
    n = 101
    mask = torch.rand(n, 5, generator=g) > 0.3
    batch = Batch(torch.randn(n, 4), w, torch.zeros(n, 2, dtype=torch.long), torch.randn(n),
                   torch.randn(n), adv, torch.randn(n), pol.choice_grid(mask))
    perm = torch.randperm(n, generator=g)
    for mb, idx in zip(batch.minibatches(perm, 4), torch.tensor_split(perm, 4), strict=True):
        assert torch.equal(mb.obs, batch.obs[idx]) and torch.equal(mb.returns, batch.returns[idx])
        assert torch.equal(mb.choices.blocked, batch.choices.blocked[idx])

# ---- learning -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained() -> tuple[ContextualActorCritic, list[dict], VectorNavigation]:
    env = VectorNavigation(256, TINY, seed=0)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    trainer = PPOTrainer(env, pol, tiny_config(), ContextSampler(2, seed=0), seed=0)
    history = trainer.train(total_steps=LEARN_UPDATES * trainer.steps_per_update)
    return pol, history, env


def test_ppo_learns_tiny_navigation(trained) -> None:
    _, history, _ = trained
    curve = [s["episode_return_mean"] for s in history]
    ev = [s["explained_variance"] for s in history]
    print("return curve:", np.round(curve, 2), "sps:", [round(s["sps"]) for s in history])
    print("explained variance:", np.round(ev, 2))
    assert len(history) == LEARN_UPDATES
    assert curve[0] < -12.0  # random behaviour is far from the goals
    assert curve[-1] > LEARN_THRESHOLD
    assert min(ev[1:]) > 0.1  # the critic is alive (a saturated tanh critic gives ~0)
    assert all(s["num_episodes"] == 2 * 256 for s in history)
    for key in ("approx_kl", "clipfrac", "explained_variance", "policy_loss", "value_loss"):
        assert all(np.isfinite(s[key]) for s in history), key
    assert history[-1]["global_step"] == LEARN_UPDATES * 2 * 30 * 256


@pytest.mark.parametrize("w", [[1.0, 0.0], [0.0, 1.0], [0.25, 0.75], [0.6, 0.4]])
def test_trained_policy_ends_near_barycentre(trained, w: list[float]) -> None:
    pol, _, train_env = trained
    w = np.array(w)
    env = VectorNavigation(64, TINY, seed=123)
    env.set_weights(w)
    obs = env.reset()
    for _ in range(TINY.max_steps - 1):
        obs = env.step(pol.act(obs, w, deterministic=True)).obs
    target = optimal_position(train_env.goals, w)
    dist = np.linalg.norm(obs[:, :2] - target, axis=1)
    assert dist.mean() < 0.1, dist.mean()  # goals are ~1 apart; start is ~0.25-0.5 away


# ---- trainer mechanics ----------------------------------------------------------------------
def small_trainer(seed: int = 0, pol_seed: int = 0, env_seed: int = 0) -> PPOTrainer:
    cfg = NavConfig(dims=2, num_goals=2, max_steps=10)
    env = VectorNavigation(8, cfg, seed=env_seed)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=pol_seed)
    pc = PPOConfig.nav5d(
        episode_length=10,
        episodes_per_update=2,
        num_epochs=2,
        batch_size=64,
        anneal_lr=True,
        total_steps=8 * 20 * 5,
    )
    return PPOTrainer(env, pol, pc, ContextSampler(2, alpha=1.0, seed=seed), seed=seed)


def comparable(stats: dict) -> dict:
    out = {k: v for k, v in stats.items() if k not in ("sps", "rollout_sps", "time", "episodes")}
    out["episodes"] = [
        (e.episode_return, e.subreward_returns.tolist(), e.length, e.weights.tolist(), e.row)
        for e in stats["episodes"]
    ]
    return out


def test_same_seed_same_run_and_resume_is_identical(tmp_path) -> None:
    a = small_trainer()
    a.train_update()
    path = save_trainer_state(tmp_path / "trainer.pt", a.state_dict())
    second = comparable(a.train_update())
    assert second["lr_actor"] < a.config.actor_lr  # annealing is on
    b = small_trainer()
    b.train_update()
    assert comparable(b.train_update()) == second  # same seed, same run
    c = small_trainer(seed=9, pol_seed=9, env_seed=9)  # different everything, then resume
    c.load_state_dict(load_trainer_state(path))
    assert comparable(c.train_update()) == second
    for p, q in zip(a.policy.parameters(), c.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="not a trainer checkpoint"):
        load_trainer_state(save_policy(tmp_path / "p.pt", a.policy, {}))


class DyingNav(VectorNavigation):
    """Navigation where odd rows die after 4 steps and stay inactive until the episode ends."""

    def step(self, actions: np.ndarray) -> StepBatch:
        t = self._t.copy()  # steps already taken in the episode, before this one
        b = super().step(actions)
        dead_before = (self._rows % 2 == 1) & (t >= 4)
        active = ~dead_before
        terminated = (self._rows % 2 == 1) & (t == 3)
        sub = np.where(active[:, None], b.subrewards, 0).astype(np.float32)
        rew = np.where(active, b.rewards, 0).astype(np.float32)
        return dataclasses.replace(
            b, active=active, terminated=terminated, subrewards=sub, rewards=rew
        )


def test_inactive_rows_excluded_and_opponent_rows() -> None:
    cfg = NavConfig(dims=2, num_goals=2, max_steps=10)
    env = DyingNav(6, cfg, seed=0)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
    calls: list[tuple] = []

    def opponent(obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        calls.append((obs.shape, w.copy(), mask))
        return np.zeros((obs.shape[0], 3), dtype=np.int64)

    pc = PPOConfig.nav5d(episode_length=10, episodes_per_update=2, num_epochs=1, batch_size=16)
    tr = PPOTrainer(
        env, pol, pc, ContextSampler(2, seed=0), seed=0, learner_rows=[0, 1, 2], opponent=opponent
    )
    stats = tr.train_update()
    # rows 0, 2 act 20 steps; row 1 acts 4 of every 10 steps
    assert stats["num_samples"] == 20 + 20 + 8
    # The step budget counts every learner row; active_steps only the transitions that acted.
    assert stats["global_step"] == 3 * 20 and stats["active_steps"] == 48 == tr.active_steps
    lengths = sorted((e.row, e.length) for e in stats["episodes"])
    assert lengths == [(0, 10), (0, 10), (1, 4), (1, 4), (2, 10), (2, 10)]
    # Navigation allows every choice, so the opponent is told so with mask=None.
    assert len(calls) == 20 and calls[0][0] == (3, 6) and calls[0][2] is None
    # Every row gets a fresh context per episode: 6 draws at reset, 6 at each episode end.
    replay = ContextSampler(2, seed=0)
    draws = [replay.sample(6) for _ in range(3)]
    ws = np.array([c[1] for c in calls])
    np.testing.assert_array_equal(ws[:10], np.broadcast_to(draws[0][3:], (10, 3, 2)))
    np.testing.assert_array_equal(ws[10:], np.broadcast_to(draws[1][3:], (10, 3, 2)))
    for row in range(3):  # records come in time order: episode 0 then episode 1
        got = [e.weights for e in stats["episodes"] if e.row == row]
        np.testing.assert_array_equal(got, [draws[0][row], draws[1][row]])
    np.testing.assert_array_equal(env.weights, draws[2])
    with pytest.raises(ValueError, match="give opponent"):
        PPOTrainer(env, pol, pc, ContextSampler(2), learner_rows=[0])


def test_gae_cuts_at_inactive_and_done() -> None:
    tr = small_trainer()
    buf = tr.collect_rollout()
    buf.active[3, 0] = False
    buf.dones[6, 0] = True
    adv, ret = tr.compute_gae(buf)
    c = tr.config
    r, v = buf.rewards[:, 0].double(), buf.values[:, 0].double()
    assert adv[3, 0] == 0
    np.testing.assert_allclose(float(adv[2, 0]), float(r[2] - v[2]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(adv[6, 0]), float(r[6] - v[6]), rtol=1e-5, atol=1e-6)
    d5 = r[5] + c.gamma * v[6] - v[5]
    np.testing.assert_allclose(
        float(adv[5, 0]), float(d5 + c.gamma * c.gae_lambda * adv[6, 0]), rtol=1e-5, atol=1e-6
    )
    torch.testing.assert_close(ret, adv + buf.values)


def test_presets_match_table_1() -> None:
    nav, derk = PRESETS["nav5d"], PPOConfig.derk()
    assert (nav.total_steps, nav.num_arenas, nav.episodes_per_update, nav.num_epochs) == (
        2_000_000,
        1,
        3,
        35,
    )
    assert (nav.batch_size, nav.clip_coef, nav.entropy_coef, nav.actor_lr, nav.critic_lr) == (
        2048,
        0.125,
        0.031,
        0.005,
        0.021,
    )
    assert (nav.gamma, nav.gae_lambda, nav.value_coef) == (0.91, 0.959, 0.5)
    assert (derk.total_steps, derk.num_arenas, derk.episodes_per_update, derk.num_epochs) == (
        500_000,
        32,
        4,
        20,
    )
    assert (derk.batch_size, derk.clip_coef, derk.entropy_coef, derk.actor_lr) == (
        4096,
        0.2,
        0.01,
        0.003,
    )
    assert (derk.critic_lr, derk.gamma, derk.gae_lambda, derk.rollout_steps) == (
        0.005,
        0.99,
        0.95,
        600,
    )
    assert PRESETS["derk"] == derk and derk.preset == "derk"
    for bad in ({"gamma": 1.5}, {"batch_size": 0}, {"actor_lr": -1.0}, {"entropy_coef": -0.1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PPOConfig(**bad)


# ---- checkpoints ----------------------------------------------------------------------------
META = {"preset": "nav5d", "observation_names": ["x_0", "x_1"], "subreward_names": ["a", "b"]}


def test_checkpoint_round_trip_identical_actions(tmp_path) -> None:
    pol = ContextualActorCritic(2, 2, [4, 4, 2], hidden_sizes=(16, 16), seed=3)
    with torch.no_grad():
        pol.actor[-1].weight.mul_(100)
    path = save_policy(tmp_path / "sub" / "policy.pt", pol, {**META, "steps": np.int64(5)})
    assert [p.name for p in path.parent.iterdir()] == ["policy.pt"]  # no temp file left
    loaded, meta = load_policy(path, expect={"subreward_names": ["a", "b"]})
    assert meta["steps"] == 5 and meta["architecture"]["hidden_sizes"] == [16, 16]
    obs = np.random.default_rng(0).uniform(-1, 1, (50, 2)).astype(np.float32)
    w = np.tile([0.3, 0.7], (50, 1))
    for det in (True, False):
        a = pol.act(obs, w, deterministic=det, generator=torch.Generator().manual_seed(1))
        wrapped = ContextualPolicy.load(path, expect={"observation_names": ["x_0", "x_1"]})
        b = wrapped.act(obs, w, deterministic=det, generator=torch.Generator().manual_seed(1))
        np.testing.assert_array_equal(a, b)
    assert wrapped.subreward_names == ["a", "b"]
    np.testing.assert_array_equal(wrapped(obs, w).shape, (50, 3))


def test_corrupt_and_mismatched_checkpoints_raise(tmp_path) -> None:
    pol = ContextualActorCritic(2, 2, [4, 4, 2], seed=0)
    path = save_policy(tmp_path / "policy.pt", pol, META)
    with pytest.raises(ValueError, match=r"subreward_names.*\['a', 'b'\].*missing: \['c'\]"):
        load_policy(path, expect={"subreward_names": ["a", "c"]})
    with pytest.raises(ValueError, match="observation_names"):
        load_policy(path, expect={"observation_names": ["x_1", "x_0"]})
    data = path.read_bytes()
    for name, blob in (("trunc.pt", data[: len(data) // 2]), ("junk.pt", b"not a checkpoint")):
        (tmp_path / name).write_bytes(blob)
        with pytest.raises(ValueError, match=f"{name}.*not a readable"):
            load_policy(tmp_path / name)
    torch.save(
        {"format": "crlirl.contextual_policy.v1", "metadata_json": "{}"}, tmp_path / "nokey.pt"
    )
    with pytest.raises(ValueError, match="nokey.pt.*state_dict"):
        load_policy(tmp_path / "nokey.pt")
    sd = {k: v for k, v in pol.state_dict().items() if not k.startswith("critic.2")}
    torch.save(
        {
            "format": "crlirl.contextual_policy.v1",
            "state_dict": sd,
            "metadata_json": '{"architecture": ' + str(pol.architecture()).replace("'", '"') + "}",
        },
        tmp_path / "missing.pt",
    )
    with pytest.raises(ValueError, match=r"(?s)missing.pt.*critic\.2"):
        load_policy(tmp_path / "missing.pt")
    torch.save(
        {"format": "crlirl.contextual_policy.v1", "state_dict": {}, "metadata_json": "{}"},
        tmp_path / "noarch.pt",
    )
    with pytest.raises(ValueError, match="architecture"):
        load_policy(tmp_path / "noarch.pt")
    with pytest.raises(ValueError, match="JSON-able"):
        save_policy(tmp_path / "bad.pt", pol, {"x": object()})


def test_rollout_sampler_draws_the_policy_distribution() -> None:
    """get_action_and_value's draws (Gumbel-max on the grid) follow pi's categorical in each
    component, never take a masked choice, and come with their log-probability and value."""
    pol = ContextualActorCritic(6, 2, [5, 3, 4], hidden_sizes=(16,), seed=0)
    g = torch.Generator().manual_seed(0)
    n = 20000
    obs, w = torch.randn(2, 6, generator=g), torch.rand(2, 2, generator=g)
    mask = torch.rand(2, 12, generator=g) > 0.4
    mask[:, [0, 5, 8]] = True
    mask[1, 5:8] = False  # row 1's second component fully masked: uniform
    rep = (obs.repeat(n, 1), w.repeat(n, 1), mask.repeat(n, 1))
    act, logp, _, value = pol.get_action_and_value(*rep[:2], mask=rep[2], generator=g)
    torch.testing.assert_close(logp, _per_component(pol, *rep[:2], act, rep[2])[0])
    torch.testing.assert_close(value, pol.get_value(*rep[:2]))
    probs = [lp.exp() for lp in pol.log_probs(obs, w, mask)]
    probs[1][1] = torch.full((3,), 1 / 3)
    for c, p in enumerate(probs):
        for r in range(2):
            freq = torch.bincount(act[r::2, c], minlength=p.shape[1]).float() / n
            assert torch.all(freq[p[r] < 1e-12] == 0)  # masked choices are never drawn
            assert (freq - p[r]).abs().max() < 0.015  # 4 sd of a frequency from 20,000 draws
