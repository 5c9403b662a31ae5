"""Maximising every player's log likelihood over the simplex at once, from values alone.

Each player's log likelihood over w is one pass of the policy over their steps, with no
gradient. A quadratic through a small stencil of w (the centre, +- each free axis, each pair
of axes together: exactly determined) gives its gradient and curvature; trust-region Newton
steps on it (:func:`maximise`) find a maximum, and a refit on a stencil of the maximum's own
sd (:func:`refit_local`) reads the curvature there, the interval's. ``steps`` is anything
with ``log_lik(w (P, K), rates (P,), only (P,) bool | None) -> (P,)``
(:mod:`irl.action_likelihood`). Coordinates: the first K - 1 weights are free, the last one
is 1 minus their sum.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import combinations
from typing import Any

import numpy as np

__all__ = ["LOCAL_ROUNDS", "MAX_OTHER_STARTS", "STENCIL_SHRINK", "TRUST_STEPS", "lattice_peaks",
           "maximise", "maximise_from_others", "maximise_from_starts", "project", "quadratic",
           "refit_local", "stencil", "weight_sd"]

LOCAL_ROUNDS = 2
"""Rounds of :func:`refit_local`'s refit of each maximum on a stencil of its own sd."""

TRUST_STEPS = 5.0
""":func:`maximise`'s trust region starts (and grows back to) this many stencil steps."""

STENCIL_SHRINK = 16.0
""":func:`maximise`'s stencil shrinks with its region down to a sixteenth of the step: at
0.02, 0.00125 in w, near the narrowest peak met (sd 0.001-0.002) and far above the float32
noise of a player's summed log-probabilities (22,500 steps on lunar lander)."""


def stencil(free: int) -> np.ndarray:
    """(S, D) the points of an exactly determined quadratic fit in D free coordinates: the
    centre, +- each axis, and each pair of axes together."""
    eye = np.eye(free)
    pairs = [eye[i] + eye[j] for i, j in combinations(range(free), 2)]
    return np.concatenate([np.zeros((1, free)), eye, -eye, np.array(pairs).reshape(-1, free)])


def quadratic(f: np.ndarray, free: int) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (P, D) and Hessian (P, D, D), in stencil units, of the quadratic through
    the values ``f`` (S, P) at :func:`stencil`'s points."""
    f0, plus, minus = f[0], f[1:1 + free], f[1 + free:1 + 2 * free]
    grad = ((plus - minus) / 2.0).T
    hess = np.zeros((f.shape[1], free, free))
    diag = (plus + minus - 2.0 * f0).T
    hess[:, np.arange(free), np.arange(free)] = diag
    for n, (i, j) in enumerate(combinations(range(free), 2)):
        cross = f[1 + 2 * free + n] - f0 - grad[:, i] - grad[:, j] - (diag[:, i] + diag[:, j]) / 2
        hess[:, i, j] = hess[:, j, i] = cross
    return grad, hess


def inside(w: np.ndarray, margin: float | np.ndarray) -> np.ndarray:
    """``w`` moved towards the simplex's centre until every weight is at least ``margin``
    (one for all rows, or one per row)."""
    k = w.shape[1]
    low = w.min(axis=1)
    margin = np.broadcast_to(np.asarray(margin, np.float64), low.shape)
    lam = np.where(low < margin, (margin - low) / np.maximum(1.0 / k - low, 1e-12), 0.0)
    return (1.0 - lam[:, None]) * w + lam[:, None] / k


def project(w: np.ndarray) -> np.ndarray:
    """Every row of ``w`` projected onto the probability simplex (Euclidean)."""
    srt = -np.sort(-w, axis=1)
    cum = np.cumsum(srt, axis=1) - 1.0
    idx = np.arange(1, w.shape[1] + 1)
    rho = ((srt - cum / idx) > 0).sum(axis=1)
    theta = cum[np.arange(len(w)), rho - 1] / rho
    return np.maximum(w - theta[:, None], 0.0)


