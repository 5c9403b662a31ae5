"""The AIRL side of the navigation experiment (Figure 2 right, Section 4.1.2).

:func:`run_airl` runs AIRL (Table 3) on the first users of one K and AIRL warmstart from
the first user's checkpoint on the others; :func:`compare` puts their sKL curves beside
cRL+IRL's against env steps per user and finds the steps each needs to reach the same
accuracy and the break-even population size. Both methods' recovered w are the same
trailing mean of their iterates.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from arena.navigation import NavConfig
from irl.airl import AIRL, AIRLConfig
from irl.metrics import skl
from irl.plots import smooth


class AIRLBudget(Protocol):
    """What of :class:`irl.experiments.navigation.NavExperiment` the AIRL side reads."""

    users: int
    seed: int
    smooth: int
    airl_users: int
    airl_iterations: int
    warm_iterations: int
    warmstart_iteration: int


def quantiles(curve: np.ndarray) -> dict[str, np.ndarray]:
    q = np.quantile(curve, [0.25, 0.5, 0.75], axis=1)
    return {"q25": q[0], "q50": q[1], "q75": q[2]}


def steps_to_reach(steps: np.ndarray, median: np.ndarray, target: float) -> float:
    """First env-step count at which the median sKL is <= target (NaN if never)."""
    hit = np.flatnonzero(median <= target)
    return float(steps[hit[0]]) if hit.size else float("nan")


def run_airl(kres: dict[str, Any], exp: AIRLBudget, cfg: NavConfig, out: Path,
             progress: bool) -> dict[str, Any]:
    """AIRL on the first ``airl_users`` users of K = airl_k (user 0's run also provides the
    warmstart checkpoint at ``warmstart_iteration``), then AIRL warmstart on the others."""
    traj, w_true = kres["population"].trajectories, kres["w_true"]
    init_w = kres["irl"].w_history[0]  # the same random start as cRL+IRL
    acfg = AIRLConfig.nav5d(iterations=exp.airl_iterations,
                            warmstart_iteration=exp.warmstart_iteration)  # fmt: skip
    users = list(range(min(exp.airl_users, exp.users)))
    ckpt = out / "airl_warmstart.pt"
    runs, warm, t0 = {}, {}, time.perf_counter()
    for u in tqdm(users, desc="AIRL users", disable=not progress, leave=False):
        a = AIRL(traj.for_user(u), cfg, acfg, seed=exp.seed + 100 + u, init_w=init_w[u])
        cp = (min(exp.warmstart_iteration, exp.airl_iterations), ckpt) if u == users[0] else None
        runs[u] = a.train(progress=progress, checkpoint=cp)
    for u in tqdm(users[1:], desc="AIRL warmstart", disable=not progress, leave=False):
        a = AIRL(traj.for_user(u), cfg, acfg, seed=exp.seed + 200 + u, warmstart=ckpt)
        warm[u] = a.train(exp.warm_iterations, progress=progress)

    def curve(rs: dict[int, Any]) -> dict[str, Any]:
        # The same trailing mean as cRL+IRL's recovered w, so both are judged alike.
        c = np.stack([skl(w_true[u][None], smooth(rs[u].w_history, exp.smooth)) for u in rs],
                     axis=1)
        return {"steps": next(iter(rs.values())).env_steps, "users": list(rs), **quantiles(c)}

    out_ = {"users": users, "warm_users": users[1:], "airl": curve(runs),
            "warm": curve(warm) if warm else None, "seconds": time.perf_counter() - t0,
            "seconds_per_iteration": (time.perf_counter() - t0) / max(1, len(users) *
                                      exp.airl_iterations + len(warm) * exp.warm_iterations),
            "final_w": {u: runs[u].w_history[-1] for u in users},
            "disc_accuracy_last": {u: float(runs[u].disc_accuracy[-1]) for u in users},
            "warmstart_source": {"user": users[0], "iteration": min(exp.warmstart_iteration,
                                 exp.airl_iterations)}}  # fmt: skip
    return out_


def compare(kres: dict[str, Any], airl: dict[str, Any], pretrain_steps: int) -> dict[str, Any]:
    """Figure 2 (right): the sKL curves of cRL+IRL (on all users and on AIRL's users) and the
    env steps each method needs to reach the accuracy both reach (the worse of the two final
    medians), the ratio (cRL+IRL's count floored at one IRL iteration, so a target met by the
    random start still gives a finite ratio), and the break-even population size."""
    res = kres["irl"]
    per_it = float(res.env_steps[0]) / max(1, res.w_history.shape[0] - 1)
    steps = np.arange(res.w_history.shape[0]) * per_it
    curves = {"cRL+IRL (all users)": {"steps": steps, **quantiles(kres["curve"])}}
    out: dict[str, Any] = {"curves": curves}
    for name, key, users in (("AIRL", "airl", airl["users"]),
                             ("AIRL warmstart", "warm", airl["warm_users"])):  # fmt: skip
        if airl[key] is None:
            continue
        sub = {"steps": steps, **quantiles(kres["curve"][:, users])}
        curves[f"cRL+IRL ({name} users)"] = sub
        curves[name] = airl[key]
        target = float(max(airl[key]["q50"][-1], sub["q50"][-1]))
        s_crl = steps_to_reach(steps, sub["q50"], target)
        s_airl = steps_to_reach(np.asarray(airl[key]["steps"], float), airl[key]["q50"], target)
        gap = s_airl - s_crl
        out[key] = {"users": users, "target_median_skl": target, "crl_irl_steps": s_crl,
                    "airl_steps": s_airl, "ratio": s_airl / max(s_crl, per_it),
                    "break_even_users": pretrain_steps / gap if gap > 0 else
                    float("inf"), "airl_final_median_skl": float(airl[key]["q50"][-1]),
                    "crl_irl_final_median_skl": float(sub["q50"][-1])}  # fmt: skip
    return out
