"""Can a policy's play tell reward weights apart? The identifiability diagnostic.

    python -m irl.diagnose --policy P [--episodes N] [--grid G] [--experts 128] [--out DIR]

A player's weights w can only be recovered from their episodes as far as the policy's
returns move with w. This simulates the contextual policy in the env its checkpoint names (in the
arena on home_0, the other five units played by ``selfplay.bots.HeuristicBot``; an
MO-Gymnasium or navigation env alone) at a design of w (``G`` evenly spaced w_0 for
K = 2, the simplex lattice for K > 2: the response model of :mod:`irl.response`) with ``N``
episodes each, and reports at every design point:

- m(w), the mean sub-reward return vector, with its standard error, and the per-episode
  covariance S(w) (standard deviations and correlations);
- the Fisher information about w of one episode's return vector, I(w) = J^T S^-1 J, with J
  the derivative of m along the simplex (from a polynomial fit of m over the design, degree
  ``--degree``): about w_0 for K = 2 (w_0 = w_dmg for the paper's pair), on the simplex's
  tangent space for K > 2 (an orthonormal basis; its smallest eigenvalue is the direction
  the returns say least about);
- the standard-error floor 1 / sqrt(n I(w)) for ``n`` expert episodes (``--experts``,
  default 128): the smallest error any unbiased estimator of w from n episodes' return
  vectors can have near w, under a Gaussian model of the returns (Cramer-Rao).

It prints a table and the mean floor, and with ``--out`` writes ``diagnose.json`` (every
figure), ``diagnose.csv`` and ``diagnose.png`` (m(w) with error bars, the floor against w).
The default design, 21 points x 256 episodes (``irl.response.QUICK_DESIGN``), takes about
a minute on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from arena.atomic import atomic_write_bytes, atomic_write_text
from arena.cli import add_dataclass_arguments, from_namespace, prog_name
from arena.outputs import ResultFolder, check_output_folder
from irl.compat import check_match, env_factory_from_config, policy_env_config
from irl.response import QUICK_DESIGN, DesignConfig, build_response, poly_features
from irl.response.design import lattice_grid
from selfplay.bots import HeuristicBot
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config


@dataclass(frozen=True)
class Diagnosis:
    """The diagnostic's figures at every design point g (K sub-rewards, T = K - 1)."""

    names: tuple[str, ...]
    design: np.ndarray  # (G, K) the weights simulated
    mean: np.ndarray  # (G, K) m(w), the mean return vector
    mean_se: np.ndarray  # (G, K) its standard error (sd / sqrt(episodes))
    cov: np.ndarray  # (G, K, K) per-episode covariance S(w)
    jacobian: np.ndarray  # (G, K, T) dm along the tangent basis (K = 2: d m / d w_0)
    fisher: np.ndarray  # (G, T, T) information of one episode about w
    min_eig: np.ndarray  # (G,) smallest eigenvalue of ``fisher`` (K = 2: I itself)
    floor: np.ndarray  # (G,) 1 / sqrt(experts * min_eig)
    experts: int
    episodes: int
    lengths: np.ndarray | None = None  # (G,) mean episode length, when known

    @property
    def degenerate(self) -> np.ndarray:
        """(G,) bool: some return never varies at this w (a singular S(w)). There the
        Gaussian floor says nothing: a near-deterministic policy's m(w) is a staircase, w is
        identified only up to its steps, and the fitted slope of a smoothed staircase over a
        zero variance gives a floor of 0."""
        sd = np.sqrt(np.maximum(np.diagonal(self.cov, axis1=1, axis2=2), 0.0))
        scale = np.maximum(np.abs(self.mean).max(axis=0), 1e-12)
        return np.any(sd < 1e-6 * scale, axis=1)

    def summary(self) -> dict[str, Any]:
        f = self.floor
        return {"mean_floor": float(np.mean(f)), "median_floor": float(np.median(f)),
                "max_floor": float(np.max(f)), "min_floor": float(np.min(f)),
                "degenerate_points": int(self.degenerate.sum()),
                "experts": self.experts, "episodes_per_point": self.episodes,
                "design_points": len(self.design), "subrewards": list(self.names)}

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"summary": self.summary()}
        for key in ("design", "mean", "mean_se", "cov", "jacobian", "fisher", "min_eig",
                    "floor"):
            out[key] = np.asarray(getattr(self, key)).tolist()
        return out


