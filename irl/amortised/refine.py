"""Local refinement of the amortised posterior for K > 3: Gauss-Newton, Laplace, importance.

Beyond K = 3 the posterior's support is a few thousand uniform draws on the simplex, about
``samples ** (-1 / (K - 1))`` apart along each axis (0.19 for K = 6 at 4096 draws): far
coarser than a well-identified posterior (about 0.002 wide in navigation), which then sits
on one or two support points. For every player and rationality level this module

1. starts at the level's best support point and takes Gauss-Newton steps on the quadratic
   form q(w) = (rbar - m(w))' A (rbar - m(w)), with the level's polynomial m (a
   :class:`irl.amortised.surrogate.Surface`) and its central-difference Jacobian J (steps
   are damped, capped in length and kept only where q falls);
2. takes the Laplace covariance (J'AJ)^-1 at the optimum, times the misfit dispersion the
   likelihood is flattened by;
3. draws ``refine_samples`` points from a Student-t around it (5 degrees of freedom, scale
   inflated by 1.5, so its tails cover a posterior that is not Gaussian or is cut by the
   simplex's faces);
4. weights every point, the uniform support's included, by likelihood x uniform prior /
   the density of the mixture of all proposals (the deterministic-mixture, or balance
   heuristic, estimator). The uniform support stays one component of that mixture, so a
   player whose peak Gauss-Newton missed falls back on it rather than on a wrong peak.

Points off the simplex get weight 0. The base draws are seeded and shared by all players,
and every step acts per player (one matrix product per player, batched LAPACK), so shards
give the same numbers.
"""

from __future__ import annotations

from math import lgamma, log, pi

import numpy as np

from irl.amortised.config import AmortisedConfig
from irl.amortised.surrogate import SupportTables, Surface, misfit_dispersion
from irl.seeds import SeedTag

DF = 5.0  # degrees of freedom of the Student-t proposals
INFLATE = 1.5  # proposal scale over the Laplace sd
STEPS = 10  # Gauss-Newton steps
MAX_STEP = 0.1  # longest Gauss-Newton step in w
FD = 1e-5  # central-difference step of the Jacobian
SUB_CHUNK = 32  # players refined at once: memory ~ SUB_CHUNK x points x monomials x 8 B


def _to_w(x: np.ndarray) -> np.ndarray:
    return np.concatenate([x, 1.0 - x.sum(axis=-1, keepdims=True)], axis=-1)


