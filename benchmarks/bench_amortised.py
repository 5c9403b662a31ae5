"""Amortised IRL at scale: a million players' posteriors from one response model.

    python benchmarks/bench_amortised.py --response runs/shipped.response.npz

Each player gets a w drawn uniformly on the simplex and ``--episodes`` episodes drawn from
the response model itself: an episode is one of the simulated episodes of the design point
just below or just above w_0 (chosen with the linear-interpolation weights), so the returns
keep the policy's real, far-from-Gaussian spread. Players are generated and summarised in
blocks of ``--block`` (block b seeded by (seed, b) alone), then inferred in one call. Prints
players per second, the time per player, peak memory (ru_maxrss), accuracy on these players,
and checks that the same players split into uneven shards give identical posteriors.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np

from irl.amortised import AmortisedConfig, AmortisedEstimator, PlayerStats, Posterior
from irl.response import ResponseModel, load_response


def draw_block(model: ResponseModel, players: int, episodes: int, seed: int, block: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """(w (P, 2), returns (P, N, 2)) of one block of synthetic players (K = 2 designs)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(block,)))
    x = model.design[:, 0]
    w0 = rng.uniform(0.0, 1.0, players)
    i = np.clip(np.searchsorted(x, w0, side="right") - 1, 0, len(x) - 2)
    frac = (w0 - x[i]) / (x[i + 1] - x[i])
    g = i[:, None] + (rng.uniform(size=(players, episodes)) < frac[:, None])
    e = rng.integers(0, model.episodes, (players, episodes))
    return np.stack([w0, 1.0 - w0], axis=1), model.returns[g, e]


def concat_stats(parts: list[PlayerStats]) -> PlayerStats:
    return PlayerStats(*(np.concatenate([getattr(p, f) for p in parts])
                         for f in ("mean", "cov", "count")))  # fmt: skip


def same(a: Posterior, b: Posterior) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in Posterior.ARRAYS)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--response", required=True, nargs="+", help="response model file(s), "
                   "K = 2; players are drawn from the first, all are inferred jointly")
    p.add_argument("--players", type=int, default=1_000_000)
    p.add_argument("--episodes", type=int, default=64, help="episodes per player")
    p.add_argument("--block", type=int, default=50_000, help="players generated at a time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shard-check", type=int, default=200_000, help="players re-inferred in "
                   "three uneven shards and compared bit for bit (0: skip)")
    args = p.parse_args()
    models = [load_response(Path(r)) for r in args.response]
    model = models[0]
    if model.design.shape[1] != 2:
        raise SystemExit("this benchmark draws K = 2 players")
    t0 = time.perf_counter()
    est = AmortisedEstimator(models, AmortisedConfig())
    t_setup = time.perf_counter() - t0
    ws, parts, t_stats = [], [], 0.0
    for b, start in enumerate(range(0, args.players, args.block)):
        w, returns = draw_block(model, min(args.block, args.players - start), args.episodes,
                                args.seed, b)  # fmt: skip
        t1 = time.perf_counter()
        parts.append(est.stats(returns))
        t_stats += time.perf_counter() - t1
        ws.append(w)
    stats, w = concat_stats(parts), np.concatenate(ws)
    del parts
    t1 = time.perf_counter()
    post = est.infer(stats)
    t_infer = time.perf_counter() - t1
    total = t_setup + t_stats + t_infer
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    inside = (w[:, 0] >= post.lower[:, 0]) & (w[:, 0] <= post.upper[:, 0])
    print(f"{args.players:,} players x {args.episodes} episodes, support "
          f"{len(est.tables.w)} points (levels {est.levels}), {len(est.features.names)} "
          "features, smoother "
          f"{est.smoothed.smoother} (degree {est.smoothed.degree})")
    print(f"setup {t_setup:.2f} s, summarise {t_stats:.1f} s, posteriors {t_infer:.1f} s: "
          f"{total:.1f} s in all, {args.players / total:,.0f} players/s, "
          f"{1e3 * total / args.players:.3f} ms/player; peak memory {peak_gb:.2f} GB")
    print(f"these players: MAE(w_0) {np.abs(post.mean[:, 0] - w[:, 0]).mean():.4f}, "
          f"90% coverage {inside.mean():.4f}, mean width "
          f"{(post.upper - post.lower)[:, 0].mean():.3f}, wide {post.wide.mean():.4f}")
    if args.shard_check:
        n = min(args.shard_check, args.players)
        cuts = [0, n // 3 + 1, (2 * n) // 3 + 7, n]
        shards = Posterior.concat([est.infer(stats.select(slice(a, b)))
                                   for a, b in zip(cuts[:-1], cuts[1:], strict=True)])
        whole = post.select(slice(0, n))
        ok = same(shards, whole)
        print(f"shards {cuts}: {'identical' if ok else 'DIFFERENT'} to the single run")
        if not ok:
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
