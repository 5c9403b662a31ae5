"""Amortised IRL (irl/response.py, irl/amortised.py) and ``irl.infer --method amortised``.

Everything runs on a 2-goal navigation task with a small scripted policy (a walker towards the
w-weighted barycentre of the goals that takes a random action some of the time), so a real
response model simulates in well under a second.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from arena.navigation import NavConfig, VectorNavigation
from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior, infer_returns
from irl.demos import save_demos
from irl.population import record_population
from irl.response import (
    DesignConfig,
    ResponseModel,
    build_response,
    load_response,
    policy_sha256,
)
from irl.response.rationality import RandomActing
from irl.rollouts import SlotSeededActor
from irl.trajectories import env_config_dict
from selfplay.checkpoint import save_policy
from selfplay.policy import ContextualActorCritic

NAV = NavConfig(dims=2, num_goals=2, max_steps=20)


def nav_factory(n: int) -> VectorNavigation:
    return VectorNavigation(n, NAV)


class Walker(torch.nn.Module):
    """Strides along the axis furthest from the barycentre sum_k w_k g_k; with probability
    ``noise`` a uniformly random direction instead (a seeded generator of its own)."""

    def __init__(self, noise: float = 0.3, seed: int = 0) -> None:
        super().__init__()
        self.register_buffer("goals", torch.as_tensor(NAV.goals()))
        self.register_buffer("noise", torch.tensor(float(noise)))
        self.rng = np.random.default_rng(seed)

    def forward(self, obs: np.ndarray, w: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        pos = np.asarray(obs, np.float64)[:, : NAV.dims]
        diff = np.asarray(w, np.float64) @ self.goals.numpy() - pos
        axis = np.abs(diff).argmax(axis=1)
        direction = 2 * axis + (diff[np.arange(len(pos)), axis] < 0)
        rand = self.rng.random(len(pos)) < float(self.noise)
        direction[rand] = self.rng.integers(0, 2 * NAV.dims, rand.sum())
        stride = np.full(len(pos), 1)  # 0.03 per step
        return np.stack([direction, stride, np.zeros(len(pos), np.int64)], axis=1)


DESIGN = DesignConfig(episodes=48, grid=9, degree=3, seed=0)


@pytest.fixture(scope="module")
def walker() -> Walker:
    return Walker()


@pytest.fixture(scope="module")
def model(walker: Walker) -> ResponseModel:
    return build_response(walker, nav_factory, DESIGN, progress=False)


def draw_players(model: ResponseModel, n_players: int, episodes: int, seed: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic players at design points, their episodes resampled from the model's own."""
    rng = np.random.default_rng(seed)
    g = rng.integers(0, len(model.design), n_players)
    e = rng.integers(0, model.episodes, (n_players, episodes))
    return model.design[g], model.returns[g[:, None], e]


# ---- the response model file ------------------------------------------------------------
def test_response_file_round_trips_and_checks(model: ResponseModel, walker: Walker,
                                              tmp_path: Path) -> None:
    path = model.save(tmp_path / "resp.npz")
    back = load_response(path, walker, env_config_dict(nav_factory(1)))
    np.testing.assert_array_equal(back.returns, model.returns)
    np.testing.assert_array_equal(back.design, model.design)
    assert back.subreward_names == ("goal_0", "goal_1") and back.degree == DESIGN.degree
    assert back.info["episodes"] == DESIGN.episodes and back.info["env_steps"] > 0
    assert model.design.shape == (9, 2) and model.returns.shape == (9, 48, 2)
    # The walker heads for the barycentre: goal 0's return rises with w_0.
    assert model.design_means()[-1, 0] > model.design_means()[0, 0] + 1.0


def test_response_refuses_other_policy_and_env(model: ResponseModel, tmp_path: Path) -> None:
    path = model.save(tmp_path / "resp.npz")
    with pytest.raises(ValueError, match="policy sha256"):
        load_response(path, Walker(noise=0.5))
    other = env_config_dict(VectorNavigation(1, NavConfig(dims=2, num_goals=2, max_steps=25)))
    with pytest.raises(ValueError, match=r"env_config\['max_steps'\] is 20 in the model, 25"):
        load_response(path, env_config=other)


