"""The surrogate of a response model on the amortised posterior's support, and its settings.

:mod:`irl.amortised.estimator` compares every player's feature statistics with m(w) and S(w) of the
policy's response model. This module fits the features' smoother (:func:`choose_smoother`),
lays out the support the posterior is evaluated on (a lattice for K <= 3, seeded uniform
draws beyond) and evaluates the response there once (:func:`build_tables`), so inference is
matrix products with fixed tables. :func:`policy_spread` measures how far other policies'
responses lie from this one's. The settings, :class:`irl.amortised.AmortisedConfig`, live in
:mod:`irl.amortised.config`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from irl.amortised.config import AmortisedConfig
from irl.amortised.features import Features
from irl.response.design import poly_features, simplex_lattice
from irl.response.model import ResponseModel
from irl.seeds import SeedTag


def support(k: int, config: AmortisedConfig) -> np.ndarray:
    """The points the posterior is evaluated on: a lattice (K <= 3) or uniform draws."""
    if k <= 3:
        return simplex_lattice(k, config.divisions or (200 if k == 2 else 60))
    seq = np.random.SeedSequence(config.seed, spawn_key=(SeedTag.SIMPLEX_GRID,))
    rng = np.random.default_rng(seq)
    return rng.dirichlet(np.ones(k), size=config.samples)


@dataclass(frozen=True)
class Surface:
    """A polynomial smoother's m(w) as coefficients: m(w) = poly_features(w, degree) @ coef."""

    coef: np.ndarray  # (T, D)
    degree: int

    @staticmethod
    def of(model: ResponseModel) -> Surface:
        if model.smoother != "poly":
            raise ValueError(f"a surface needs the polynomial smoother, not {model.smoother!r}")
        x = poly_features(model.design, model.degree)
        return Surface(np.linalg.pinv(x) @ model.design_means(), model.degree)

    def mean(self, w: np.ndarray) -> np.ndarray:
        """(P, N, D) m at every player's own points w (P, N, K). One matrix product per
        player, all of one shape, so a player's values never depend on the batch."""
        p, n, k = w.shape
        f = poly_features(w.reshape(p * n, k), self.degree).reshape(p, n, -1)  # row-wise
        return np.stack([f[i] @ self.coef for i in range(p)])


@dataclass(frozen=True)
class SupportTables:
    """The response model's features evaluated once on the support."""

    w: np.ndarray  # (M, K) support points
    m: np.ndarray  # (M, D) m(w)
    s: np.ndarray  # (M, D, D) S(w)
    pooled: np.ndarray  # (D, D) S averaged over the design
    model_err: np.ndarray  # (D, D) estimation error of m, averaged over the support
    quad: np.ndarray  # (M, T) rows [m_a m_b (a <= b), m, 1] of the expanded quadratic form
    order: list[np.ndarray]  # per weight: support indices sorted by that weight
    bins: list[tuple[np.ndarray, np.ndarray]]  # per weight: its distinct values, where each
    # starts in ``order`` (support points sharing a value form one bin of the marginal)
    levels: int = 1  # rationality levels: the support is R consecutive copies of the w grid
    surfaces: tuple[Surface, ...] = ()  # per level: the polynomial m(w), for the refinement
    cell: float = 0.0  # width of a marginal's bin: the lattice step, or 1/200 (K > 3)
    names: tuple[str, ...] = ("sampled",)  # rationality level of each copy of the w grid
    log_prior: np.ndarray = field(default_factory=lambda: np.zeros(1))  # (R,) of the levels
    err_at: np.ndarray | None = None  # (M, D, D) model error at each point ("local")


