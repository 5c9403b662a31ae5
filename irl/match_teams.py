"""Fixed teams inferred jointly: one posterior over a team's three w, not three estimates
that each assume the other two.

In a log of fixed teams (a party of three that plays every match together, K = 2) a
player's returns depend on their two teammates' w, and the teammates' returns on the
player's. Iterating every player's estimate against the teammates' current ones
(:func:`irl.match_model.infer_with_teammates`) lets an error of one feed the others', and
the teammates' uncertainty reaches a player's interval only through an approximation. Here
a team's three players are read at once: the likelihood of player a's episodes at own w_a
with teammates whose mean w_0 is t, L_a(w_a, t), comes from the teammate slices (the
response at a few t, mixed between the two slices around t), and the team's posterior is

    p(w_a, w_b, w_c) ~ L_a(w_a, (w_b + w_c) / 2) L_b(w_b, (w_a + w_c) / 2) L_c(w_c, (w_a + w_b) / 2)

under a uniform prior on the lattice, summed over the teammates for each player's marginal.
No iteration, and the teammates' uncertainty, shared by all of a team's matches, is in
every interval exactly (under the slices' model). The opponents are the slices' own (drawn
from the population's estimates).

Cost: an estimator per value of t (:data:`T_POINTS`), then a 101^3 lattice per team (about
10 ms per player here).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.amortised.surrogate import fit_p_value, misfit_dispersion
from irl.match_worlds import TEAMMATES, largest_remainders
from irl.response.model import ResponseModel
from irl.trajectories import Trajectories

__all__ = ["T_POINTS", "closed_teams", "error_groups", "infer_teams", "mixed_model", "rows_of",
           "slice_share", "teammate_ids"]

T_POINTS = 41
"""Teammates' mean w_0 at which every player's likelihood is evaluated (a step of 0.025),
read in between along straight lines."""

_DIVISIONS = 100
"""Lattice divisions of each w (a step of 0.01): the joint lattice has 101^3 points."""


def teammate_ids(demos: Trajectories) -> np.ndarray | None:
    """(E, 2) every episode's two teammates' player ids, when the log names every teammate a
    player of the population (``player:<id>``) in the arena's six units; else None."""
    if not demos.has_lineup or demos.lineup.shape[1] != TEAMMATES.shape[0]:
        return None
    mates = demos.lineup[np.arange(demos.num_episodes)[:, None], TEAMMATES[demos.units]]
    if not np.all(np.char.startswith(mates, "player:")):
        return None
    ids = np.char.replace(mates, "player:", "")
    if not np.all(np.char.isdigit(np.char.lstrip(ids, "-"))):
        return None
    return ids.astype(np.int64)


def rows_of(players: np.ndarray, ids: np.ndarray, what: str) -> np.ndarray:
    """The row of every id in ``players``; ValueError if one is not there."""
    order = np.argsort(players, kind="stable")
    pos = np.clip(np.searchsorted(players[order], ids), 0, len(order) - 1)
    if not np.all(players[order][pos] == ids):
        raise ValueError(f"some {what} are not among the players inferred")
    return order[pos]


def closed_teams(demos: Trajectories) -> np.ndarray | None:
    """(T, 3) the log's fixed teams, player ids sorted within a team: when every player's
    episodes all have the same two teammates, players of the log, who have the player and
    each other as theirs; else None."""
    mate_ids = teammate_ids(demos)
    if mate_ids is None:
        return None
    pairs = np.unique(np.column_stack([np.repeat(demos.users, 2), mate_ids.ravel()]), axis=0)
    users, first, count = np.unique(pairs[:, 0], return_index=True, return_counts=True)
    if np.any(count != 2) or np.any(pairs[:, 0] == pairs[:, 1]):
        return None
    team = np.sort(np.column_stack([users, pairs[first, 1], pairs[first + 1, 1]]), axis=1)
    rows = np.searchsorted(users, team)  # every member's own row
    if np.any(rows >= len(users)) or np.any(users[np.minimum(rows, len(users) - 1)] != team):
        return None  # a teammate with no episodes of their own
    if np.any(team[rows] != team[:, None, :]):
        return None  # a teammate whose own teammates differ
    return np.unique(team, axis=0)


def slice_share(t: float | np.ndarray, at: Sequence[float]) -> np.ndarray:
    """(..., S) the straight-line weights of the teammates' mean w_0 ``t`` between the two
    slices ``at`` around it (the teammates' share of each slice)."""
    grid = np.asarray(at, np.float64)
    t = np.asarray(t, np.float64)
    j = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, len(grid) - 2)
    frac = np.clip((t - grid[j]) / (grid[j + 1] - grid[j]), 0.0, 1.0)
    out = np.zeros((*t.shape, len(grid)))
    np.put_along_axis(out, j[..., None], (1.0 - frac)[..., None], axis=-1)
    np.put_along_axis(out, (j + 1)[..., None], frac[..., None], axis=-1)
    return out