def test_response_refuses_truncated_and_corrupted_files(model: ResponseModel,
                                                        tmp_path: Path) -> None:
    data = model.save(tmp_path / "resp.npz").read_bytes()
    (tmp_path / "short.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable response model: truncated at byte"):
        load_response(tmp_path / "short.npz")
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    (tmp_path / "flipped.npz").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match="resp|flipped"):
        load_response(tmp_path / "flipped.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="missing members"):
        load_response(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError, match="python -m irl.response"):
        load_response(tmp_path / "absent.npz")


# ---- inference --------------------------------------------------------------------------
def test_recovers_far_apart_players_in_order(model: ResponseModel, walker: Walker) -> None:
    w0 = np.array([0.1, 0.5, 0.9])
    pop = record_population(walker, nav_factory, np.stack([w0, 1 - w0], 1), episodes=16,
                            seed=3, lean=True)  # fmt: skip
    post = infer_returns(model, pop.returns, ("goal_0", "goal_1"))
    assert np.all(np.diff(post.mean[:, 0]) > 0.15), post.mean[:, 0]
    assert np.all(post.lower <= post.mean) and np.all(post.mean <= post.upper)
    np.testing.assert_allclose(post.mean.sum(axis=1), 1.0)


def test_one_episode_gives_a_wide_but_valid_interval(model: ResponseModel) -> None:
    _, returns = draw_players(model, 1, 32, seed=1)
    est = AmortisedEstimator(model)
    many, one = est(returns), est([returns[0, :1]])
    width_one = (one.upper - one.lower)[0, 0]
    assert width_one > 1.5 * (many.upper - many.lower)[0, 0]
    assert 0 <= one.lower[0, 0] <= one.mean[0, 0] <= one.upper[0, 0] <= 1
    assert np.isfinite(one.sd).all() and one.count[0] == 1
    assert one.wide[0] == (width_one > AmortisedConfig().wide_width)


def test_bad_returns_are_refused(model: ResponseModel) -> None:
    _, returns = draw_players(model, 3, 8, seed=2)
    bad = returns.copy()
    bad[1, 4, 0] = np.nan
    with pytest.raises(ValueError, match="player 1: returns contain NaN"):
        infer_returns(model, bad)
    with pytest.raises(ValueError, match="player 2: returns contain NaN"):
        infer_returns(model, [returns[0], returns[1], bad[1]])
    with pytest.raises(ValueError, match=r"sub-rewards \['goal_0', 'goal_1'\] in the model"):
        infer_returns(model, returns, subreward_names=("dmg", "heal"))
    with pytest.raises(ValueError, match=r"expected \(n, 2\)"):
        infer_returns(model, [np.zeros((4, 3))])
    with pytest.raises(ValueError, match="no episodes"):
        infer_returns(model, [np.zeros((0, 2))])


def test_shards_give_identical_results(model: ResponseModel) -> None:
    _, returns = draw_players(model, 300, 12, seed=4)
    whole = AmortisedEstimator(model, AmortisedConfig(chunk=64))(returns)
    est = AmortisedEstimator(model, AmortisedConfig(chunk=1000))
    parts = [est(returns[a:b]) for a, b in ((0, 37), (37, 200), (200, 300))]
    for name in Posterior.ARRAYS:
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                      getattr(whole, name))  # fmt: skip


@pytest.mark.parametrize("features", ["quantiles", "returns"])
def test_coverage_on_players_drawn_from_the_model(model: ResponseModel, features: str) -> None:
    w, returns = draw_players(model, 400, 16, seed=5)
    post = AmortisedEstimator(model, AmortisedConfig(features=features))(returns)
    inside = (w[:, 0] >= post.lower[:, 0]) & (w[:, 0] <= post.upper[:, 0])
    print(features, "coverage", inside.mean(), "width", (post.upper - post.lower)[:, 0].mean())
    assert 0.82 <= inside.mean() <= 0.99
    assert np.abs(post.mean[:, 0] - w[:, 0]).mean() < 0.15


