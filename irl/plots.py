"""Figures and results files of the IRL experiments, all written atomically.

* :func:`plot_convergence`: Figure 2 (left), w over IRL iterations for one user, recovered
  lines against the true weights as horizontal lines, optional sliding-window smoothing
  (the paper smooths over 50 iterations);
* :func:`plot_population_histograms`: Figure 3 (middle), true and recovered w_dmg per
  sub-population;
* :func:`plot_cross`: Figure 3 (right), true vs recovered with rho and MAE in the title;
* :func:`write_results`: every user's recovered w (and the true w when known) as CSV + JSON;
* :func:`plot_intervals`: every player's credible interval of one weight against the truth;
* :func:`plot_calibration`: observed coverage of the credible intervals against their level;
* :func:`weight_histograms_png`, :func:`population_intervals_png`: every weight's histogram
  and every player's estimate (and interval, truth) as PNG bytes, for :mod:`irl.report`.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from arena.atomic import atomic_write_bytes  # noqa: E402
from irl.metrics import mae, pearson  # noqa: E402


def _save(fig: plt.Figure, path: str | os.PathLike) -> Path:
    return atomic_write_bytes(path, _png(fig, 110))


def _png(fig: plt.Figure, dpi: int = 100) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _tex(text: str) -> str:
    """A label matplotlib shows as it is (a "$" would start mathtext)."""
    return text.replace("$", r"\$")


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average along axis 0 (the first entries average what exists)."""
    x = np.asarray(x, np.float64)
    if window <= 1:
        return x
    c = np.cumsum(np.concatenate([np.zeros((1, *x.shape[1:])), x]), axis=0)
    n = np.arange(1, len(x) + 1)
    lo = np.maximum(0, n - window)
    return (c[n] - c[lo]) / (n - lo).reshape(-1, *([1] * (x.ndim - 1)))


def plot_convergence(path: str | os.PathLike, w_history: np.ndarray,
                     names: Sequence[str], true_w: np.ndarray | None = None,
                     window: int = 1, title: str | None = None) -> Path:
    """w_history (I + 1, K) of one user; dashed horizontal lines at ``true_w`` if known."""
    h = smooth(w_history, window)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, name in enumerate(names):
        col = colors[k % len(colors)]
        ax.plot(np.arange(len(h)), h[:, k], color=col, label=f"{name} (recovered)")
        if true_w is not None and np.all(np.isfinite(true_w)):
            ax.axhline(float(true_w[k]), color=col, ls="--", lw=1, label=f"{name} (true)")
    ax.set_xlabel("IRL iteration")
    ax.set_ylabel("weight" + (f" ({window}-iteration moving average)" if window > 1 else ""))
    ax.set_ylim(0, 1)
    ax.set_title(title or "Convergence of the recovered weights")
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def plot_population_histograms(path: str | os.PathLike, true_w: np.ndarray,
                               recovered_w: np.ndarray, labels: Sequence[str],
                               name: str = "w_dmg", bins: int = 20) -> Path:
    """Histograms of true and recovered weights (1-D per user) for each sub-population."""
    t, r = np.asarray(true_w, float).ravel(), np.asarray(recovered_w, float).ravel()
    lab = np.asarray(labels)
    edges = np.linspace(0, 1, bins + 1)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, group in enumerate(dict.fromkeys(lab.tolist())):
        sel, col = lab == group, colors[i % len(colors)]
        ax.hist(t[sel], bins=edges, color=col, alpha=0.35, label=f"{group} true")
        ax.hist(r[sel], bins=edges, color=col, histtype="step", lw=2,
                label=f"{group} recovered")  # fmt: skip
    ax.set_xlabel(name)
    ax.set_ylabel("users")
    ax.set_title(f"True and recovered {name} per sub-population")
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_cross(path: str | os.PathLike, true_w: np.ndarray, recovered_w: np.ndarray,
               labels: Sequence[str] | None = None, name: str = "w_dmg") -> Path:
    """Scatter of recovered against true weights with the diagonal; rho and MAE in the title."""
    t, r = np.asarray(true_w, float).ravel(), np.asarray(recovered_w, float).ravel()
    lab = np.asarray(labels if labels is not None else ["users"] * len(t))
    fig, ax = plt.subplots(figsize=(4.2, 4.2))
    for group in dict.fromkeys(lab.tolist()):
        sel = lab == group
        ax.scatter(t[sel], r[sel], s=18, label=group)
    ax.plot([0, 1], [0, 1], color="grey", lw=1, ls="--")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel(f"true {name}")
    ax.set_ylabel(f"recovered {name}")
    rho = pearson(t, r) if len(t) > 1 else float("nan")
    ax.set_title(f"rho = {rho:.2f}, MAE = {mae(t, r):.3f}")
    ax.legend(fontsize=7)
    return _save(fig, path)


