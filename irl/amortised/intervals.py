"""Credible intervals of many discrete posteriors at once, each row on its own.

A row's result never depends on the other rows in the batch, so a population split into
shards gives the same intervals bit for bit (:mod:`irl.amortised.estimator` relies on it).
"""

from __future__ import annotations

import numpy as np

_CDF_SCALE = float(2**30)  # cdf quantum: row offsets 2i + cdf stay exact in float64


def quantile_index(cdf: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(P, Q): for each row the first column whose cdf reaches each target. The rows are
    laid end to end (row i offset by 2i, the cdf rounded down to 2^-30 so every sum is
    exact) and searched at once, so a row's answer never depends on the others."""
    p_count, m = cdf.shape
    if p_count >= 2**20:
        raise ValueError("at most 2^20 players per chunk")
    cq = np.floor(cdf * _CDF_SCALE) / _CDF_SCALE
    offs = 2.0 * np.arange(p_count)[:, None]
    flat = (cq + offs).ravel()
    tq = np.ceil(np.asarray(targets) * _CDF_SCALE) / _CDF_SCALE
    idx = np.searchsorted(flat, (offs + tq[None, :]).ravel()).reshape(p_count, -1)
    return np.minimum(idx - m * np.arange(p_count)[:, None], m - 1)


def credible_interval(marg: np.ndarray, vals: np.ndarray, level: float, kind: str = "hpd",
                      cell: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Ends of each row's credible interval over the sorted values ``vals`` ((V,) shared by
    every row, or (P, V): each row's own, as for weighted samples). ``"hpd"``: the
    shortest of the intervals [Q(a), Q(a + level)], a in 0, (1 - level) / 10, ..., 1 - level
    (for a one-peaked posterior, the highest-density interval), so a weight at 0 or 1, which
    an equal-tailed interval always leaves out, is covered; ``"equal-tailed"``: a = half.

    ``cell`` > 0 (shared ``vals`` on a lattice of that step): each value's mass is spread
    evenly over its cell [v - cell / 2, v + cell / 2] (cut to [0, 1]: the cells of 0 and
    1 are half cells), and Q is read inside the cell, so an interval only a few lattice
    steps wide is not cut at the steps. Without it a posterior on two lattice points gets
    an interval one step wide."""
    cdf = np.cumsum(marg, axis=1)
    rest = 1.0 - level
    starts = np.array([0.5 * rest]) if kind == "equal-tailed" else np.linspace(
        0.0, rest, 11)  # fmt: skip
    lo_t, hi_t = np.maximum(starts, 1e-9), np.minimum(starts + level, 1.0 - 1e-9)
    lo_i, hi_i = quantile_index(cdf, lo_t), quantile_index(cdf, hi_t)
    if vals.ndim == 1:
        lo, hi = vals[lo_i], vals[hi_i]
    else:
        lo, hi = np.take_along_axis(vals, lo_i, axis=1), np.take_along_axis(vals, hi_i, axis=1)
    if cell > 0:
        # The unclamped targets: a = 0 starts at its cell's left edge, a + level = 1 ends
        # at the right one.
        lo = _read_in_cell(lo, cell, _in_cell(cdf, marg, lo_i, starts))
        hi = _read_in_cell(hi, cell, _in_cell(cdf, marg, hi_i, starts + level))
    best = np.argmin(hi - lo, axis=1)[:, None]
    return (np.take_along_axis(lo, best, axis=1)[:, 0],
            np.take_along_axis(hi, best, axis=1)[:, 0])


def _read_in_cell(value: np.ndarray, cell: float, frac: np.ndarray) -> np.ndarray:
    left = np.clip(value - 0.5 * cell, 0.0, 1.0)
    return left + (np.clip(value + 0.5 * cell, 0.0, 1.0) - left) * frac


def _in_cell(cdf: np.ndarray, marg: np.ndarray, idx: np.ndarray, targets: np.ndarray
             ) -> np.ndarray:
    """Where in cell ``idx`` (0 at its left edge, 1 at its right) the cdf reaches each target."""
    top = np.take_along_axis(cdf, idx, axis=1)
    mass = np.take_along_axis(marg, idx, axis=1)
    return np.clip((targets[None, :] - (top - mass)) / np.maximum(mass, 1e-300), 0.0, 1.0)
