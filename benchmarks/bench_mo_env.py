"""MOGymnasiumBatch's step loop against an older commit's, side by side, on one env.

    python benchmarks/bench_mo_env.py --against 8dddb52

Steps ``--envs`` copies of ``--env`` for ``--steps`` steps with seeded random actions (one
process each, old and new alternating ``--repeats`` times), and prints microseconds per
row-step, the ratio, and a sha256 of every observation, reward and episode flag, which
must be equal: the loop changed, the episodes did not. The raw env's own step is timed
too (one copy through its wrappers, Discrete actions drawn beforehand), the floor any loop
over copies stays above.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_checkout import ROOT, env_for, reference_checkout  # noqa: E402

CHILD = """
import hashlib, json, sys, time
import numpy as np
from arena.mo_gymnasium_env import MOGymnasiumBatch
env_id, n, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
env = MOGymnasiumBatch(env_id, n)
env.reset(seed=0)
rng = np.random.default_rng(0)
acts = rng.integers(0, env.action_nvec, size=(steps, n, len(env.action_nvec)))
h = hashlib.sha256()
t0 = time.perf_counter()
for a in acts:
    b = env.step(a)
    for x in (b.obs, b.subrewards, b.terminated, b.truncated, b.episode_start):
        h.update(np.ascontiguousarray(x).tobytes())
    if b.final_obs is not None:
        h.update(b.final_obs.tobytes())
print(json.dumps({"us": (time.perf_counter() - t0) / steps / n * 1e6, "sha": h.hexdigest()}))
"""


def run(env_id: str, n: int, steps: int, path: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, env_id, str(n), str(steps)], check=True,
                         capture_output=True, text=True, env=env_for(path), cwd=path)
    return json.loads(out.stdout.strip().splitlines()[-1])


def raw_step_us(env_id: str, steps: int) -> float:
    import mo_gymnasium
    import numpy as np

    env = mo_gymnasium.make(env_id)
    env.reset(seed=0)
    acts = np.random.default_rng(0).integers(0, env.action_space.n, steps).tolist()
    t0 = time.perf_counter()
    for a in acts:
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return (time.perf_counter() - t0) / steps * 1e6


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", required=True, help="the commit whose loop is the baseline")
    p.add_argument("--env", default="mo-mountaincar-v0")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    old, new = [], []
    with reference_checkout(args.against) as ref:
        for _ in range(args.repeats):
            old.append(run(args.env, args.envs, args.steps, ref))
            new.append(run(args.env, args.envs, args.steps, ROOT))
    same = {r["sha"] for r in old} == {r["sha"] for r in new} and len({r["sha"] for r in new}) == 1
    o, w = min(r["us"] for r in old), min(r["us"] for r in new)
    print(f"{args.env}, {args.envs} copies x {args.steps} steps, best of {args.repeats}: "
          f"{args.against} {o:.1f} us per row-step, now {w:.1f} ({o / w:.2f}x); raw env "
          f"{raw_step_us(args.env, 3000):.1f} us per step; episodes identical: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