def write_results(out_dir: str | os.PathLike, user_ids: Sequence[int],
                  recovered_w: np.ndarray, names: Sequence[str],
                  true_w: np.ndarray | None = None, extra: dict[str, Sequence[Any]] | None = None,
                  summary: dict[str, Any] | None = None, stem: str = "recovered_weights"
                  ) -> tuple[Path, Path]:
    """``stem.csv`` (one row per user: id, extra columns, w_hat_<name>..., w_true_<name>...)
    and ``stem.json`` (the same rows plus ``summary``). True weights that are NaN (unknown)
    are written as empty CSV cells and JSON null."""
    out = Path(out_dir)
    rec = np.asarray(recovered_w, np.float64)
    extra = dict(extra or {})
    rows: list[dict[str, Any]] = []
    for j, u in enumerate(user_ids):
        row: dict[str, Any] = {"user_id": int(u)}
        for key, values in extra.items():
            v = values[j]
            row[key] = v.item() if isinstance(v, np.generic) else v
        row.update({f"w_hat_{n}": float(rec[j, k]) for k, n in enumerate(names)})
        if true_w is not None:
            tw = np.asarray(true_w, np.float64)[j]
            row.update({f"w_true_{n}": (None if not np.isfinite(tw[k]) else float(tw[k]))
                        for k, n in enumerate(names)})  # fmt: skip
        rows.append(row)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[0]) if rows else ["user_id"])
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if v is None else v for k, v in row.items()})
    csv_path = atomic_write_bytes(out / f"{stem}.csv", text.getvalue().encode())
    payload = {"subreward_names": list(names), "users": rows, "summary": summary or {}}
    json_path = atomic_write_bytes(out / f"{stem}.json", to_json(payload).encode())
    return csv_path, json_path


def to_json(payload: Any) -> str:
    """Strict JSON (NaN and inf become null, numpy values plain numbers)."""
    return json.dumps(_finite(payload), indent=1, default=_default, allow_nan=False)


def _finite(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (np.ndarray, np.generic)):
        return _finite(x.tolist())
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def _default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def plot_intervals(path: str | os.PathLike, mean: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray, true_w: np.ndarray | None = None, name: str = "w_dmg",
                   level: float = 0.9) -> Path:
    """Every player's posterior mean and credible interval of one weight (1-D arrays), sorted
    by the mean, with the true weight where known; coverage and mean width in the title."""
    m, lo, hi = (np.asarray(a, float).ravel() for a in (mean, lower, upper))
    order = np.argsort(m, kind="stable")
    x = np.arange(len(m))
    fig, ax = plt.subplots(figsize=(max(4.5, min(14.0, 0.12 * len(m) + 3)), 3.8))
    ax.vlines(x, lo[order], hi[order], color="tab:blue", lw=1.5, alpha=0.7,
              label=f"{level:.0%} interval")  # fmt: skip
    ax.scatter(x, m[order], s=10, color="tab:blue", label="posterior mean", zorder=3)
    title = f"mean width {np.mean(hi - lo):.2f}"
    if true_w is not None and np.any(np.isfinite(true_w)):
        t = np.asarray(true_w, float).ravel()[order]
        known = np.isfinite(t)
        inside = known & (t >= lo[order]) & (t <= hi[order])
        ax.scatter(x[inside], t[inside], s=14, marker="x", color="tab:green", zorder=4,
                   label="true (inside)")  # fmt: skip
        ax.scatter(x[known & ~inside], t[known & ~inside], s=18, marker="x", color="tab:red",
                   zorder=4, label="true (outside)")  # fmt: skip
        title = f"coverage {inside.sum() / max(1, known.sum()):.2f}, " + title
    ax.set_ylim(0, 1)
    ax.set_xlabel("player (sorted by posterior mean)")
    ax.set_ylabel(name)
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def plot_calibration(path: str | os.PathLike, levels: Sequence[float],
                     coverage: Sequence[float], label: str = "players") -> Path:
    """Observed coverage of the credible intervals against their nominal level."""
    fig, ax = plt.subplots(figsize=(4.2, 4.2))
    ax.plot([0, 1], [0, 1], color="grey", lw=1, ls="--")
    ax.plot(levels, coverage, marker="o", label=label)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("nominal level")
    ax.set_ylabel("observed coverage")
    ax.legend(fontsize=7)
    return _save(fig, path)