def choose_smoother(fm: ResponseModel, config: AmortisedConfig) -> tuple[ResponseModel, float]:
    """The smoother of the features' response, and the factor (chi2 / dof, at least 1) by
    which its lack of fit inflates the model's estimation error."""
    if config.smoother != "auto":
        fm = replace(fm, smoother=config.smoother)
        chi2, dof = fm.lack_of_fit()
        return fm, max(1.0, chi2 / dof) if dof > 0 else 1.0
    k, best = fm.design.shape[1], None
    for degree in range(3, config.max_degree + 1):
        if poly_features(fm.design[:1], degree).shape[1] >= len(fm.design):
            break  # no degrees of freedom left to judge the fit by
        cand = replace(fm, smoother="poly", degree=degree)
        chi2, dof = cand.lack_of_fit()
        if dof <= 0:
            break
        best = (cand, max(1.0, chi2 / dof))
        if chi2 <= dof + 2.0 * np.sqrt(2.0 * dof):  # within two sd of chance
            return best
    if k == 2:
        return replace(fm, smoother="linear"), 1.0
    if best is None:
        raise ValueError(f"{len(fm.design)} design points are too few for a cubic response")
    return best


def level_name(model: ResponseModel) -> str:
    """The rationality level a response model was simulated at: ``"greedy"``,
    ``"sampled"``, or ``"random0.25"`` for a rate of random actions 0.25."""
    if model.info.get("deterministic"):
        base = "greedy"
    else:
        base = epsilon_name(float(model.info.get("epsilon", 0.0)))
    # A model of a co-player library (irl.coplayers) names who played the other units too.
    kind = model.info.get("coplayers_kind")
    base = f"{base}@{kind}" if kind else base
    # A model of an ensemble of policies (irl.ensemble) names its policy.
    name = model.info.get("policy_name")
    return f"{base}#{name}" if name else base


def group_prior(groups: Sequence[str]) -> np.ndarray:
    """(R,) one equal share per group of levels (a co-player kind, a policy of an ensemble),
    split evenly between the group's levels: a group with a greedy model beside its sampling
    one is not twice as likely as one without."""
    count = {g: list(groups).count(g) for g in groups}
    return np.array([1.0 / len(count) / count[g] for g in groups])


def group_shares(rationality: np.ndarray, groups: Sequence[str]) -> dict[str, np.ndarray]:
    """(P,) per group, in order of first appearance: each player's posterior probability of
    the group's levels together (``rationality`` (P, R), one group name per level)."""
    names = list(groups)
    return {g: rationality[:, [i for i, n in enumerate(names) if n == g]].sum(axis=1)
            for g in dict.fromkeys(names)}  # fmt: skip


def epsilon_name(eps: float) -> str:
    return f"random{eps:g}" if eps > 0 else "sampled"


def level_epsilon(name: str) -> float | None:
    """The rate of random actions of a level: 0 for ``"sampled"``, None for ``"greedy"`` and
    for the levels of a co-player library (``"sampled@bot:random"``) or of an ensemble of
    policies (``"sampled#seed1"``): no rate axis."""
    if "@" in name or "#" in name:
        return None
    if name == "sampled":
        return 0.0
    return float(name[len("random"):]) if name.startswith("random") else None


@dataclass(frozen=True)
class _Level:
    """One rationality level's response on the support."""

    name: str
    m: np.ndarray  # (M, D)
    s: np.ndarray  # (M, D, D)
    pooled: np.ndarray  # (D, D)
    err: np.ndarray  # (D, D)
    surface: Surface | None
    prior: float  # prior probability of the level
    err_at: np.ndarray | None = None  # (M, D, D) the error at every support point


def _mix(a: _Level, b: _Level, t: float, name: str, prior: float) -> _Level:
    """The level a fraction t of the way from a to b: means and covariances straight
    between them, the means' estimation errors as those of a weighted average."""
    surface = None
    if a.surface is not None and b.surface is not None:
        deg = max(a.surface.degree, b.surface.degree)
        rows = max(len(a.surface.coef), len(b.surface.coef))
        pad = [np.pad(x.coef, ((0, rows - len(x.coef)), (0, 0))) for x in (a.surface, b.surface)]
        surface = Surface((1 - t) * pad[0] + t * pad[1], deg)
    err_at = None if a.err_at is None or b.err_at is None else (
        (1 - t) ** 2 * a.err_at + t**2 * b.err_at)  # fmt: skip
    return _Level(name, (1 - t) * a.m + t * b.m, (1 - t) * a.s + t * b.s,
                  (1 - t) * a.pooled + t * b.pooled, (1 - t) ** 2 * a.err + t**2 * b.err,
                  surface, prior, err_at)  # fmt: skip