def tangent_basis(k: int) -> np.ndarray:
    """(K, K-1) orthonormal basis of the simplex's tangent space {v : sum(v) = 0}; for K = 2
    the single column is (1, -1) / sqrt(2)."""
    a = np.vstack([np.eye(k - 1), -np.ones((1, k - 1))])  # w = e_K + a x, x = w_0..w_{K-2}
    q, _ = np.linalg.qr(a)
    return q * np.sign(q[0, 0])


def fit_jacobian(design: np.ndarray, mean: np.ndarray, degree: int) -> np.ndarray:
    """(G, K, K-1): the derivative of m with respect to the free coordinates x = w_0..w_{K-2}
    at every design point, from a least-squares polynomial of total ``degree`` in x."""
    g, k = design.shape
    feats = poly_features(design, degree)
    coef, *_ = np.linalg.lstsq(feats, mean, rcond=None)  # (F, K)
    jac = np.zeros((g, k, k - 1))
    h = 1e-5  # central differences of the fitted polynomial (exact up to rounding)
    for j in range(k - 1):
        step = np.zeros_like(design)
        step[:, j], step[:, -1] = h, -h
        up, down = poly_features(design + step, degree), poly_features(design - step, degree)
        jac[:, :, j] = (up - down) @ coef / (2 * h)
    return jac


def diagnose_returns(design: np.ndarray, returns: np.ndarray, names: Sequence[str],
                     experts: int = 128, degree: int = 3) -> Diagnosis:
    """The diagnostic from simulated returns (G, N, K) at ``design`` (G, K)."""
    g, n, k = returns.shape
    if k < 2:
        raise ValueError("the diagnostic needs K >= 2 sub-rewards (w has no freedom at K = 1)")
    mean = returns.mean(axis=1)
    centred = returns - mean[:, None, :]
    cov = np.einsum("gni,gnj->gij", centred, centred) / max(n - 1, 1)
    se = np.sqrt(np.diagonal(cov, axis1=1, axis2=2) / n)
    jac_x = fit_jacobian(design, mean, min(degree, g - 1))
    # K = 2: about w_0 itself, the figure a user reads. K > 2: w = e_K + A x, and on the
    # orthonormal tangent basis Q the free coordinates are x = Q[:-1] y.
    jac = jac_x if k == 2 else jac_x @ tangent_basis(k)[:-1]
    # A tiny ridge keeps the inverse defined where a sub-reward never varies (sd 0).
    ridge = 1e-9 * np.maximum(np.trace(cov, axis1=1, axis2=2), 1e-12)[:, None, None]
    s_inv = np.linalg.inv(cov + ridge * np.eye(k))
    fisher = np.einsum("gkt,gkl,glu->gtu", jac, s_inv, jac)
    min_eig = np.linalg.eigvalsh(fisher)[:, 0]
    floor = 1.0 / np.sqrt(experts * np.maximum(min_eig, 1e-12))
    return Diagnosis(tuple(names), design, mean, se, cov, jac, fisher, min_eig, floor,
                     experts, n)


def diagnose_policy(policy: ContextualPolicy, design: DesignConfig = QUICK_DESIGN,
                    experts: int = 128, progress: bool = True) -> Diagnosis:
    """Simulate ``policy`` at ``design`` in the env its checkpoint names (the arena: against
    heuristic bots; an MO-Gymnasium or navigation env: alone) and diagnose it for players of
    ``experts`` episodes."""
    env_config = policy_env_config(policy)
    arena = env_config is None or env_config.get("env", "VectorArena") == "VectorArena"
    if arena:
        env_config = {"env": "VectorArena", **policy_arena_config(policy).to_dict()}
    factory = env_factory_from_config(env_config)
    check_match(policy, factory)
    model = build_response(policy, factory, design, bot=HeuristicBot() if arena else None,
                           progress=progress)  # fmt: skip
    names = tuple(model.subreward_names)
    return diagnose_returns(model.design, model.returns[..., :len(names)], names, experts,
                            design.degree)


