"""What ``irl.infer`` prints: the results table of gradient IRL, every player's interval
and the notes, and the true weights a demonstrations file may carry."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from irl.amortised import Posterior
from irl.gradient import IRLResult
from irl.trajectories import Trajectories

__all__ = ["print_intervals", "print_notes", "print_table", "true_weights"]


def print_table(result: IRLResult, names: dict[int, str], true_w: dict[int, np.ndarray],
                file: Any = None) -> None:
    """One line per user: id, name, recovered (and true) weights, env steps."""
    file = sys.stdout if file is None else file  # looked up now, so redirection works
    sub = result.subreward_names
    head = ["user", "name", *[f"w_{n}" for n in sub]]
    if true_w:
        head += [f"true_{n}" for n in sub]
    head.append("env_steps")
    print("  ".join(f"{h:>12}" for h in head), file=file)
    for j, u in enumerate(result.user_ids):
        cells = [str(int(u)), names.get(int(u), str(u))[:12]]
        cells += [f"{x:.3f}" for x in result.weights[j]]
        if true_w:
            cells += [f"{x:.3f}" for x in true_w.get(int(u), np.full(len(sub), np.nan))]
        cells.append(str(int(result.env_steps[j])))
        print("  ".join(f"{c:>12}" for c in cells), file=file)


def true_weights(demos: Trajectories) -> dict[int, np.ndarray]:
    """Known true w per user (first episode's row), skipping users whose w is NaN."""
    out = {}
    for u in demos.user_ids():
        w = demos.weights[demos.users == u][0]
        if np.all(np.isfinite(w)):
            out[int(u)] = w
    return out


def print_intervals(ids: Sequence[int], point: np.ndarray, post: Posterior,
                    sub: Sequence[str], names: dict[int, str], truth: dict[int, np.ndarray]
                    ) -> None:
    head = ["user", "name", *[f"w_{n}" for n in sub], f"{post.level:.0%} interval"]
    head += [f"true_{n}" for n in sub] if truth else []
    print("  ".join(f"{h:>12}" for h in [*head, "episodes", "flags"]))
    for j, u in enumerate(ids):
        cells = [str(u), names.get(u, str(u))[:12], *[f"{x:.3f}" for x in point[j]],
                 f"[{post.lower[j, 0]:.2f}, {post.upper[j, 0]:.2f}]"]  # fmt: skip
        if truth:
            cells += [f"{x:.3f}" for x in truth.get(u, np.full(len(sub), np.nan))]
        flags = ["wide"] * bool(post.wide[j])
        flags += ["misfit"] * bool(post.misfit is not None and post.misfit[j])
        flags += ["unlike"] * bool(post.unlike_policy is not None and post.unlike_policy[j])
        cells += [str(int(post.count[j])), ",".join(flags)]
        print("  ".join(f"{c:>12}" for c in cells))


def print_notes(notes: Sequence[str]) -> None:
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