def maximise(steps: Any, w: np.ndarray, rate: np.ndarray, step: float, iterations: int,
             tol: float, only: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every player's (``only``: these players') likeliest w from ``w``, by trust-region
    Newton steps on the quadratic through the stencil: (w, the covariance of the free
    coordinates from the curvature there, converged).

    The stencil's spacing follows the region (a fifth of its radius, between ``step`` and
    ``step`` / :data:`STENCIL_SHRINK`), as in derivative-free trust-region methods: a step
    that lowers the likelihood is taken back, the region shrunk four times and the quadratic
    fitted again at the kept point on the smaller stencil; an accepted step doubles the
    region again, up to its start. Where the likelihood's peak is far narrower than
    ``step`` (lunar lander: sd 0.001-0.002 in a fuel weight against a stencil of 0.02) the
    wide quadratic misleads every step, and a region that only shrank, around a fixed
    stencil, came to rest short of the peak and was taken for converged (on validation
    seeds 100 and 101, players left on a point of the restart lattice). Converged: the
    last accepted step moved w by less than ``tol``, with the fit curved downwards there; a
    region that shrank below ``tol`` is not."""
    n, k = w.shape
    free = k - 1
    points = stencil(free)
    to_w = to_w_map(free)
    active = np.ones(n, bool) if only is None else only.copy()
    top = TRUST_STEPS * step
    radius = np.full(n, top)  # in w
    best = np.full(n, -np.inf)  # the likelihood at the accepted point's stencil centre
    kept = w.copy()
    grad, hess = np.zeros((n, free)), np.zeros((n, free, free))
    spacing = np.full(n, step)  # the stencil's spacing of the kept point's fit
    settled = np.zeros(n, bool)
    refit = np.zeros(n, bool)
    for it in range(iterations + 1):
        h = np.clip(radius / TRUST_STEPS, step / STENCIL_SHRINK, step)
        centre = inside(w, 2.0 * h)
        f = np.stack([steps.log_lik(centre + h[:, None] * (u @ to_w.T), rate, active)
                      for u in points])
        g, hh = quadratic(f, free)
        better = active & ((f[0] >= best - 1e-9) | refit)  # a refit is at the kept point
        worse = active & ~better
        kept[better], best[better] = w[better], f[0][better]
        grad[better], hess[better], spacing[better] = g[better], hh[better], h[better]
        radius[worse] /= 4.0
        grow = better & ~refit & (it > 0)
        radius[grow] = np.minimum(2.0 * radius[grow], top)
        if it == iterations:
            break
        move = newton_step(grad, hess, radius / spacing) * spacing[:, None]
        new = project(inside(kept, 2.0 * spacing) + move @ to_w.T)
        settled |= better & (np.abs(new - kept).max(axis=1) < tol)
        active &= ~settled & (radius >= tol)
        refit = active & worse
        w = np.where((active & better)[:, None], new, kept)
        if not active.any():
            break
    curved = np.all(np.linalg.eigvalsh(hess) < 0, axis=1)
    cov = np.zeros((n, free, free))
    cov[curved] = np.linalg.inv(-hess[curved]) * (spacing[curved] ** 2)[:, None, None]
    return kept, cov, curved & settled


def lattice_peaks(ll: np.ndarray, lattice: np.ndarray) -> np.ndarray:
    """(L, P) bool: the lattice points (L, K) at least as likely, by ``ll`` (L, P), as every
    neighbour on the lattice (the points nearest them), for each of P players."""
    dist = np.abs(lattice[:, None] - lattice[None]).sum(-1)
    near = np.isclose(dist, dist[dist > 0].min()) if len(lattice) > 1 else dist > 0
    return np.stack([np.all(ll[i] >= np.where(near[i][:, None], ll, -np.inf), axis=0)
                     for i in range(len(lattice))])


def maximise_from_starts(steps: Any, start: np.ndarray, lattice: np.ndarray,
                         rate: np.ndarray, step: float, iterations: int, tol: float,
                         unfit: Callable[[np.ndarray, np.ndarray], np.ndarray],
                         restarts: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`maximise` from ``start``, and again from each of the ``restarts`` likeliest
    peaks of ``lattice`` (L, K) (:func:`lattice_peaks`; the first is its likeliest point)
    for every player whose start is less likely than the lattice's best point (the start
    lies in no likely basin: a maximum found from there may be a local one) or whose first
    maximum is ``unfit(w, converged)``; each keeps the likeliest of their maxima."""
    ll = np.stack([steps.log_lik(np.broadcast_to(p, start.shape), rate) for p in lattice])
    doubt = ll.max(axis=0) > steps.log_lik(start, rate)
    w, cov, converged = maximise(steps, start, rate, step, iterations, tol)
    again = doubt | unfit(w, converged)
    if not again.any():
        return w, cov, converged
    best = steps.log_lik(w, rate, again)
    score = np.where(lattice_peaks(ll, lattice), ll, -np.inf)
    order = np.argsort(-score, axis=0, kind="stable")
    players = np.arange(len(start))
    for j, pick in enumerate(order[:restarts]):
        # The likeliest point first, for all; then only those with that many peaks.
        tried = again if j == 0 else again & np.isfinite(score[pick, players])
        if not tried.any():
            break
        w, cov, converged, best = _keep_likelier(steps, lattice[pick], tried, rate, step,
                                                 iterations, tol, (w, cov, converged, best))
    return w, cov, converged


