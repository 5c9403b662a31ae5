"""Our IRL on a policy we did not train: morl-baselines' Envelope Q-learning.

    python benchmarks/envelope_irl.py --out runs/envelope --steps 100000

Trains an Envelope agent (morl-baselines' defaults but a 4 x 64 network, epsilon from 1 to
0.05 over half the steps, weights drawn per episode) on an MO-Gymnasium env, saves it
weights-only, loads it back as :class:`selfplay.morl_baselines.EnvelopePolicy` and runs the
MO-Gymnasium experiment's population check on it
(:func:`irl.experiments.mo_gymnasium.run_seed`): 40 users with w ~ Dirichlet(1), 64
episodes each, played by the Envelope policy itself (the best case), inferred by amortised
IRL from one response model of it; validation seed 100, then seeds 0-4 as mean +- sd.
Envelope plays greedily, so a w's episodes differ only by the env's own randomness
(mo-mountaincar: the start position).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from arena.atomic import atomic_write_text
from arena.mo_gymnasium_env import MOGymnasiumBatch
from irl.diagnose import diagnose_returns
from irl.experiments.mo_gymnasium import VALIDATION_SEED, run_seed
from irl.response import DesignConfig
from irl.response.cache import cached_response
from selfplay.morl_baselines import EnvelopePolicy

NET = [64, 64, 64, 64]


def train(env_id: str, steps: int, seed: int, out: Path) -> tuple[Path, float]:
    import mo_gymnasium
    from morl_baselines.multi_policy.envelope.envelope import Envelope

    torch.manual_seed(seed)  # Envelope draws its initial weights from torch's generator
    env = mo_gymnasium.make(env_id)
    agent = Envelope(env, net_arch=NET, log=False, seed=seed, learning_starts=1000,
                     initial_epsilon=1.0, final_epsilon=0.05,
                     epsilon_decay_steps=steps // 2, homotopy_decay_steps=steps // 2)
    t0 = time.perf_counter()
    # No eval_env: morl-baselines 1.3.0's front evaluation calls pymoo 0.6.2 in a way it
    # no longer takes (a None random state); the IRL check below is the evaluation here.
    agent.train(total_timesteps=steps, eval_env=None)
    seconds = time.perf_counter() - t0
    agent.save(save_replay_buffer=False, save_dir=str(out), filename="envelope")
    return out / "envelope.tar", seconds


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--env", default="mo-mountaincar-v0")
    p.add_argument("--steps", type=int, default=100_000, help="Envelope's training steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--users", type=int, default=40)
    p.add_argument("--episodes", type=int, default=64, help="episodes per user")
    p.add_argument("--grid", type=int, default=None, help="design points per axis (default "
                   "101 for K = 2, 21 for K > 2)")
    p.add_argument("--response-episodes", type=int, default=128)
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    path, seconds = train(args.env, args.steps, args.seed, out)
    probe = MOGymnasiumBatch(args.env, 1, scale_observations=False)
    k = len(probe.subreward_names)
    policy = EnvelopePolicy.load(path, probe.observation_size, int(probe.action_nvec[0]), k,
                                 NET)  # fmt: skip

    def factory(n: int) -> MOGymnasiumBatch:
        return MOGymnasiumBatch(args.env, n, scale_observations=False)

    design = DesignConfig(grid=args.grid or (101 if k == 2 else 21),
                          episodes=args.response_episodes)
    model = cached_response(policy, factory, out / "response.npz", design, True)
    diag = diagnose_returns(model.design, model.returns[..., :k], model.subreward_names,
                            experts=args.episodes).summary()  # fmt: skip

    def run(seed: int) -> dict:
        return run_seed(policy, factory, model, args.users, args.episodes, seed, None, True)

    validation = run(VALIDATION_SEED)
    rows = [run(s) for s in args.seeds]
    summary = {key: (float(np.mean([r["amortised"][key] for r in rows])),
                     float(np.std([r["amortised"][key] for r in rows])))
               for key in ("rho", "mae", "coverage", "width")}  # fmt: skip
    result = {"env": args.env, "training_steps": args.steps, "training_seconds": seconds,
              "response_seconds": model.info.get("seconds"), "floor": diag,
              "validation": validation["amortised"], "amortised": summary, "rows": rows}
    atomic_write_text(out / "results.json", json.dumps(result, indent=1, default=float))
    print(f"Envelope on {args.env}: {args.steps} steps in {seconds / 60:.1f} min; floor median "
          f"{diag['median_floor']:.3f}; validation {validation['amortised']}")
    print("amortised IRL, seeds " + " ".join(map(str, args.seeds)) + ": " + ", ".join(
        f"{k} {m:.3f} +- {s:.3f}" for k, (m, s) in summary.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