def mixed_model(slices: list[ResponseModel], share: np.ndarray) -> ResponseModel:
    """The response of a player whose teammates fall in each slice with ``share`` (S,): at
    every design point, each slice's first episodes in proportion (largest remainders), so
    the mixture's spread includes the teammates' variation."""
    count = largest_remainders(share, slices[0].episodes)
    returns = np.concatenate([m.returns[:, :c] for m, c in zip(slices, count, strict=True)],
                             axis=1)  # fmt: skip
    return replace(slices[0], returns=returns,
                   info={**slices[0].info, "teammate_share": share.round(6).tolist()})


def error_groups(extra_error: np.ndarray | None, players: int
                 ) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """The players (row indices) that share one extra model error, and that error: one group
    for None or a (D, D) error, one per distinct matrix of a (P, D, D) one."""
    everyone = np.arange(players)
    if extra_error is None or np.ndim(extra_error) == 2:
        return [(everyone, extra_error)]
    extra = np.asarray(extra_error, np.float64)
    if extra.shape[0] != players:
        raise ValueError(f"extra_error: expected ({players}, D, D), one per player, got "
                         f"{extra.shape}")
    _, first, inverse = np.unique(extra.reshape(players, -1), axis=0, return_index=True,
                                  return_inverse=True)
    inverse = inverse.reshape(-1)
    return [(np.flatnonzero(inverse == g), extra[i]) for g, i in enumerate(first)]


def infer_teams(demos: Trajectories, teams: np.ndarray, make_model: Callable[[np.ndarray],
                ResponseModel], at: Sequence[float], config: AmortisedConfig,
                points: int = T_POINTS, extra_error: np.ndarray | None = None) -> Posterior:
    """Every player's marginal posterior under their team's joint posterior (module
    docstring), in ``demos.user_ids()`` order. ``make_model(share)`` is the response of a
    player whose teammates fall in the slices ``at`` with ``share``; ``teams`` is
    :func:`closed_teams`'; ``extra_error`` (D, D) joins every player's model error, (P, D, D)
    each player's (:class:`irl.amortised.AmortisedEstimator`)."""
    if len(demos.subreward_names) != 2:
        raise ValueError(f"joint teams need K = 2 sub-rewards, got {demos.subreward_names}")
    if points < 2:
        raise ValueError(f"points: expected at least 2 values of t, got {points}")
    config = replace(config, divisions=_DIVISIONS)
    players = demos.user_ids().astype(np.int64)
    ts = np.linspace(0.0, 1.0, points)
    groups = error_groups(extra_error, len(players))
    raw, logdet, est, stats, names = [], [], None, None, None
    for t in ts:
        model = make_model(slice_share(t, at))
        r = d = None
        for rows, extra in groups:
            est = AmortisedEstimator(model, config, extra_error=extra)
            key = (est.features.kind, est.features.thresholds, est.features.names)
            if names is not None and key != names:
                raise ValueError("the slices' mixtures fit different features (quantile cut "
                                 "points): joint teams need features='returns'")
            names = key
            _, part = est.demo_stats(demos, players[rows])
            pr, pd = est.log_density_parts(part)
            r = np.empty((len(players), pr.shape[1])) if r is None else r
            d = np.empty_like(r) if d is None else d
            r[rows], d[rows] = pr, pd
        raw.append(r)
        logdet.append(d)
    _, stats = est.demo_stats(demos, players)
    raw_t, logdet_t = np.stack(raw), np.stack(logdet)  # (T, P, M)
    w0 = est.tables.w[:, 0]
    lattice = np.rint(w0 * _DIVISIONS).astype(np.int64)
    if not np.array_equal(np.sort(lattice), np.arange(_DIVISIONS + 1)):
        raise ValueError("joint teams need the K = 2 lattice support")
    order = np.argsort(lattice)
    q_min = -2.0 * raw_t.max(axis=(0, 2))
    disp = misfit_dispersion(q_min, stats.mean.shape[1], 2, config.misfit)
    ll = raw_t / disp[None, :, None] - 0.5 * logdet_t
    ll = ll[:, :, order]  # columns: w_0 = m / divisions
    # t at every half step of the lattice: (w_b + w_c) / 2 = (m_b + m_c) / (2 divisions)
    fine = np.arange(2 * _DIVISIONS + 1) / (2 * _DIVISIONS)
    ll_fine = np.einsum("ft,tpm->fpm", slice_share(fine, ts), ll)  # (2 divisions + 1, P, M)
    row = {int(u): i for i, u in enumerate(players)}
    marg = np.zeros((len(players), _DIVISIONS + 1))
    m = np.arange(_DIVISIONS + 1)
    a, b, c = m[:, None, None], m[None, :, None], m[None, None, :]
    for team in teams:
        ra, rb, rc = (row[int(u)] for u in team)
        joint = ll_fine[b + c, ra, a] + ll_fine[a + c, rb, b] + ll_fine[a + b, rc, c]
        joint = np.exp(joint - joint.max())
        joint /= joint.sum()
        marg[ra], marg[rb], marg[rc] = joint.sum(axis=(1, 2)), joint.sum(axis=(0, 2)), \
            joint.sum(axis=(0, 1))
    post = np.empty_like(marg)
    post[:, order] = marg  # back to the support's own order
    fit_p = fit_p_value(q_min, stats.mean.shape[1], 2)
    return replace(est.summarise(post, stats.count, fit_p), players=players)