def _keep_likelier(steps: Any, starts: np.ndarray, tried: np.ndarray, rate: np.ndarray,
                   step: float, iterations: int, tol: float,
                   kept: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`maximise` of the ``tried`` players from ``starts`` (P, K); ``kept`` (w, cov,
    converged, log likelihood) replaced where the new maximum is likelier."""
    w, cov, converged, best = kept
    w2, cov2, conv2 = maximise(steps, starts, rate, step, iterations, tol, tried)
    found = steps.log_lik(w2, rate, tried)
    better = tried & (found > best)
    return (np.where(better[:, None], w2, w), np.where(better[:, None, None], cov2, cov),
            np.where(better, conv2, converged), np.where(better, found, best))


MAX_OTHER_STARTS = 64
""":func:`maximise_from_others` scores at most this many of the other players' maxima (those
that differ at two decimals, evenly spaced in their order), so a population of thousands
costs what one of 64 does."""


def maximise_from_others(steps: Any, w: np.ndarray, cov: np.ndarray, converged: np.ndarray,
                         rate: np.ndarray, step: float, iterations: int, tol: float,
                         unfit: Callable[[np.ndarray, np.ndarray], np.ndarray],
                         restarts: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every player whose maximum ``w`` is ``unfit(w, converged)`` started again from the
    ``restarts`` maxima of the players who fit under which that player's own actions are
    likeliest (at most :data:`MAX_OTHER_STARTS` of them scored); each keeps the likeliest
    of their maxima. The players of one population share their basins, which a coarse
    lattice can miss: a peak of sd 0.002 lies between its points."""
    again = unfit(w, converged)
    fitted = np.flatnonzero(~again)
    if not again.any() or not len(fitted):
        return w, cov, converged
    _, first = np.unique(np.round(w[fitted], 2), axis=0, return_index=True)
    others = w[fitted[np.sort(first)]]
    if len(others) > MAX_OTHER_STARTS:
        others = others[np.linspace(0, len(others) - 1, MAX_OTHER_STARTS).round().astype(int)]
    ll = np.stack([steps.log_lik(np.broadcast_to(o, w.shape), rate, again) for o in others])
    best = steps.log_lik(w, rate, again)
    for pick in np.argsort(-ll, axis=0, kind="stable")[:restarts]:
        w, cov, converged, best = _keep_likelier(steps, others[pick], again, rate, step,
                                                 iterations, tol, (w, cov, converged, best))
    return w, cov, converged


def to_w_map(free: int) -> np.ndarray:
    """(K, K - 1) the map from the free coordinates (the first K - 1 weights) to w."""
    return np.concatenate([np.eye(free), -np.ones((1, free))])


def weight_sd(cov: np.ndarray) -> np.ndarray:
    """(P, K) every weight's sd from the free coordinates' covariance (P, K - 1, K - 1)."""
    to_w = to_w_map(cov.shape[1])
    full = to_w @ cov @ to_w.T
    return np.sqrt(np.maximum(np.diagonal(full, axis1=1, axis2=2), 0.0))


