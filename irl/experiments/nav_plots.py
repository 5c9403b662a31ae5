"""Figures and CSV files of the navigation experiment (Figures 2 middle/right, 6 and 7).

Kept apart from :mod:`irl.experiments.navigation` so the pipeline reads top to bottom; every
file is written atomically (:func:`irl.plots.atomic_write_bytes`), PNGs with matplotlib Agg.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from arena.atomic import atomic_write_bytes  # noqa: E402
from irl.plots import _save  # noqa: E402


def write_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Rows of dicts (same keys) as CSV; floats written with repr precision."""
    text = io.StringIO()
    fields = list(rows[0]) if rows else ["empty"]
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (v.item() if isinstance(v, np.generic) else v) for k, v in r.items()})
    return atomic_write_bytes(path, text.getvalue().encode())


def plot_skl_vs_k(path: str | os.PathLike, per_k: Mapping[int, np.ndarray],
                  baseline: Mapping[int, float]) -> Path:
    """Figure 2 (middle): per-user sKL (dots), median and quartiles per K, and the 1/K
    baseline E_{w ~ Dir(1)} sKL(w, 1/K)."""
    ks = sorted(per_k)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for k in ks:
        v = np.asarray(per_k[k])
        ax.scatter(np.full(len(v), k) + np.linspace(-0.15, 0.15, len(v)), v, s=8, alpha=0.4,
                   color="C0")  # fmt: skip
    q = np.array([np.quantile(per_k[k], [0.25, 0.5, 0.75]) for k in ks])
    ax.plot(ks, q[:, 1], "o-", color="C0", label="cRL+IRL median")
    ax.fill_between(ks, q[:, 0], q[:, 2], color="C0", alpha=0.2, label="0.25-0.75 quantiles")
    ax.plot(ks, [baseline[k] for k in ks], "s--", color="C3", label="1/K baseline")
    ax.set_yscale("symlog", linthresh=1e-2)
    ax.set_xlabel("number of sub-rewards K (m = 5)")
    ax.set_ylabel("symmetric KL(true w, recovered w)")
    ax.set_title("Weight recovery against K")
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_skl_vs_interactions(path: str | os.PathLike, curves: Mapping[str, dict[str, Any]],
                             note: str = "") -> Path:
    """Figure 2 (right): 0.25/0.5/0.75 quantiles of sKL over users against env steps per
    user, one band per method (``curves[name] = {"steps", "q25", "q50", "q75"}``)."""
    fig, ax = plt.subplots(figsize=(6.2, 3.8))
    for i, (name, c) in enumerate(curves.items()):
        x = np.maximum(np.asarray(c["steps"], float), 1.0)
        ax.plot(x, c["q50"], color=f"C{i}", label=name)
        ax.fill_between(x, c["q25"], c["q75"], color=f"C{i}", alpha=0.2)
    ax.set_xscale("log")
    ax.set_xlabel("environment interactions per user (env steps)")
    ax.set_ylabel("symmetric KL")
    ax.set_title("Sample complexity, K = 3")
    if note:
        fig.text(0.01, -0.04, note, fontsize=6.5, va="top", wrap=True)  # below the axes
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_regret(path: str | os.PathLike, iterations: np.ndarray,
                raw: Mapping[int, np.ndarray], normalised: Mapping[int, np.ndarray]) -> Path:
    """Figure 7: mean raw regret E_{pi(w_hat)}[r_wgen] and mean normalised regret over
    users against IRL iterations, one line per K."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for i, k in enumerate(sorted(raw)):
        axes[0].plot(iterations, raw[k], color=f"C{i}", label=f"K = {k}")
        axes[1].plot(iterations, normalised[k], color=f"C{i}", label=f"K = {k}")
    axes[0].set_ylabel("raw regret (true-weight return)")
    axes[1].set_ylabel("normalised regret (1 = as good as w_gen)")
    axes[1].axhline(1.0, color="grey", lw=1, ls="--")
    for ax in axes:
        ax.set_xlabel("IRL iteration")
        ax.legend(fontsize=7)
    fig.suptitle("Policies at the recovered weights")
    fig.subplots_adjust(wspace=0.35)
    return _save(fig, path)


def plot_pretraining(path: str | os.PathLike, curves: Mapping[int, tuple[list, list]]) -> Path:
    """Figure 6: episode return of contextual PPO against env steps, one line per K."""
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for i, k in enumerate(sorted(curves)):
        steps, ret = curves[k]
        ax.plot(steps, ret, color=f"C{i}", lw=2.5 if k == 3 else 1.2, label=f"K = {k}")
    ax.set_yscale("symlog")
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode return")
    ax.set_title("Contextual PPO pretraining (one-hot contexts)")
    ax.legend(fontsize=7)
    return _save(fig, path)