# ---- the command lines ------------------------------------------------------------------
def test_response_and_infer_cli_amortised(tmp_path: Path, capsys) -> None:
    from irl.infer import main as infer_main
    from irl.response.__main__ import main as response_main

    env = nav_factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=2)
    meta = {"observation_names": list(env.observation_names),
            "subreward_names": list(env.subreward_names), "env_config": env_config_dict(env)}
    ckpt = save_policy(tmp_path / "pol.pt", pol, meta)
    resp = tmp_path / "models" / "pol.response.npz"  # not beside the policy: given by hand
    assert response_main(["--policy", str(ckpt), "--out", str(resp), "--episodes", "6",
                          "--grid", "5", "--no-progress"]) == 0  # fmt: skip
    pop = record_population(pol, nav_factory, np.array([[0.2, 0.8], [0.7, 0.3]]), episodes=5,
                            seed=0, user_ids=[4, 9])  # fmt: skip
    demos = save_demos(tmp_path / "demos.npz", pop.trajectories)
    out = tmp_path / "out"
    args = ["--policy", str(ckpt), "--demos", str(demos), "--out", str(out), "--no-progress",
            "--overwrite"]
    assert infer_main([*args, "--response", str(resp)]) == 0
    assert "90% interval" in capsys.readouterr().out
    rows = json.loads((out / "recovered_weights.json").read_text())["users"]
    assert [r["user_id"] for r in rows] == [4, 9] and rows[1]["w_true_goal_0"] == 0.7
    for r in rows:
        assert r["lower_goal_0"] <= r["w_hat_goal_0"] <= r["upper_goal_0"]
        assert r["episodes"] == 5 and isinstance(r["wide"], bool)
    assert "lower_goal_0" in (out / "recovered_weights.csv").read_text().splitlines()[0]
    assert (out / "intervals.png").read_bytes()[:4] == b"\x89PNG"
    report = (out / "report.html").read_text()
    assert "w_goal_0 (90% interval)" in report and "method: amortised" in report
    # Another policy's response model is refused with the reason; none given: built here.
    other = save_policy(tmp_path / "other.pt", ContextualActorCritic(
        env.observation_size, 2, env.action_nvec, seed=3), meta)  # fmt: skip
    assert infer_main([*args[:1], str(other), *args[2:], "--response", str(resp)]) == 2
    assert "policy sha256" in capsys.readouterr().err
    capsys.readouterr()
    assert infer_main([*args, "--response-episodes", "4", "--response-grid", "4",
                       "--greedy-level"]) == 0  # fmt: skip
    said = capsys.readouterr().out  # the simulation ahead is announced, with its size
    assert "simulating one (4 design points x 4 episodes = 16 episodes, then the greedy" in said
    assert load_response(out / "response_model.npz", pol).episodes == 4
    assert load_response(out / "response_model_greedy.npz", pol).info["deterministic"]
    rows = json.loads((out / "recovered_weights.json").read_text())["users"]
    assert all(abs(r["p_sampled"] + r["p_greedy"] - 1) < 1e-9 for r in rows)
    # Two rates of random actions: each player's rate is read between them, with its interval.
    noisy = tmp_path / "models" / "pol.random0.5.response.npz"
    assert response_main(["--policy", str(ckpt), "--out", str(noisy), "--episodes", "6",
                          "--grid", "5", "--epsilon", "0.5", "--no-progress"]) == 0
    assert infer_main([*args, "--response", str(resp), str(noisy)]) == 0
    rows = json.loads((out / "recovered_weights.json").read_text())["users"]
    for r in rows:
        assert 0.0 <= r["epsilon_lower"] <= r["epsilon"] <= r["epsilon_upper"] <= 0.5
        assert "p_sampled" not in r and "p_greedy" not in r
    assert "epsilon_lower" in (out / "recovered_weights.csv").read_text().splitlines()[0]
    assert infer_main([*args, "--response", str(resp), str(noisy), "--population-prior"]) == 0
    summary = json.loads((out / "recovered_weights.json").read_text())["summary"]
    assert abs(sum(summary["level_prior"].values()) - 1) < 1e-9
    assert list(summary["level_prior"]) == summary["levels"]
    # --refine K: K gradient-IRL iterations from the amortised estimate. The unclamped loss
    # (Derk preset): nav5d's max(0, L) may leave w still for 3 steps on some draws.
    assert infer_main([*args, "--method", "amortised", "--response", str(resp), "--refine", "3",
                       "--preset", "derk", "--n-sim", "2"]) == 0  # fmt: skip
    rows = json.loads((out / "recovered_weights.json").read_text())["users"]
    for r in rows:
        assert r["env_steps"] == 3 * 2 * NAV.max_steps  # K iterations of N_sim episodes
        assert abs(r["w_hat_goal_0"] + r["w_hat_goal_1"] - 1) < 1e-9
        assert r["w_hat_goal_0"] != r["amortised_goal_0"]  # it moved from the start
    # A response model lying beside the policy (<stem>.response.npz, as the shipped ones do)
    # is the default: used as it is, nothing simulated.
    beside = tmp_path / "pol.response.npz"
    beside.write_bytes(resp.read_bytes())
    assert not (out / "response_model.npz").exists()  # the last run replaced the whole set
    capsys.readouterr()
    assert infer_main(args) == 0
    assert "simulating" not in capsys.readouterr().out
    summary = json.loads((out / "recovered_weights.json").read_text())["summary"]
    assert summary["response"] == [str(beside)] and not (out / "response_model.npz").exists()