def _quad(rbar: np.ndarray, prec: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(P, N) q at every player's points: m (P, N, D), rbar (P, D), prec (P, D, D)."""
    d = rbar[:, None, :] - m
    return np.einsum("pnd,pde,pne->pn", d, prec, d, optimize=False)


def _gauss_newton(surface: Surface, rbar: np.ndarray, prec: np.ndarray, x: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x*, H*, q*) per player from the start x (P, K - 1): the minimiser of q, its
    Gauss-Newton Hessian J'AJ there (half the Hessian of q) and q there."""
    p, dk = x.shape
    eye = np.eye(dk)
    shifts = np.concatenate([np.zeros((1, dk)), FD * eye, -FD * eye])  # (1 + 2 dk, dk)
    trust = np.full(p, MAX_STEP)
    for step in range(STEPS + 1):
        m = surface.mean(_to_w(x[:, None, :] + shifts[None]))  # (P, 1 + 2 dk, D)
        jac = (m[:, 1:1 + dk] - m[:, 1 + dk:]) / (2.0 * FD)  # (P, dk, D)
        res = rbar - m[:, 0]
        q = np.einsum("pd,pde,pe->p", res, prec, res, optimize=False)
        ja = np.einsum("pkd,pde->pke", jac, prec, optimize=False)
        hess = np.einsum("pke,pje->pkj", ja, jac, optimize=False)
        if step == STEPS:
            return x, hess, q
        grad = np.einsum("pke,pe->pk", ja, res, optimize=False)
        scale = np.einsum("pkk->pk", hess) + 1e-12
        delta = np.linalg.solve(hess + 1e-3 * scale[:, :, None] * eye, grad[:, :, None])[..., 0]
        norm = np.sqrt(np.einsum("pk,pk->p", delta, delta))
        delta *= (np.minimum(1.0, trust / np.maximum(norm, 1e-300)))[:, None]
        cand = np.clip(x + delta, -0.05, 1.05)
        q_new = _quad(rbar, prec, surface.mean(_to_w(cand[:, None, :])))[:, 0]
        better = q_new < q
        x = np.where(better[:, None], cand, x)
        trust = np.where(better, np.minimum(2.0 * trust, MAX_STEP), 0.25 * trust)
    raise AssertionError("unreachable")


def _t_logpdf(x: np.ndarray, centre: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """(P, N) log density of the multivariate t (DF) at x (P, N, d), scale chol chol'."""
    d = x.shape[-1]
    inv = np.linalg.inv(chol)
    z = np.einsum("pij,pnj->pni", inv, x - centre[:, None, :], optimize=False)
    maha = np.einsum("pni,pni->pn", z, z, optimize=False)
    logdet = np.log(np.abs(np.einsum("pii->pi", chol))).sum(axis=1)
    const = lgamma(0.5 * (DF + d)) - lgamma(0.5 * DF) - 0.5 * d * log(DF * pi)
    return const - logdet[:, None] - 0.5 * (DF + d) * np.log1p(maha / DF)


def base_draws(k: int, n: int, levels: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Standard normal (levels, n, K - 1) draws and chi-square (levels, n) divisors of the
    proposals: shared by every player, so a player's points never depend on the batch."""
    seq = np.random.SeedSequence(seed, spawn_key=(SeedTag.SIMPLEX_GRID, 1))
    rng = np.random.default_rng(seq)
    return (rng.standard_normal((levels, n, k - 1)),
            np.sqrt(rng.chisquare(DF, size=(levels, n)) / DF))


def _refine_rows(t: SupportTables, rbar: np.ndarray, prec: np.ndarray, ll_raw: np.ndarray,
                 misfit: str, draws: tuple[np.ndarray, np.ndarray]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = len(rbar)
    levels, m_sup = t.levels, len(t.w) // t.levels
    k = t.w.shape[1]
    z, chi = draws
    n = z.shape[1]
    # Gauss-Newton from each level's best support point, then its Laplace proposal.
    q_sup = -2.0 * ll_raw.reshape(p, levels, m_sup)
    opt = [_gauss_newton(t.surfaces[r], rbar, prec,
                         t.w[r * m_sup + np.argmin(q_sup[:, r], axis=1), :-1])
           for r in range(levels)]  # fmt: skip
    q_min = np.minimum(q_sup.min(axis=(1, 2)), np.min([o[2] for o in opt], axis=0))
    disp = misfit_dispersion(q_min, rbar.shape[1], k, misfit)
    centres, chols = [], []
    for x_opt, hess, _ in opt:
        # Posterior precision of x: H / disp (the log likelihood is -q / (2 disp), and
        # q's Hessian is 2H). Eigenvalues are clipped so a direction the policy cannot
        # tell apart stays at the simplex's scale rather than infinite.
        vals, vecs = np.linalg.eigh(hess / disp[:, None, None])
        var = np.clip(1.0 / np.maximum(vals, 1e-300), 1e-10, 0.25) * INFLATE**2
        chols.append(np.linalg.cholesky(np.einsum("pij,pj,pkj->pik", vecs, var, vecs)))
        centres.append(x_opt)
    # Points: the uniform support, then n draws per level's proposal.
    pts = [np.broadcast_to(t.w[:m_sup, :-1], (p, m_sup, k - 1))]
    for r in range(levels):
        pts.append(centres[r][:, None, :] + np.einsum("pij,nj->pni", chols[r], z[r],
                                                      optimize=False) / chi[r][None, :, None])
    x = np.concatenate(pts, axis=1)  # (P, M + R n, K - 1)
    w = _to_w(x)
    inside = np.all(w >= 0.0, axis=2)
    # Mixture density: M uniform draws (density (K - 1)! on the simplex) and n per proposal.
    comps = [np.full((p, x.shape[1]), lgamma(k) + log(m_sup))]
    comps += [_t_logpdf(x, centres[r], chols[r]) + log(n) for r in range(levels)]
    log_q = np.logaddexp.reduce(np.stack(comps), axis=0)
    logw = []
    for r in range(levels):
        q_r = np.concatenate([q_sup[:, r], _quad(rbar, prec, t.surfaces[r].mean(w[:, m_sup:]))],
                             axis=1)  # fmt: skip
        logw.append(np.where(inside, -0.5 * q_r / disp[:, None] - log_q + t.log_prior[r],
                             -np.inf))  # fmt: skip
    logw = np.stack(logw, axis=1)  # (P, R, N')
    wts = np.exp(logw - logw.max(axis=(1, 2), keepdims=True))
    wts /= wts.sum(axis=(1, 2), keepdims=True)
    return w, wts.sum(axis=1), wts.sum(axis=2)


def refine(t: SupportTables, rbar: np.ndarray, prec: np.ndarray, ll_raw: np.ndarray,
           misfit: str, config: AmortisedConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every player's weighted points: w (P, N', K), their posterior weights (P, N') and the
    posterior probability of each rationality level (P, R), from the players' mean features
    ``rbar`` (P, D), precisions ``prec`` (P, D, D) and the unflattened log likelihood on
    the support ``ll_raw`` (P, R M)."""
    if not t.surfaces:
        raise ValueError("the refinement needs polynomial smoothers of every level (K > 2)")
    draws = base_draws(t.w.shape[1], config.refine_samples, t.levels, config.seed)
    parts = [_refine_rows(t, rbar[i:i + SUB_CHUNK], prec[i:i + SUB_CHUNK],
                          ll_raw[i:i + SUB_CHUNK], misfit, draws)
             for i in range(0, len(rbar), SUB_CHUNK)]  # fmt: skip
    w, wts, levels = (np.concatenate([part[j] for part in parts]) for j in range(3))
    return w, wts, levels
