"""Reading w from a player's own actions (irl/action_read.py): exact for the policy's own
players, refused for those the likelihood does not describe (another policy, greedy)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

import irl
from arena import VectorArena
from irl.action_likelihood import CategoricalSteps
from irl.action_read import read_actions
from irl.amortised import AmortisedEstimator
from irl.ensemble import default_own_models
from irl.population import DERK_POPULATION, record_population, sample_weights
from irl.response.design import simplex_lattice
from irl.response.rationality import RandomActing
from irl.shipped import DATA, DEFAULT_POLICY
from irl.stencil_newton import (
    lattice_peaks,
    maximise,
    maximise_from_others,
    maximise_from_starts,
    project,
    quadratic,
    refit_local,
    stencil,
    weight_sd,
)
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config

OTHER = DATA / "derk_policy_v2_seed1.pt"  # a member: v2's recipe, another seed


@pytest.fixture(scope="module")
def v2() -> ContextualPolicy:
    return ContextualPolicy.load(DEFAULT_POLICY)


def players(policy, episodes: int = 16, deterministic: bool = False, seed: int = 7):
    w, _ = sample_weights(DERK_POPULATION, 2, seed)
    config = policy_arena_config(ContextualPolicy.load(DEFAULT_POLICY))
    return record_population(policy, lambda n: VectorArena(n, config), w[::5], episodes,
                             seed=seed, bot=HeuristicBot(), deterministic=deterministic)


def off(w: np.ndarray, by: float) -> np.ndarray:
    """Each row moved ``by`` along the first weight, away from the nearer end."""
    x = np.where(w[:, 0] < 0.5, w[:, 0] + by, w[:, 0] - by)
    return np.stack([x, 1.0 - x], axis=1)


def test_the_policys_own_players_are_read_closer_than_their_start(v2) -> None:
    own = players(v2)
    start = off(own.weights, 0.15)
    read = read_actions(v2, own.trajectories, own.user_ids, start)
    assert read.fits.all() and read.converged.all()
    error = np.abs(read.mean[:, 0] - own.weights[:, 0])
    assert error.mean() < 0.03 and error.max() < 0.08  # started 0.15 away
    np.testing.assert_allclose(read.mean.sum(axis=1), 1.0)
    inside = (read.lower[:, 0] <= own.weights[:, 0]) & (own.weights[:, 0] <= read.upper[:, 0])
    assert inside.sum() >= 6  # 90% intervals, 9 players
    assert np.all(read.sd[:, 0] > 0) and np.allclose(read.sd[:, 0], read.sd[:, 1])
    # From another start the same maximum.
    again = read_actions(v2, own.trajectories, own.user_ids, off(own.weights, 0.05))
    np.testing.assert_allclose(again.mean, read.mean, atol=2e-3)
    # A few players at a time (bounded memory), in any order: the same reading.
    order = np.arange(len(own.user_ids))[::-1]
    grouped = read_actions(v2, own.trajectories, own.user_ids[order], start[order],
                           max_rows=1500)
    np.testing.assert_array_equal(grouped.players, own.user_ids[order])
    np.testing.assert_allclose(grouped.mean, read.mean[order], atol=1e-5)


def test_players_the_likelihood_does_not_describe_do_not_fit(v2) -> None:
    other = players(ContextualPolicy.load(OTHER))
    assert not read_actions(v2, other.trajectories, other.user_ids, other.weights).fits.any()
    greedy = players(v2, deterministic=True)  # far likelier actions than the policy's own
    read = read_actions(v2, greedy.trajectories, greedy.user_ids, greedy.weights)
    assert not read.fits.any() and np.all(read.z > 4)


def test_a_random_action_rate_is_read_at_that_rate(v2) -> None:
    noisy = players(RandomActing(v2, 0.25))
    alone = read_actions(v2, noisy.trajectories, noisy.user_ids, noisy.weights, (0.0,))
    assert not alone.fits.any()
    both = read_actions(v2, noisy.trajectories, noisy.user_ids, noisy.weights, (0.0, 0.25))
    np.testing.assert_array_equal(both.rate, 0.25)
    assert both.fits.all()
    assert np.abs(both.mean[:, 0] - noisy.weights[:, 0]).mean() < 0.05


def test_only_players_who_fit_are_read_from_actions(v2) -> None:
    own, other = players(v2), players(ContextualPolicy.load(OTHER), seed=8)
    greedy = players(v2, deterministic=True, seed=9)
    demos = irl.Trajectories.concat([own.trajectories, *(
        replace(p.trajectories, users=p.trajectories.users + 100 * (i + 1))
        for i, p in enumerate((other, greedy)))])  # fmt: skip
    post = irl.infer_weights(demos, v2, progress=False, ignore_coplayers=True)
    returns = irl.infer_weights(demos, v2, progress=False, ignore_coplayers=True,
                                from_actions=False)
    assert post.from_actions.tolist() == [True] * 9 + [False] * 18
    assert returns.from_actions is None and "from_actions" in post.columns()
    for name in ("mean", "lower", "upper", "rationality"):
        np.testing.assert_array_equal(getattr(post, name)[9:], getattr(returns, name)[9:])
    truth = own.weights[:, 0]
    assert np.abs(post.mean[:9, 0] - truth).mean() < np.abs(returns.mean[:9, 0] - truth).mean()
    assert np.all((post.upper - post.lower)[:9, 0] < (returns.upper - returns.lower)[:9, 0])
    assert any("read from their actions" in n for n in post.notes)
    # Returns alone without the test: nothing is read from actions.
    plain = AmortisedEstimator(default_own_models()).infer_demos(demos)
    assert plain.from_actions is None


def synthetic(policy, w: np.ndarray, episodes: int, steps: int, seed: int = 0
              ) -> irl.Trajectories:
    """Demonstrations drawn from the policy itself at each row of ``w`` on random
    observations: the likelihood the reading assumes, exactly."""
    gen = torch.Generator().manual_seed(seed)
    e = len(w) * episodes
    obs = torch.randn(e, steps, policy.obs_size, generator=gen)
    ew = torch.as_tensor(np.repeat(w, episodes, axis=0), dtype=torch.float32)
    with torch.no_grad():
        lps = policy.log_probs(obs.reshape(e * steps, -1), ew.repeat_interleave(steps, 0))
    actions = torch.stack([torch.multinomial(lp.exp(), 1, generator=gen)[:, 0] for lp in lps],
                          -1).reshape(e, steps, -1)
    k = w.shape[1]
    return irl.Trajectories(obs.numpy(), actions.numpy(), np.zeros((e, steps, k)),
                            np.full(e, steps), ew.double().numpy(),
                            np.repeat(np.arange(len(w)), episodes),
                            tuple(f"r{i}" for i in range(k)),
                            tuple(f"o{i}" for i in range(policy.obs_size)),
                            metadata={"env_config": {"env": "synthetic"}})


def test_three_weights_on_an_env_without_masks() -> None:
    from selfplay.policy import ContextualActorCritic

    policy = ContextualActorCritic(6, 3, [5, 3], seed=0)
    with torch.no_grad():  # a policy that leans on w (a fresh network barely does)
        policy.actor[0].weight[:, -3:].mul_(10.0)
        policy.actor[-1].weight.mul_(50.0)
    w = np.array([[0.6, 0.3, 0.1], [0.2, 0.2, 0.6], [0.3, 0.5, 0.2], [0.05, 0.9, 0.05]])
    demos = synthetic(policy, w, episodes=8, steps=200)
    start = project(w + np.array([0.1, -0.05, -0.05]))
    read = read_actions(policy, demos, np.arange(4), start)
    assert read.fits.all() and np.all(read.sd > 0)
    assert np.all(np.abs(read.mean - w) < 4.0 * read.sd)
    np.testing.assert_allclose(read.mean.sum(axis=1), 1.0)
    # The maximum: likelier than the truth, the start and every point 0.01 around it (to
    # within 0.05, a tenth of what one sd away costs; near an edge the stencil sits inside).
    steps = CategoricalSteps(policy, demos, np.arange(4), 4096)
    rate = np.zeros(4)
    top = steps.log_lik(read.mean, rate)
    assert np.all(top >= steps.log_lik(w, rate)) and np.all(top > steps.log_lik(start, rate))
    for i, j in ((0, 1), (1, 2), (2, 0), (1, 0), (2, 1), (0, 2)):
        moved = read.mean.copy()
        moved[:, i] += 0.01
        moved[:, j] -= 0.01
        inside = moved.min(axis=1) >= 0
        assert np.all(top[inside] >= steps.log_lik(moved, rate)[inside] - 0.05)


def test_the_quadratic_through_the_stencil_is_exact() -> None:
    rng = np.random.default_rng(0)
    for free in (1, 2, 3):
        a = rng.normal(size=(free, free))
        hess, grad = -(a @ a.T + np.eye(free)), rng.normal(size=free)
        f = np.array([[5.0 + grad @ u + 0.5 * u @ hess @ u] for u in stencil(free)])
        g, h = quadratic(f, free)
        np.testing.assert_allclose(g[0], grad, atol=1e-12)
        np.testing.assert_allclose(h[0], hess, atol=1e-12)


class PeakedSteps:
    """A log likelihood steeper away from its peak than at it: -c |x|^2 / 2 - d |x|^4 in the
    free coordinates x = (w - peak)[:-1], whose curvature at the peak is c alone."""

    def __init__(self, peak: np.ndarray, c: float, d: float) -> None:
        self.peak, self.c, self.d = peak, c, d

    def log_lik(self, w, rates, only=None):
        x = (np.asarray(w) - self.peak)[:, :-1]
        r2 = (x * x).sum(axis=1)
        out = -0.5 * self.c * r2 - self.d * r2 * r2
        return out if only is None else np.where(only, out, 0.0)


def test_the_interval_is_the_curvature_at_the_maximum_not_over_the_stencil() -> None:
    peak = np.array([[0.3, 0.3, 0.4], [0.5, 0.2, 0.3]])
    sd = 0.002  # w pinned ten times closer than the stencil's step of 0.02
    steps = PeakedSteps(peak, 1.0 / sd**2, 1e9)  # the quartic term dominates at 0.02
    start = np.array([[0.32, 0.29, 0.39], [0.47, 0.22, 0.31]])
    rate = np.zeros(2)
    w, cov, converged = maximise(steps, start, rate, 0.02, 30, 1e-3)
    assert converged.all()
    coarse = weight_sd(cov)[:, :2]
    assert np.all(coarse < sd)  # the curvature over the stencil: the interval too narrow
    w, cov = refit_local(steps, w, cov, rate, converged, 0.02)
    np.testing.assert_allclose(w, peak, atol=2e-4)
    np.testing.assert_allclose(weight_sd(cov)[:, :2], sd, rtol=0.05)
    # A player left out is left as it was.
    w2, cov2 = refit_local(steps, w, cov * 0.5, rate, np.array([True, False]), 0.02)
    np.testing.assert_allclose(cov2[1], cov[1] * 0.5)


def test_a_peak_far_narrower_than_the_stencil_is_reached_and_its_curvature_read() -> None:
    """A quadratic through points 0.02 apart misleads every step towards a peak of sd
    0.001 with steep quartic walls (lunar lander's fuel weights); the stencil shrinks with
    the trust region, so every player ends within half a sd of the peak, with the curvature
    read nearer the peak than over the wide stencil (there: 1.2 sd off, sd 0.53 of the
    truth)."""
    peak = np.array([[0.3, 0.3, 0.4], [0.6, 0.1, 0.3], [0.2, 0.5, 0.3]])
    sd = 0.001
    steps = PeakedSteps(peak, 1.0 / sd**2, 1e10)
    start = peak + np.array([[0.03, -0.01, -0.02], [-0.04, 0.03, 0.01], [0.02, 0.02, -0.04]])
    rate = np.zeros(3)
    w, cov, converged = maximise(steps, start, rate, 0.02, 30, 1e-3)
    assert converged.all()
    np.testing.assert_allclose(w, peak, atol=0.5 * sd)
    assert np.all(weight_sd(cov)[:, :2] > 0.75 * sd)
    # Too few steps to get there: not converged.
    assert not maximise(steps, start, rate, 0.02, 3, 1e-3)[2].any()


class TwoPeaks:
    """Two Gaussian bumps in w: a low one at ``low``, the global one at ``high``."""

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        self.low, self.high = low, high

    def log_lik(self, w, rates, only=None):
        w = np.asarray(w)
        bump = lambda c, h: h * np.exp(-((w - c) ** 2).sum(axis=1) / (2 * 0.04**2))  # noqa: E731
        out = 100.0 * np.log(1e-3 + bump(self.low, 0.5) + bump(self.high, 1.0))
        return out if only is None else np.where(only, out, 0.0)


def test_a_start_in_a_local_basin_is_tried_again_from_the_lattice() -> None:
    low = np.array([[0.1, 0.1, 0.8], [0.15, 0.7, 0.15]])
    high = np.array([[0.6, 0.2, 0.2], [0.2, 0.2, 0.6]])
    steps, rate = TwoPeaks(low, high), np.zeros(2)
    lattice = simplex_lattice(3, 5)
    never = lambda w, ok: np.zeros(len(w), bool)  # noqa: E731
    w, _, converged = maximise(steps, low + 0.01, rate, 0.02, 30, 1e-3)
    np.testing.assert_allclose(w, low, atol=0.01)  # a local maximum
    w, cov, converged = maximise_from_starts(steps, low + 0.01, lattice, rate, 0.02, 30, 1e-3,
                                             never)
    assert converged.all()
    np.testing.assert_allclose(w, high, atol=0.01)
    # A start in the global basin, likelier than every lattice point: one start is enough.
    again = maximise_from_starts(steps, high + 0.005, lattice, rate, 0.02, 30, 1e-3, never)
    np.testing.assert_allclose(again[0], high, atol=0.01)


class Bumps:
    """Gaussian bumps in w (centre (P, K), height, width), the same for every rate."""

    def __init__(self, *bumps: tuple[np.ndarray, float, float]) -> None:
        self.bumps = bumps

    def log_lik(self, w, rates, only=None):
        w = np.asarray(w)
        out = 100.0 * np.log(1e-3 + sum(h * np.exp(-((w - c) ** 2).sum(axis=1) / (2 * s**2))
                                        for c, h, s in self.bumps))
        return out if only is None else np.where(only, out, 0.0)


def test_more_restarts_reach_a_narrow_peak_the_lattice_ranks_below_a_broad_one() -> None:
    """The lattice's likeliest point (the centre of a broad, lower bump) leads to a local
    maximum; the next peak of the lattice, beside a narrow global bump between its points,
    leads to the global one. One restart stops at the broad bump, three reach the narrow."""
    n = 2
    low = np.tile([0.1, 0.7, 0.2], (n, 1))  # the start's basin: narrow, off the lattice
    broad = np.tile([0.2, 0.2, 0.6], (n, 1))  # on a lattice point
    narrow = np.tile([0.7, 0.1, 0.2], (n, 1))  # halfway between lattice points
    steps = Bumps((low, 0.3, 0.04), (broad, 0.5, 0.1), (narrow, 1.0, 0.06))
    lattice, rate = simplex_lattice(3, 5), np.zeros(n)
    never = lambda w, ok: np.zeros(len(w), bool)  # noqa: E731
    ll = np.stack([steps.log_lik(np.broadcast_to(p, low.shape), rate) for p in lattice])
    peaks = lattice_peaks(ll, lattice)
    top = lattice[np.argmax(np.where(peaks, ll, -np.inf), axis=0)]
    np.testing.assert_allclose(top, broad)  # the likeliest lattice point is the broad bump's
    assert peaks.sum(axis=0).min() >= 2
    one = maximise_from_starts(steps, low + 0.01, lattice, rate, 0.02, 60, 1e-3, never, 1)[0]
    np.testing.assert_allclose(one, broad, atol=0.01)
    three = maximise_from_starts(steps, low + 0.01, lattice, rate, 0.02, 60, 1e-3, never, 3)
    assert three[2].all()
    np.testing.assert_allclose(three[0], narrow, atol=0.01)


def test_a_player_left_in_a_local_basin_is_started_again_from_the_others_maxima() -> None:
    """Two players of one population share a narrow global peak; one starts beside it and
    fits, the other stops at a local maximum and does not. Started again from the first
    one's maximum, the second reaches the peak; the first is left as it was, and with no
    player fitting there is nothing to start from."""
    low = np.tile([0.1, 0.7, 0.2], (2, 1))
    narrow = np.tile([0.7, 0.1, 0.2], (2, 1))
    steps, rate = Bumps((low, 0.3, 0.04), (narrow, 1.0, 0.02)), np.zeros(2)
    start = np.array([[0.71, 0.09, 0.2], [0.11, 0.69, 0.2]])
    w, cov, converged = maximise(steps, start, rate, 0.02, 60, 1e-3)
    near = lambda at, ok: ok & (np.abs(at - narrow).max(axis=1) < 0.01)  # noqa: E731
    unfit = lambda at, ok: ~near(at, ok)  # noqa: E731
    assert unfit(w, converged).tolist() == [False, True]
    w2, cov2, conv2 = maximise_from_others(steps, w, cov, converged, rate, 0.02, 60, 1e-3,
                                           unfit)
    assert near(w2, conv2).all()
    np.testing.assert_array_equal(w2[0], w[0])
    np.testing.assert_array_equal(cov2[0], cov[0])
    never_fit = lambda at, ok: np.ones(len(at), bool)  # noqa: E731
    same = maximise_from_others(steps, w, cov, converged, rate, 0.02, 60, 1e-3, never_fit)
    np.testing.assert_array_equal(same[0], w)


def test_projection_onto_the_simplex() -> None:
    w = np.array([[0.2, 0.8], [1.3, -0.1], [-0.5, 0.2], [0.4, 0.4]])
    p = project(w)
    np.testing.assert_allclose(p, [[0.2, 0.8], [1.0, 0.0], [0.15, 0.85], [0.5, 0.5]])


def test_bad_input(v2) -> None:
    own = players(v2, episodes=2)
    with pytest.raises(ValueError, match="one w per user"):
        read_actions(v2, own.trajectories, own.user_ids, own.weights[:3])
    with pytest.raises(ValueError, match="random-action rates"):
        read_actions(v2, own.trajectories, own.user_ids, own.weights, (1.0,))
    floats = replace(own.trajectories, actions=own.trajectories.actions.astype(np.float32))
    with pytest.raises(ValueError, match="discrete actions"):
        read_actions(v2, floats, own.user_ids, own.weights)


def gaussian_demos(policy, w: np.ndarray, episodes: int, steps: int, clip: bool, seed: int = 0
                   ) -> irl.Trajectories:
    """Samples of a Gaussian policy on random observations, as drawn or clipped to the box."""
    gen = torch.Generator().manual_seed(seed)
    e = len(w) * episodes
    obs = torch.randn(e * steps, policy.obs_size, generator=gen)
    ew = torch.as_tensor(np.repeat(w, episodes, axis=0), dtype=torch.float32)
    with torch.no_grad():
        loc, scale = policy.distribution(obs, ew.repeat_interleave(steps, 0))
    act = (loc + scale * torch.randn(loc.shape, generator=gen)).numpy()
    if clip:
        act = np.clip(act, policy.action_box.low, policy.action_box.high)
    k = w.shape[1]
    return irl.Trajectories(obs.numpy().reshape(e, steps, -1), act.reshape(e, steps, -1),
                            np.zeros((e, steps, k)), np.full(e, steps), ew.double().numpy(),
                            np.repeat(np.arange(len(w)), episodes),
                            tuple(f"r{i}" for i in range(k)),
                            tuple(f"o{i}" for i in range(policy.obs_size)),
                            metadata={"env_config": {"env": "synthetic"}})


@pytest.fixture(scope="module")
def gaussian():
    from selfplay.gaussian_policy import GaussianActorCritic

    policy = GaussianActorCritic(5, 2, [-1.0, -1.0], [1.0, 1.0], std_from_w=True, seed=0)
    with torch.no_grad():  # a mean and a spread that follow w
        policy.actor[0].weight[:, -2:].mul_(10.0)
        policy.actor[-1].weight.mul_(60.0)
        policy.log_std_w.copy_(torch.tensor([[-1.0, 0.0], [0.0, -1.0]]))
    return policy


@pytest.mark.parametrize("clip", [False, True])
def test_a_gaussian_policys_players_are_read_as_drawn_or_clipped(gaussian, clip) -> None:
    w = np.array([[0.8, 0.2], [0.5, 0.5], [0.3, 0.7], [0.1, 0.9]])
    demos = gaussian_demos(gaussian, w, episodes=4, steps=150, clip=clip)
    a = demos.actions
    assert np.any(np.abs(a) >= 1.0)  # some samples beyond the box
    read = read_actions(gaussian, demos, np.arange(4), off(w, 0.15))
    assert read.fits.all() and read.converged.all()
    assert np.all(np.abs(read.mean - w) < 4.0 * read.sd) and read.sd.max() < 0.05
    with pytest.raises(ValueError, match="rate 0 alone"):
        read_actions(gaussian, demos, np.arange(4), w, (0.0, 0.25))
    with pytest.raises(ValueError, match="categorical policy"):
        read_actions(gaussian, replace(demos, actions=np.zeros(a.shape, np.int64)),
                     np.arange(4), w)


def test_the_censored_test_statistic_has_mean_zero_and_its_variance(gaussian) -> None:
    """At the true w every step's term has mean 0 and the stated variance, clipped or not."""
    from irl.action_likelihood import GaussianSteps

    w = np.array([[0.9, 0.1]])
    for clip in (False, True):
        demos = gaussian_demos(gaussian, w, episodes=40, steps=500, clip=clip, seed=1)
        steps = GaussianSteps(gaussian, demos, np.arange(1), 1 << 20)
        assert steps.censored == clip
        d, var = steps._terms(steps.parts[0], w, 0.0, np.arange(int(steps.steps[0])))
        n = len(d)
        assert abs(d.mean().item()) < 4.0 * d.std().item() / np.sqrt(n)
        assert d.var().item() == pytest.approx(var.mean().item(), rel=0.05)


def test_a_gaussian_policys_posterior_is_tested_and_read(gaussian) -> None:
    """The action test of irl.policy_fit is categorical: a Gaussian policy's players are
    tested at their action estimate instead, and read where they fit."""
    from irl.action_read import readable, with_action_read
    from irl.amortised import Posterior

    w = np.array([[0.8, 0.2], [0.4, 0.6]])
    demos = gaussian_demos(gaussian, w, episodes=4, steps=150, clip=True)
    assert readable(gaussian, demos) and not readable(gaussian, replace(
        demos, actions=np.zeros(demos.actions.shape, np.int64)))  # fmt: skip
    start = off(w, 0.1)
    post = Posterior(mean=start, sd=np.full((2, 2), 0.1), lower=start - 0.2,
                     upper=start + 0.2, wide=np.zeros(2, bool), count=np.full(2, 4),
                     rationality=np.ones((2, 1)), level=0.9, players=np.arange(2))
    read = with_action_read(post, gaussian, demos)
    assert read.from_actions.all() and np.all(read.action_fit_p > 1e-3)
    assert np.all(np.abs(read.mean - w) < np.abs(start - w))
    assert np.all(read.upper - read.lower < 0.4)
    assert "read from their actions" in read.notes[-1]


def test_log_probs_over_w_are_the_policys_log_probs(v2) -> None:
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(50, v2.module.obs_size, generator=gen)
    w = torch.rand(50, 2, generator=gen)
    w = w / w.sum(-1, keepdim=True)
    full = v2.module.log_probs(obs, w)
    at = v2.module.log_probs_over_w(obs, [4, 0])
    for got, want in zip(at(w, None), (full[4], full[0]), strict=True):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    rows = np.array([3, 7, 11])
    torch.testing.assert_close(at(w, rows)[1], full[0][rows], atol=1e-5, rtol=1e-5)