def epsilon_axis(levels: list[_Level], step: float, prior: str = "uniform") -> list[_Level]:
    """With two or more levels of random-action rates (``"sampled"`` is 0), every rate
    between them on a grid of ``step``, read straight between the two simulated rates
    around it: the rate becomes a continuous parameter of the player.

    The prior gives each kind of player one equal share, however many rates were simulated
    (simulating one more rate must not move the prior): each level off the axis (greedy),
    and on the axis, with ``prior="spike"``, rate 0 (the policy itself, as a point mass)
    and the rates above it (spread evenly); with ``"uniform"`` the whole axis is one kind,
    spread evenly over its grid. Without an axis every model has 1 / R."""
    axis = sorted((e, lv) for lv in levels if (e := level_epsilon(lv.name)) is not None)
    if step <= 0 or len(axis) < 2:
        return levels
    rates = np.array([e for e, _ in axis])
    eps = np.unique(np.round(np.concatenate(
        [np.arange(a, b, step) for a, b in zip(rates[:-1], rates[1:], strict=True)] + [rates]),
        10))  # fmt: skip
    others = [lv for lv in levels if level_epsilon(lv.name) is None]
    spike = prior == "spike" and axis[0][0] == 0.0
    kinds = len(others) + (2 if spike else 1)
    share = np.full(len(eps), 1.0 / kinds / len(eps))
    if spike:
        share[0], share[1:] = 1.0 / kinds, 1.0 / kinds / (len(eps) - 1)
    out = [replace(lv, prior=1.0 / kinds) for lv in others]
    for e, mass in zip(eps, share, strict=True):
        i = min(int(np.searchsorted(rates, e, side="right")) - 1, len(axis) - 2)
        t = (e - rates[i]) / (rates[i + 1] - rates[i])
        out.append(_mix(axis[i][1], axis[i + 1][1], float(t), epsilon_name(float(e)),
                        float(mass)))  # fmt: skip
    return out


def build_tables(models: Sequence[ResponseModel], features: Features, config: AmortisedConfig
                 ) -> tuple[SupportTables, list[ResponseModel]]:
    """The support (every w once per rationality level) and each model's features there."""
    w = support(models[0].design.shape[1], config)
    if config.model_error_at == "local" and w.shape[1] > 3:
        raise ValueError("model_error_at='local' needs a lattice support (K <= 3), got "
                         f"K = {w.shape[1]}")  # fmt: skip
    dim = len(features.names)
    levels, smoothed = [], []
    for model in models:
        fm = replace(model, returns=features(model.returns).astype(np.float64),
                     subreward_names=features.names)
        fm, inflate = choose_smoother(fm, config)
        smoothed.append(fm)
        err_at = (inflate * fm.mean_error_cov(w) if config.model_error
                  else np.zeros((len(w), dim, dim)))  # fmt: skip
        levels.append(_Level(level_name(model), fm.mean(w), fm.cov(w), fm.pooled_cov(),
                             err_at.mean(axis=0),
                             Surface.of(fm) if fm.smoother == "poly" else None,
                             1.0 / len(models),
                             err_at if config.model_error_at == "local" else None))
    levels = epsilon_axis(levels, config.epsilon_step, config.epsilon_prior)
    pool = np.mean([lv.pooled for lv in levels], axis=0)
    # A small ridge, relative to each feature's own variance: indicators can be collinear.
    ridge = np.diag(1e-3 * np.diag(pool) + 1e-12)
    w_all = np.tile(w, (len(levels), 1))
    order = [np.argsort(w_all[:, k], kind="stable") for k in range(w.shape[1])]
    bins = []
    # Lattice values repeat exactly; random (K > 3) support is binned to 1/200.
    lattice = w.shape[1] <= 3
    cell = 1.0 / (config.divisions or (200 if w.shape[1] == 2 else 60)) if lattice else 1 / 200
    for k, o in enumerate(order):
        v = w_all[o, k] if lattice else np.round(w_all[o, k] * 200) / 200
        starts = np.flatnonzero(np.r_[True, np.diff(v) > 1e-12])
        bins.append((v[starts], starts))
    m = np.concatenate([lv.m for lv in levels])
    ia, ib, _ = sym_pairs(dim)
    quad = np.concatenate([m[:, ia] * m[:, ib], m, np.ones((len(m), 1))], axis=1)
    surfaces = tuple(lv.surface for lv in levels) if all(
        lv.surface is not None for lv in levels) else ()  # fmt: skip
    tables = SupportTables(w_all, m, np.concatenate([lv.s for lv in levels]) + ridge,
                           pool + ridge, np.mean([lv.err for lv in levels], axis=0), quad,
                           order, bins, len(levels), surfaces, cell,
                           tuple(lv.name for lv in levels),
                           np.log([lv.prior for lv in levels]),
                           None if levels[0].err_at is None else
                           np.concatenate([lv.err_at for lv in levels]))  # fmt: skip
    return tables, smoothed