def format_table(d: Diagnosis) -> str:
    k = len(d.names)
    short = [n[:12] for n in d.names]
    head = "  ".join(["w" if k > 2 else f"w_{short[0]}"] + [f"{s:>20}" for s in short]
                     + [f"{'sd ' + s:>16}" for s in short] + ["  Fisher", f"floor@{d.experts}"])
    lines = [head]
    for i, w in enumerate(d.design):
        wtxt = " ".join(f"{v:.2f}" for v in w) if k > 2 else f"{w[0]:>6.3f}"
        cells = [f"{d.mean[i, j]:>11.2f} +- {d.mean_se[i, j]:<5.2f}" for j in range(k)]
        sds = [f"{np.sqrt(d.cov[i, j, j]):>16.2f}" for j in range(k)]
        lines.append("  ".join([wtxt, *cells, *sds, f"{d.min_eig[i]:>8.2f}",
                                f"{d.floor[i]:>9.3f}"]))
    return "\n".join(lines)


def write_outputs(d: Diagnosis, out: Path, meta: dict[str, Any]) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    payload = {**d.to_dict(), "meta": meta}
    atomic_write_text(out / "diagnose.json", json.dumps(payload, indent=1))
    text = io.StringIO()
    w = csv.writer(text)
    w.writerow([f"w_{n}" for n in d.names] + [f"m_{n}" for n in d.names]
               + [f"se_{n}" for n in d.names] + [f"sd_{n}" for n in d.names]
               + ["fisher_min_eig", "se_floor"])
    for i in range(len(d.design)):
        sd = np.sqrt(np.diagonal(d.cov[i]))
        w.writerow([*d.design[i], *d.mean[i], *d.mean_se[i], *sd, d.min_eig[i], d.floor[i]])
    atomic_write_text(out / "diagnose.csv", text.getvalue())
    paths = [out / "diagnose.json", out / "diagnose.csv"]
    paths.append(plot(d, out / "diagnose.png", title=meta.get("policy", "")))
    return paths


