"""The match model's fixed point against one shipped response model, old code and this
checkout side by side.

    python benchmarks/bench_match_model.py --against REF [--repeats 2] [--lineups random teams]

For every lineup, the paper's population (36 players, 64 matches each, population seed 0)
is dealt into whole matches and inferred with :func:`irl.match_model.infer_matches`, in a
git worktree of ``--against`` and in this checkout by turns (never two at once), each in a
fresh process on every core, after v2's shipped sampling model (41 x 256) simulated with
this checkout. Prints the fixed point's time (``MatchResult.seconds``: simulation and
inference), its ratio to the sampling model simulated just before it (the issue's budget:
at most 3x; this machine's speed drifts, so each ratio has its own baseline) and whether
both checkouts give the same posterior bit for bit.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_response import build  # noqa: E402
from reference_checkout import ROOT, env_for, reference_checkout  # noqa: E402

# Runs inside a checkout: the log is made there too, from the same seeds.
FIXED_POINT = """
import json, sys, numpy as np, torch
torch.set_num_threads(1)
from irl.compat import env_factory_from_config
from irl.experiments.matches import POPULATIONS
from irl.match_model import MatchConfig, infer_matches
from irl.matches import deal, play_matches
from irl.population import sample_weights
from irl.shipped import DEFAULT_POLICY
from selfplay.checkpoint import ContextualPolicy
from selfplay.training import policy_arena_config
lineup, out = sys.argv[1], sys.argv[2]
policy = ContextualPolicy.load(DEFAULT_POLICY)
factory = env_factory_from_config({"env": "VectorArena",
                                   **policy_arena_config(policy).to_dict()})
w, _ = sample_weights(POPULATIONS["derk"], 2, 0)
ids = np.arange(len(w))
demos = play_matches(policy, factory, deal(ids, 64, lineup, 0), {int(u): w[u] for u in ids},
                     seed=0)
r = infer_matches(demos, policy, factory, MatchConfig(seed=0), progress=False)
np.savez(out, mean=r.posterior.mean, sd=r.posterior.sd)
print(json.dumps({"seconds": r.seconds, "matches": int(sum(m.returns.shape[0] * m.episodes
                                                           for m in r.models))}))
"""


def fixed_point(checkout: Path, lineup: str, out: Path) -> dict:
    done = subprocess.run([sys.executable, "-c", FIXED_POINT, lineup, str(out)], cwd=checkout,
                          env=env_for(checkout), check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", metavar="REF", required=True, help="git commit to compare with")
    p.add_argument("--repeats", type=int, default=2, help="runs of each side (best kept)")
    p.add_argument("--lineups", nargs="+", choices=("random", "teams"), default=["random"])
    args = p.parse_args()
    if args.repeats < 1:
        p.error(f"--repeats must be at least 1, got {args.repeats}")

    with reference_checkout(args.against) as old, tempfile.TemporaryDirectory() as tmp:
        for lineup in args.lineups:
            best = {"sampling": np.inf, "old": np.inf, "new": np.inf}
            ratios = {"old": [], "new": []}
            for r in range(args.repeats):
                # The baseline beside every run: this machine's speed drifts.
                base = build(ROOT, [], Path(tmp) / f"s{r}.npz")  # v2's sampling model
                best["sampling"] = min(best["sampling"], base)
                for side, checkout in (("old", old), ("new", ROOT)):
                    res = fixed_point(checkout, lineup, Path(tmp) / f"{lineup}.{side}.npz")
                    best[side] = min(best[side], res["seconds"])
                    ratios[side].append(res["seconds"] / base)
                print(f"  {lineup} run {r + 1}: sampling model {base:.1f} s, fixed point old "
                      f"{ratios['old'][-1] * base:.1f} s ({ratios['old'][-1]:.2f}x), new "
                      f"{ratios['new'][-1] * base:.1f} s ({ratios['new'][-1]:.2f}x), "
                      f"{res['matches']} matches", flush=True)
            a, b = (np.load(Path(tmp) / f"{lineup}.{s}.npz") for s in ("old", "new"))
            same = all(np.array_equal(a[f], b[f]) for f in ("mean", "sd"))
            print(f"{lineup}: fixed point {best['old']:.1f} s -> {best['new']:.1f} s "
                  f"({best['old'] / best['new']:.2f}x, best of {args.repeats}); against the "
                  f"sampling model beside it (best {best['sampling']:.1f} s) "
                  f"{min(ratios['old']):.2f}x -> {min(ratios['new']):.2f}x, worst "
                  f"{max(ratios['new']):.2f}x (budget 3x); same posterior {same}", flush=True)


if __name__ == "__main__":
    main()