def feature_means(model: ResponseModel, features: Features, config: AmortisedConfig,
                  w: np.ndarray) -> np.ndarray:
    """(M, D) the model's smoothed mean ``features`` at the points ``w``."""
    fm = replace(model, returns=features(model.returns).astype(np.float64),
                 subreward_names=features.names)
    return choose_smoother(fm, config)[0].mean(w)


def policy_spread(model: ResponseModel, ensemble: list[ResponseModel], features: Features,
                   config: AmortisedConfig) -> np.ndarray:
    """(D, D) how far other, independently trained policies' feature expectations lie from
    this policy's, ``mean_j mean_w (m_j(w) - m(w))(m_j(w) - m(w))^T``: the part of a real
    player's returns that no w of this one policy explains (0 without an ensemble).

    A player is not the policy: at best another policy trained the same way. The spread of
    such policies around the one inferred with is added to every player's covariance, so the
    intervals cover that misspecification too."""
    dim = len(features.names)
    if not ensemble:
        return np.zeros((dim, dim))
    for other in ensemble:
        model.check(subreward_names=other.subreward_names, env_config=other.env_config,
                    where="response models of the ensemble")  # fmt: skip
        if other.design.shape[1] != model.design.shape[1]:
            raise ValueError("ensemble response models must have the same K")
        if other.policy_sha256 == model.policy_sha256:
            raise ValueError("an ensemble member is the policy itself: give other policies")
    w = support(model.design.shape[1], config)
    base = feature_means(model, features, config, w)
    d = np.stack([feature_means(m, features, config, w) - base for m in ensemble])  # (J, M, D)
    return np.einsum("jma,jmb->ab", d, d) / (d.shape[0] * d.shape[1])



def misfit_dispersion(q_min: np.ndarray, features: int, k: int, misfit: str) -> np.ndarray:
    """(P,) the factor a player's log likelihood is flattened by. Overidentified: D moments
    against K - 1 free weights. A player the policy cannot reproduce at any w (a minimum
    distance ``q_min`` far above its D - K + 1 degrees of freedom) gets a likelihood
    flattened by that ratio, as a quasi-likelihood with an estimated dispersion (floored at
    1, so a player who fits is left as is). ``misfit="none"``: 1 for everyone."""
    if misfit != "scale":
        return np.ones_like(q_min)
    return np.maximum(1.0, q_min / max(1, features - k + 1))


def fit_p_value(q_min: np.ndarray, features: int, k: int) -> np.ndarray:
    """(P,) how likely a minimum distance at least ``q_min`` is for a player the model
    reproduces: chi-squared on D - K + 1 degrees of freedom (Wilson-Hilferty's normal
    approximation, within 0.01 of the exact tail at these degrees of freedom). Small: no
    level and no w of the model explains the player's returns."""
    dof = max(1, features - k + 1)
    c = 2.0 / (9.0 * dof)
    z = (np.cbrt(np.maximum(q_min, 0.0) / dof) - (1.0 - c)) / np.sqrt(c)
    return 0.5 * np.vectorize(math.erfc, otypes=[float])(z / math.sqrt(2.0))


def sym_pairs(dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index pairs a <= b of a symmetric D x D matrix and their multiplicity (1 or 2)."""
    ia, ib = np.triu_indices(dim)
    return ia, ib, np.where(ia == ib, 1.0, 2.0)


