"""Credible intervals of discrete posteriors (irl/intervals.py)."""

from __future__ import annotations

import numpy as np

from irl.amortised.intervals import credible_interval

VALS = np.linspace(0.0, 1.0, 101)  # a lattice of step 0.01


def point_masses(*pairs: tuple[float, float]) -> np.ndarray:
    marg = np.zeros((1, len(VALS)))
    for value, mass in pairs:
        marg[0, int(round(value * 100))] = mass
    return marg


def test_a_posterior_on_two_lattice_points_gets_the_width_of_their_cells() -> None:
    marg = point_masses((0.50, 0.5), (0.51, 0.5))
    lo, hi = credible_interval(marg, VALS, 0.9)
    assert (lo[0], hi[0]) == (0.50, 0.51)  # cut at the points: one step for two cells
    lo, hi = credible_interval(marg, VALS, 0.9, cell=0.01)
    # Spread over [0.495, 0.515], the shortest 90% is 0.018 long.
    np.testing.assert_allclose(hi - lo, 0.018, atol=1e-9)
    assert lo[0] >= 0.495 - 1e-12 and hi[0] <= 0.515 + 1e-12


def test_cells_are_clipped_to_the_unit_interval_and_cover_a_weight_at_zero() -> None:
    lo, hi = credible_interval(point_masses((0.0, 0.95), (0.01, 0.05)), VALS, 0.9, cell=0.01)
    assert lo[0] == 0.0 and 0.0 < hi[0] <= 0.005


def test_hpd_is_shorter_than_equal_tailed_for_a_skewed_posterior() -> None:
    marg = np.exp(-VALS / 0.2)[None, :]
    marg /= marg.sum()
    lo_h, hi_h = credible_interval(marg, VALS, 0.9, "hpd", cell=0.01)
    lo_e, hi_e = credible_interval(marg, VALS, 0.9, "equal-tailed", cell=0.01)
    assert lo_h[0] == 0.0 and lo_e[0] > 0.0
    assert hi_h[0] - lo_h[0] < hi_e[0] - lo_e[0]


def test_each_row_is_its_own_posterior() -> None:
    a, b = point_masses((0.2, 1.0)), point_masses((0.7, 1.0))
    both = credible_interval(np.concatenate([a, b]), VALS, 0.9, cell=0.01)
    alone = [credible_interval(m, VALS, 0.9, cell=0.01) for m in (a, b)]
    np.testing.assert_array_equal(both[0], [alone[0][0][0], alone[1][0][0]])
    np.testing.assert_array_equal(both[1], [alone[0][1][0], alone[1][1][0]])