def weight_histograms_png(weights: np.ndarray, names: Sequence[str],
                          true_w: np.ndarray | None = None) -> bytes:
    """A histogram of each weight (columns of ``weights`` (P, K)) over the players, with the
    true weights' (NaN: unknown) as a step outline; one panel per weight."""
    w, k = np.asarray(weights, float), len(names)
    ncols = min(k, 4)
    fig, axes = plt.subplots(-(-k // ncols), ncols, figsize=(3.4 * ncols, 2.7 * -(-k // ncols)),
                             squeeze=False)  # fmt: skip
    for i, ax in enumerate(axes.flat):
        if i >= k:
            ax.set_visible(False)
            continue
        t = np.empty(0) if true_w is None else np.asarray(true_w, float)[:, i]
        t = t[np.isfinite(t)]
        span = np.concatenate([w[:, i], t])
        edges = np.linspace(min(0.0, span.min()), max(1.0, span.max()), 21)
        ax.hist(w[:, i], bins=edges, color="tab:blue", alpha=0.6, label="recovered")
        if len(t):
            ax.hist(t, bins=edges, histtype="step", color="black", lw=1.5, label="true")
        ax.set_xlabel(_tex(f"w_{names[i]}"))
        ax.set_ylabel("players")
        ax.legend(fontsize=7)
    return _png(fig)


def population_intervals_png(weights: np.ndarray, names: Sequence[str],
                             lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                             true_w: np.ndarray | None = None, level: float = 0.9) -> bytes:
    """Every player's estimate of each weight (arrays (P, K)), sorted by it, one panel per
    weight: the ``level`` interval where given, the truth where known (red: outside)."""
    w = np.asarray(weights, float)
    p, k = w.shape
    fig, axes = plt.subplots(k, 1, figsize=(max(5.0, min(14.0, 0.12 * p + 3)), 2.6 * k),
                             squeeze=False)  # fmt: skip
    x = np.arange(p)
    for i, ax in enumerate(axes[:, 0]):
        o = np.argsort(w[:, i], kind="stable")
        t = np.full(p, np.nan) if true_w is None else np.asarray(true_w, float)[o, i]
        out = np.zeros(p, bool)
        if lower is not None and upper is not None:
            lo, hi = np.asarray(lower, float)[o, i], np.asarray(upper, float)[o, i]
            ax.vlines(x, lo, hi, color="tab:blue", lw=1.5, alpha=0.6,
                      label=f"{level:.0%} interval")  # fmt: skip
            out = (t < lo) | (t > hi)
        ax.scatter(x, w[o, i], s=10, color="tab:blue", zorder=3, label="estimate")
        inside = "true" if lower is None else "true (inside)"
        for sel, color, label in ((np.isfinite(t) & ~out, "tab:green", inside),
                                  (out, "tab:red", "true (outside)")):
            if sel.any():
                ax.scatter(x[sel], t[sel], s=16, marker="x", color=color, zorder=4,
                           label=label)
        ax.set_ylabel(_tex(f"w_{names[i]}"))
        ax.set_xlabel(_tex(f"player (sorted by w_{names[i]})"))
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _png(fig)