def plot(d: Diagnosis, path: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(d.names)
    fig, axes = plt.subplots(1, k + 1, figsize=(4.2 * (k + 1), 3.6))
    x = d.design[:, 0]
    for j, ax in enumerate(axes[:k]):
        sd = np.sqrt(d.cov[:, j, j])
        if k == 2:
            ax.fill_between(x, d.mean[:, j] - sd, d.mean[:, j] + sd, alpha=0.2,
                            label="+-1 sd of one episode")
        ax.errorbar(x, d.mean[:, j], yerr=1.96 * d.mean_se[:, j], fmt="o-", ms=3,
                    label="m(w), 95% interval")
        ax.set_xlabel(f"w_{d.names[0]}")
        ax.set_title(f"return of {d.names[j]}")
        ax.legend(fontsize=7)
    ax = axes[k]
    ax.plot(x, d.floor, "o-", ms=3)
    ax.axhline(np.mean(d.floor), ls="--", c="gray", label=f"mean {np.mean(d.floor):.3f}")
    ax.set_xlabel(f"w_{d.names[0]}")
    ax.set_title(f"standard-error floor, {d.experts} episodes")
    ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


PROG = ("irl.diagnose", "crlirl-diagnose")
DESIGN_FIELDS = ("episodes", "grid", "degree", "seed", "deterministic")
"""The design options of the command line (the other DesignConfig fields keep their values:
the policy plays unit 0, every episode is its own)."""


@dataclass(frozen=True)
class DiagnoseOptions:
    """What ``python -m irl.diagnose`` diagnoses and where it writes, beside the design."""

    policy: str
    """Contextual policy checkpoint (.pt)."""
    experts: int = 128
    """Expert episodes per player the standard-error floor is for (the paper's 128)."""
    out: str | None = None
    """Folder for diagnose.json, diagnose.csv and diagnose.png (default: print only)."""
    overwrite: bool = False
    """Replace the results already in --out, whole (without it such a folder is refused)."""
    no_progress: bool = False
    """Hide the progress bar."""

    def __post_init__(self) -> None:
        if isinstance(self.experts, bool) or self.experts < 2:
            raise ValueError(f"--experts must be at least 2, got {self.experts!r}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog_name(*PROG), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_arguments(p, DiagnoseOptions)
    design = p.add_argument_group("the design (DesignConfig; default irl.response.QUICK_DESIGN)")
    add_dataclass_arguments(design, DesignConfig, defaults=QUICK_DESIGN,
                            skip=[f.name for f in fields(DesignConfig)
                                  if f.name not in DESIGN_FIELDS])  # fmt: skip
    p.set_defaults(grid=None)  # no --grid: 21, or for K >= 5 the finest lattice that fits
    return p


OUTPUTS = ("diagnose.json", "diagnose.csv", "diagnose.png")
"""What --out receives (the names that mark an older run's folder)."""


def validate(opts: DiagnoseOptions, design: DesignConfig, policy: ContextualPolicy) -> None:
    """Every check that needs the policy, before the simulation: the design against K and
    --out's place (see :mod:`arena.outputs`)."""
    from irl.infer_options import check_design

    k = len(policy.subreward_names or policy_arena_config(policy).subrewards)
    check_design(design, k, "--grid/--degree")
    if opts.out:
        check_output_folder(opts.out, overwrite=opts.overwrite, known=OUTPUTS)


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    p = build_parser()
    args = p.parse_args(argv)
    try:
        opts = from_namespace(DiagnoseOptions, args)
        given = {k: getattr(args, k) for k in DESIGN_FIELDS if getattr(args, k) is not None}
        replace(QUICK_DESIGN, **given)  # a bad design is refused before the policy loads
    except ValueError as exc:
        p.error(str(exc))
    torch.set_num_threads(1)  # small batches: one thread is faster on a shared CPU
    try:
        policy = ContextualPolicy.load(opts.policy)
        k = len(policy.subreward_names or policy_arena_config(policy).subrewards)
        design = replace(QUICK_DESIGN, **{"grid": min(QUICK_DESIGN.grid, lattice_grid(k))}
                         | given)
        validate(opts, design, policy)
        # --out is locked and staged before the simulation: a second run to it fails now.
        with (ResultFolder(opts.out, overwrite=opts.overwrite, known=OUTPUTS,
                           tool="irl.diagnose") if opts.out else contextlib.nullcontext()
              ) as results:
            d = diagnose_policy(policy, design, opts.experts, progress=not opts.no_progress)
            report(d, opts.experts)
            if results is not None:
                meta = {"policy": str(opts.policy), "seed": design.seed,
                        "degree": design.degree, "deterministic": design.deterministic,
                        "env": (policy_env_config(policy) or {}).get("env", "VectorArena")}
                paths = write_outputs(d, results.path, meta)
                results.commit()
                for path in paths:
                    print(f"wrote {Path(opts.out) / path.name}")
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def report(d: Diagnosis, experts: int) -> None:
    """The table, a warning for degenerate points and the mean floor, printed."""
    print(format_table(d))
    s = d.summary()
    if s["degenerate_points"]:
        print(f"warning: at {s['degenerate_points']} of {s['design_points']} design points "
              "some return never varies; the floor is meaningless there (the policy is near "
              "deterministic: w is identified only up to the steps of its returns)")
    print(f"standard-error floor for {experts} episodes: mean {s['mean_floor']:.3f}, "
          f"median {s['median_floor']:.3f}, range {s['min_floor']:.3f}-{s['max_floor']:.3f}")


if __name__ == "__main__":
    raise SystemExit(main())