def test_rationality_levels_tell_greedy_from_sampling_players(model: ResponseModel) -> None:
    # The walker without its random moves stands in for the policy acting greedily.
    calm = build_response(Walker(noise=0.0), nav_factory, DESIGN, progress=False)
    greedy = replace(calm, policy_sha256=model.policy_sha256,
                     info={**calm.info, "deterministic": True})
    est = AmortisedEstimator([model, greedy])
    assert est.levels == ("sampled", "greedy")
    # At design points: the calm walker's returns are almost deterministic, so between
    # points the straight-line smoother's error would dominate its likelihood.
    w0 = np.array([0.25, 0.75])
    w = np.stack([w0, 1 - w0], 1)
    noisy = record_population(Walker(seed=7), nav_factory, w, episodes=16, seed=8, lean=True)
    calm_pop = record_population(Walker(noise=0.0), nav_factory, w, episodes=16, seed=8,
                                 lean=True)  # fmt: skip
    p_noisy, p_calm = est(noisy.returns), est(calm_pop.returns)
    assert np.all(p_noisy.rationality[:, 0] > 0.5) and np.all(p_calm.rationality[:, 1] > 0.9)
    np.testing.assert_allclose(p_calm.rationality.sum(axis=1), 1.0)
    assert np.all(np.abs(p_calm.mean[:, 0] - w0) < 0.1), p_calm.mean
    with pytest.raises(ValueError, match="same level"):
        AmortisedEstimator([model, model])


def test_random_acting_level_shares_the_policy_hash() -> None:
    env = nav_factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=4)
    small = DesignConfig(episodes=4, grid=3, degree=1)
    base = build_response(pol, nav_factory, small, progress=False)
    noisy = build_response(pol, nav_factory, replace(small, epsilon=0.5), progress=False)
    assert noisy.policy_sha256 == base.policy_sha256 == policy_sha256(pol)
    est = AmortisedEstimator([base, noisy], AmortisedConfig(epsilon_step=0.0))
    assert est.levels == ("sampled", "random0.5")
    # By default the rate between them is read continuously (irl.amortised.surrogate.epsilon_axis).
    axis = AmortisedEstimator([base, noisy]).levels
    assert axis[0] == "sampled" and axis[1] == "random0.025" and axis[-1] == "random0.5"
    assert len(axis) == 21
    actions = RandomActing(pol, 1.0, seed=0)(np.zeros((64, env.observation_size)),
                                             np.full((64, 2), 0.5), None)  # fmt: skip
    assert actions.shape == (64, 3) and np.all((actions >= 0) & (actions < env.action_nvec))
    assert len(np.unique(actions[:, 0])) > 1  # uniformly random, not the policy's choice
    with pytest.raises(ValueError, match="epsilon"):
        DesignConfig(epsilon=0.2, deterministic=True)