def refit_local(steps: Any, w: np.ndarray, cov: np.ndarray, rate: np.ndarray,
                only: np.ndarray, step: float, rounds: int = LOCAL_ROUNDS
                ) -> tuple[np.ndarray, np.ndarray]:
    """``only``'s maxima and covariances (free coordinates) refitted on a stencil of one sd
    (the unit stencil in the coordinates the covariance's Cholesky factor whitens, at most
    two ``step`` wide), ``rounds`` times, each round's Newton step (at most one sd) kept
    where it raised the likelihood. The stencil of step ``step`` measures
    the likelihood's curvature over a few hundredths of w; where a player's w is pinned far
    closer than that (lunar lander: sd 0.001 along a fuel weight), a likelihood that is
    steeper away from its peak than at it reads as too curved there, and the interval too
    narrow (the truth 2-4 sd away at a likelihood ratio of 1-3). The stencil is centred on
    the maximum itself, and may reach a sd outside the simplex there: the network reads
    any w, and the likelihood is smooth across the simplex's edge."""
    n, k = w.shape
    free = k - 1
    points, to_w = stencil(free), to_w_map(free)
    rows = np.flatnonzero(only & np.all(np.linalg.eigvalsh(cov) > 0.0, axis=1))
    w, cov = w.copy(), cov.copy()
    kept_f = np.full(n, -np.inf)
    move = np.zeros((n, k))
    for it in range(rounds + 1):
        if not len(rows):
            break
        axes = to_w @ np.linalg.cholesky(cov[rows])  # (R, K, free): a whitened unit, in w
        reach = np.abs(np.einsum("rkf,sf->rsk", axes, points)).max(axis=(1, 2))
        axes *= np.minimum(1.0, 2.0 * step / np.maximum(reach, 1e-12))[:, None, None]
        centre = project(w[rows] + move[rows])
        pts = centre[None] + np.einsum("rkf,sf->srk", axes, points)
        f = np.stack([rows_log_lik(steps, p, rate, rows, n) for p in pts])
        g, h = quadratic(f, free)
        up = f[0] >= kept_f[rows] - 1e-9  # the last move raised the likelihood: keep it
        curved = np.all(np.linalg.eigvalsh(h) < 0, axis=1)
        ok = up & curved
        sel = rows[ok]
        w[sel], kept_f[sel] = centre[ok], f[0][ok]
        scaled = axes[ok][:, :free]  # the free coordinates' part of the axes
        cov[sel] = scaled @ np.linalg.inv(-h[ok]) @ scaled.transpose(0, 2, 1)
        move[:] = 0.0
        if it < rounds:
            m = np.linalg.solve(-h[ok], g[ok][..., None])[..., 0]
            m /= np.maximum(1.0, np.linalg.norm(m, axis=1))[:, None]
            move[sel] = np.einsum("rkf,rf->rk", axes[ok], m)
        rows = sel
    return project(w), cov


def rows_log_lik(steps: Any, w_rows: np.ndarray, rate: np.ndarray, rows: np.ndarray,
                  n: int) -> np.ndarray:
    """(R,) the log likelihoods of players ``rows`` (of ``n``) at ``w_rows`` (R, K)."""
    full = np.full((n, w_rows.shape[1]), 1.0 / w_rows.shape[1])
    full[rows] = w_rows
    only = np.zeros(n, bool)
    only[rows] = True
    return steps.log_lik(full, rate, only)[rows]


def newton_step(grad: np.ndarray, hess: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(P, D) a Newton step in stencil units, at most ``radius`` long; uphill along the
    gradient where the fit is not curved downwards."""
    curved = np.all(np.linalg.eigvalsh(hess) < 0, axis=1)
    move = grad.copy()
    if curved.any():
        move[curved] = np.linalg.solve(-hess[curved], grad[curved][..., None])[..., 0]
    length = np.maximum(np.linalg.norm(move, axis=1), 1e-12)
    scale = np.where(curved, np.minimum(1.0, radius / length), radius / length)
    return move * scale[:, None]
