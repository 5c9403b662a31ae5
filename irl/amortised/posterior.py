"""Every player's posterior over w, as arrays and as a table (CSV, pandas)."""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from arena.atomic import atomic_write_text
from irl.amortised.intervals import credible_interval
from irl.amortised.surrogate import level_epsilon

__all__ = ["Posterior"]


@dataclass(frozen=True)
class Posterior:
    """Every player's posterior over w: one row per player in every array.

    ``columns()`` lays it out as a table (one row per player), ``to_csv(path)`` writes that
    table atomically and ``to_dataframe()`` gives it as a pandas DataFrame."""

    mean: np.ndarray
    """(P, K) posterior mean of w."""
    sd: np.ndarray
    """(P, K) posterior standard deviation of each weight."""
    lower: np.ndarray
    """(P, K) lower end of each weight's credible interval."""
    upper: np.ndarray
    """(P, K) upper end."""
    wide: np.ndarray
    """(P,) bool: some interval is wider than ``AmortisedConfig.wide_width``."""
    count: np.ndarray
    """(P,) episodes each player had."""
    rationality: np.ndarray
    """(P, R) posterior probability of each rationality level (columns: ``levels``)."""
    level: float
    """Credible level of the intervals."""
    levels: tuple[str, ...] = ("sampled",)
    """Rationality level of each response model: how the policy chose its actions."""
    subreward_names: tuple[str, ...] = ()
    """Name of each weight (the sub-rewards phi); empty: ``w0``, ``w1``, ... in tables."""
    players: np.ndarray | None = None
    """(P,) each row's player (user) id, as the demonstrations name it; None: 0..P-1."""
    notes: tuple[str, ...] = ()
    """What the inference assumed and could not check, or was told to override (e.g. who
    played the other units of the players' matches)."""
    level_prior: np.ndarray | None = None
    """(R,) the prior over the levels when it was fitted to the population (empirical Bayes,
    :meth:`irl.amortised.AmortisedEstimator.fit_level_prior`); None: one share per kind."""

    fit_p: np.ndarray | None = None
    """(P,) how well the model reproduces each player at all: the p-value of the best fitting
    level and w (:func:`irl.amortised.surrogate.fit_p_value`); below ``misfit_alpha`` the
    player is ``misfit`` (no level of the model fits them). None: not computed."""

    action_fit_p: np.ndarray | None = None
    """(P,) whether each player acts like the policy at all: the p-value of the action test
    (:func:`irl.policy_fit.policy_fit`, on the player's own actions at their posterior mean);
    below ``misfit_alpha`` the player is ``unlike_policy``. None: not tested (returns alone,
    or continuous actions)."""

    from_actions: np.ndarray | None = None
    """(P,) bool: the player's w was read from their own actions (they act like the policy:
    :func:`irl.action_read.with_action_read`), not from their returns. None: not tried."""

    ARRAYS = ("mean", "sd", "lower", "upper", "wide", "count", "rationality")
    OPTIONAL = ("fit_p", "action_fit_p", "from_actions")
    misfit_alpha = 0.001

    def __len__(self) -> int:
        return len(self.count)

    @property
    def misfit(self) -> np.ndarray | None:
        """(P,) bool: no level and no w of the model reproduces the player's returns."""
        return None if self.fit_p is None else self.fit_p < self.misfit_alpha

    @property
    def unlike_policy(self) -> np.ndarray | None:
        """(P,) bool: the player's actions are not the policy's at any level."""
        return None if self.action_fit_p is None else self.action_fit_p < self.misfit_alpha

    def select(self, index: slice | np.ndarray) -> Posterior:
        ids = None if self.players is None else self.players[index]
        optional = {f: None if getattr(self, f) is None else getattr(self, f)[index]
                    for f in self.OPTIONAL}
        return replace(self, players=ids, **optional,
                       **{f: getattr(self, f)[index] for f in self.ARRAYS})

    def with_rows(self, rows: np.ndarray, other: Posterior) -> Posterior:
        """This posterior with the players at ``rows`` (indices) replaced by ``other``'s
        rows, in that order (the same levels and weights; an optional array either has)."""
        rows = np.asarray(rows, np.int64)
        if len(other) != len(rows) or other.levels != self.levels:
            raise ValueError(f"with_rows: {len(rows)} rows of levels {self.levels} expected, "
                             f"got {len(other)} of {other.levels}")
        out = {}
        for f in (*self.ARRAYS, *self.OPTIONAL):
            mine, theirs = getattr(self, f), getattr(other, f)
            if mine is None or theirs is None:
                out[f] = mine
                continue
            mine = mine.copy()
            mine[rows] = theirs
            out[f] = mine
        return replace(self, **out)

    def epsilon(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Each player's rate of random actions on the rate axis (levels ``"sampled"`` and
        ``"random..."``): its posterior mean, the ends of its ``level`` credible interval
        and the probability of the other levels (greedy), or None without such an axis."""
        rates = [level_epsilon(name) for name in self.levels]
        on = np.array([r is not None for r in rates])
        if on.sum() < 2:
            return None
        vals = np.array([r for r in rates if r is not None])
        order = np.argsort(vals, kind="stable")
        vals = vals[order]
        p_axis = self.rationality[:, on][:, order]
        mass = p_axis.sum(axis=1)
        cond = p_axis / np.maximum(mass, 1e-300)[:, None]
        lo, hi = credible_interval(cond, vals, self.level, "hpd", cell=float(np.diff(vals).min()))
        return cond @ vals, np.maximum(lo, vals[0]), np.minimum(hi, vals[-1]), 1.0 - mass

    @staticmethod
    def concat(parts: Sequence[Posterior]) -> Posterior:
        ids = None if any(p.players is None for p in parts) else np.concatenate(
            [p.players for p in parts])  # fmt: skip
        optional = {f: None if any(getattr(p, f) is None for p in parts) else
                    np.concatenate([getattr(p, f) for p in parts]) for f in Posterior.OPTIONAL}
        return replace(parts[0], players=ids, **optional,
                       **{f: np.concatenate([getattr(p, f) for p in parts])
                          for f in Posterior.ARRAYS})  # fmt: skip

    # ---- the table --------------------------------------------------------------------
    def names(self) -> tuple[str, ...]:
        """The weights' names: ``subreward_names``, or ``w0``, ``w1``, ... without them."""
        k = self.mean.shape[1]
        return tuple(self.subreward_names) or tuple(f"w{i}" for i in range(k))

    def rate_columns(self) -> dict[str, np.ndarray]:
        """The rationality columns: ``epsilon`` with its interval (and ``p_greedy``) on a
        rate axis, else ``p_<level>`` per level when there are several levels."""
        rate = self.epsilon()
        if rate is not None:
            cols = {"epsilon": rate[0], "epsilon_lower": rate[1], "epsilon_upper": rate[2]}
            if "greedy" in self.levels:
                cols["p_greedy"] = self.rationality[:, self.levels.index("greedy")]
            return cols
        if len(self.levels) > 1:
            return {f"p_{lv}": self.rationality[:, i] for i, lv in enumerate(self.levels)}
        return {}

    def columns(self) -> dict[str, np.ndarray]:
        """One entry per table column, in order: ``user_id``, then per weight ``w_hat_<name>``
        (posterior mean), ``lower_<name>``, ``upper_<name>``, ``sd_<name>``; ``episodes``,
        ``wide``, ``fit_p`` and ``misfit``, ``action_fit_p`` and ``unlike_policy``,
        ``from_actions`` (when computed) and the rationality columns (:meth:`rate_columns`).
        The names are those of ``python -m irl.infer``'s ``recovered_weights.csv``."""
        ids = np.arange(len(self)) if self.players is None else np.asarray(self.players)
        cols: dict[str, np.ndarray] = {"user_id": ids}
        for k, n in enumerate(self.names()):
            cols |= {f"w_hat_{n}": self.mean[:, k], f"lower_{n}": self.lower[:, k],
                     f"upper_{n}": self.upper[:, k], f"sd_{n}": self.sd[:, k]}
        cols |= {"episodes": self.count, "wide": self.wide}
        if self.fit_p is not None:
            cols |= {"fit_p": self.fit_p, "misfit": self.misfit}
        if self.action_fit_p is not None:
            cols |= {"action_fit_p": self.action_fit_p, "unlike_policy": self.unlike_policy}
        if self.from_actions is not None:
            cols |= {"from_actions": self.from_actions}
        return cols | self.rate_columns()

    def to_dataframe(self) -> Any:
        """The table as a pandas DataFrame indexed by ``user_id`` (``pip install pandas``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Posterior.to_dataframe needs pandas (pip install pandas); "
                              "Posterior.to_csv and Posterior.columns do not") from None
        cols = self.columns()
        return pd.DataFrame(cols).set_index("user_id")

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write the table (:meth:`columns`) to ``path`` atomically; returns the path."""
        cols = self.columns()
        text = io.StringIO()
        writer = csv.writer(text)
        writer.writerow(list(cols))
        for row in zip(*cols.values(), strict=True):
            writer.writerow([_cell(v) for v in row])
        return atomic_write_text(path, text.getvalue())


def _cell(value: Any) -> Any:
    if isinstance(value, np.bool_ | bool):
        return str(bool(value))
    if isinstance(value, np.floating | float):
        return repr(float(value))
    return value.item() if isinstance(value, np.generic) else value