def test_random_acting_in_a_rollout_is_keyed_per_episode() -> None:
    """A rate model's episodes depend on their seeds alone: any split of the design gives
    the same numbers, and the random steps come at the rate asked, uniform over the mask."""
    env = nav_factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=4)
    with torch.no_grad():  # a policy sure of its first choices: random steps stand out
        starts = np.cumsum([0, *env.action_nvec[:-1]])
        pol.actor[-1].bias[torch.as_tensor(starts)] += 20.0
    cfg = DesignConfig(episodes=6, grid=4, degree=1, epsilon=0.3, workers=1)
    whole = build_response(pol, nav_factory, cfg, progress=False)
    split = build_response(pol, nav_factory, replace(cfg, max_slots=5), progress=False)
    np.testing.assert_array_equal(whole.returns, split.returns)
    assert not np.array_equal(whole.returns, build_response(
        pol, nav_factory, replace(cfg, epsilon=0.0), progress=False).returns)  # fmt: skip

    keys = np.arange(1, 4001, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    obs, w = np.zeros((4000, env.observation_size)), np.full((4000, 2), 0.5)
    greedy = SlotSeededActor(pol, keys, deterministic=True)(obs, w)
    mask = np.ones((4000, sum(env.action_nvec)), bool)
    mask[:, 1] = False  # the second choice of the first component is never allowed
    for eps in (0.0, 0.25, 1.0):
        acts = SlotSeededActor(RandomActing(pol, eps), keys, deterministic=True)(obs, w, mask)
        off = (acts != greedy).any(axis=1)
        # A random step repeats the greedy action by chance (1/n per component), so the
        # share of steps off the greedy action is below eps but near it.
        assert (off.mean() == 0.0) if eps == 0 else (0.6 * eps < off.mean() <= eps), off.mean()
        assert not np.any(acts[:, 0] == 1)
        if eps == 1.0:  # uniform over the allowed choices of the first component
            counts = np.bincount(acts[:, 0], minlength=env.action_nvec[0])
            allowed = np.delete(counts, 1)
            assert allowed.min() > 0.8 * allowed.mean(), counts


def test_rows_without_a_choice_take_it_and_leave_the_others_as_they_were() -> None:
    """A row allowed one choice per component (a dead unit) gets that choice with no
    forward; every other row acts as in a batch of its own."""
    env = nav_factory(1)
    pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=4)
    rng = np.random.default_rng(0)
    n, nvec = 300, np.asarray(env.action_nvec)
    keys = rng.integers(1, 2**63, size=n, dtype=np.uint64)
    obs, w = rng.normal(size=(n, env.observation_size)), rng.dirichlet([1, 1], size=n)
    mask = rng.random((n, nvec.sum())) < 0.7
    forced = rng.random(n) < 0.3
    starts = np.cumsum([0, *nvec[:-1]])
    only = rng.integers(0, nvec, size=(n, len(nvec)))
    mask[forced] = False
    for c, start in enumerate(starts):
        mask[forced, start + only[forced, c]] = True
    for deterministic in (False, True):
        acts = SlotSeededActor(pol, keys, deterministic)(obs, w, mask)
        np.testing.assert_array_equal(acts[forced], only[forced])
        free = ~forced
        alone = SlotSeededActor(pol, keys[free], deterministic)(obs[free], w[free], mask[free])
        np.testing.assert_array_equal(acts[free], alone)


def test_a_policy_ensemble_widens_intervals_by_the_spread_of_other_policies(
        model: ResponseModel) -> None:
    """Players are at best another policy trained the same way: the spread of other
    policies' responses around this one's joins every player's covariance. A noisier
    walker (another "policy") widens the intervals; the policy itself is refused."""
    other = build_response(Walker(noise=0.6, seed=1), nav_factory, DESIGN, progress=False)
    other = replace(other, policy_sha256="0" * 64)  # a different policy's file
    w, returns = draw_players(model, 20, 16, seed=4)
    plain = AmortisedEstimator(model)(returns)
    widened_est = AmortisedEstimator(model, ensemble=[other])
    widened = widened_est(returns)
    assert np.all(np.linalg.eigvalsh(widened_est.policy_spread) >= -1e-12)
    assert np.trace(widened_est.policy_spread) > 0
    assert np.all(widened.sd[:, 0] >= plain.sd[:, 0] - 1e-9)
    assert widened.sd[:, 0].mean() > 1.2 * plain.sd[:, 0].mean()
    with pytest.raises(ValueError, match="the policy itself"):
        AmortisedEstimator(model, ensemble=[model])
