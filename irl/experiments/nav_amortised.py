"""Amortised IRL beside gradient IRL in the m-D navigation experiment (K = 2..8).

The policy of each K gets one response model (a simplex lattice of w, ``episodes`` per
point); every user of the experiment's population is then inferred from the same expert
returns that gradient IRL matches, with no per-user simulation. Scored like gradient IRL:
the sKL of the posterior mean against the true w, and the marginal 90% intervals' coverage.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.metrics import skl
from irl.response import DesignConfig, build_response
from irl.response.cache import cached_response
from irl.trajectories import EnvFactory, PolicyLike

RESPONSE_GRID = {2: 41, 3: 21, 4: 8, 5: 7, 6: 6}
"""Design points per axis by K: 41 / 231 / 120 / 210 / 252 lattice points (5 beyond)."""
SUPPORT_DIVISIONS = {2: 2000, 3: 400}
"""Posterior lattice divisions for K <= 3: navigation's posteriors are ~0.002 wide, far
below the Derk defaults' steps (0.005 and 0.017), which put every player on one point."""


def response_grid(k: int) -> int:
    return RESPONSE_GRID.get(k, 5)


def amortised_config(k: int) -> AmortisedConfig:
    """Mean returns as the features (the navigation returns are unimodal and precise; the
    quantile indicators that serve Derk's bimodal damage left K = 3 at a median sKL of 0.49
    on the validation population) and a support fine enough for the posterior. Chosen on
    validation populations (seed 100 + K), never on the reported ones, and so was the
    response model's error read at each w of the lattice (K <= 3): averaged over w, the
    K = 2 intervals covered 0.84 of 120 validation users, read at each w 0.875. K > 3
    refines the Monte Carlo support of 4096 points around every user's peak
    (irl.amortised.refine)."""
    return AmortisedConfig(features="returns", divisions=SUPPORT_DIVISIONS.get(k), chunk=64,
                           model_error_at="local" if k <= 3 else "mean")


def amortised_k(policy: PolicyLike, factory: EnvFactory, returns: np.ndarray,
                w_true: np.ndarray, names: tuple[str, ...], episodes: int, seed: int,
                progress: bool, cache: Path | None = None,
                config: AmortisedConfig | None = None) -> dict[str, Any]:
    """Response model of ``policy`` (reused from ``cache`` when it was built there with this
    design), then every user's posterior from ``returns`` (U, N, K) (``config``: default
    :func:`amortised_config`)."""
    k = w_true.shape[1]
    design = DesignConfig(grid=response_grid(k), episodes=episodes, seed=seed)
    t0 = time.perf_counter()
    model = (build_response(policy, factory, design, progress=progress) if cache is None
             else cached_response(policy, factory, cache, design, progress))  # fmt: skip
    t_model = float(model.info.get("seconds", time.perf_counter() - t0))
    t0 = time.perf_counter()
    post = AmortisedEstimator(model, config or amortised_config(k))(returns, names)
    t_infer = time.perf_counter() - t0
    inside = (w_true >= post.lower) & (w_true <= post.upper)
    return {"skl": skl(w_true, post.mean), "w_hat": post.mean,
            "coverage": float(inside.mean()), "width": float(np.mean(post.upper - post.lower)),
            "design_points": len(model.design), "episodes_per_point": episodes,
            "model_seconds": t_model, "infer_seconds": t_infer,
            "model_env_steps": int(model.info["env_steps"])}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Rerun the amortised column on the policies a navigation run cached in OUT/policies:
    the same population as the experiment's (or, with --validation, the validation one)."""
    import argparse
    import json

    from arena.atomic import atomic_write_text
    from arena.navigation import NavConfig, VectorNavigation
    from irl.population import SubPopulation, record_population, sample_weights
    from selfplay.checkpoint import load_policy

    p = argparse.ArgumentParser(prog="python -m irl.experiments.nav_amortised",
                                description=main.__doc__)
    p.add_argument("--out", required=True, help="a navigation run's folder (its policies/)")
    p.add_argument("--ks", type=int, nargs="+", default=[2, 3, 4, 5, 6])
    p.add_argument("--users", type=int, default=20)
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--dims", type=int, default=5)
    p.add_argument("--pretrain-steps", type=int, default=600_000)
    p.add_argument("--response-episodes", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--validation", action="store_true", help="the validation population "
                   "(weights seed V + K, episodes seed V) instead of the reported one")
    p.add_argument("--validation-seed", type=int, default=100, help="V (default 100)")
    p.add_argument("--model-error-at", choices=("mean", "local"), help="override where "
                   "the response model's error is read (default: local for K <= 3)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # small batches: more threads only wait on each other
    out, rows = Path(args.out), []
    for k in args.ks:
        path = out / "policies" / f"nav{args.dims}d_K{k}_{args.pretrain_steps}.pt"
        if not path.exists():
            p.error(f"no cached policy {path}: run python -m irl.experiments.navigation first")
        policy = load_policy(path)[0]
        cfg = NavConfig(dims=args.dims, num_goals=k)

        def factory(n: int, cfg: NavConfig = cfg) -> VectorNavigation:
            return VectorNavigation(n, cfg)

        v = args.validation_seed
        w_seed, pop_seed = (v + k, v) if args.validation else (args.seed + k, args.seed)
        config = amortised_config(k)
        if args.model_error_at:
            config = replace(config, model_error_at=args.model_error_at)
        w, _ = sample_weights([SubPopulation("dir1", args.users, "dirichlet", (1.0,) * k)], k,
                              seed=w_seed)  # fmt: skip
        pop = record_population(policy, factory, w, args.episodes, seed=pop_seed, lean=True)
        res = amortised_k(policy, factory, pop.returns, w, tuple(factory(1).subreward_names),
                          args.response_episodes, args.seed, progress=False,
                          cache=path.with_name(f"nav{args.dims}d_K{k}.response"
                                               f"{args.response_episodes}.npz"),
                          config=config)
        q = np.quantile(res["skl"], [0.25, 0.5, 0.75])
        rows.append({"K": k, "median_skl": q[1], "q25": q[0], "q75": q[2],
                     "mae": float(np.abs(res["w_hat"] - w).mean()),
                     **{key: res[key] for key in ("coverage", "width", "design_points",
                                                  "model_seconds", "model_env_steps",
                                                  "infer_seconds")}})  # fmt: skip
        print(f"K = {k}: median sKL {q[1]:.5f} ({q[0]:.5f}-{q[2]:.5f}), MAE {rows[-1]['mae']:.4f}, "
              f"90% coverage {res['coverage']:.2f}, width {res['width']:.4f}; model "
              f"{res['model_seconds']:.0f} s, inference {1e3 * res['infer_seconds'] / len(w):.1f} "
              "ms per user", flush=True)
    name = "amortised_validation.json" if args.validation else "amortised.json"
    atomic_write_text(out / name, json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
