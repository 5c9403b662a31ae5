"""Time to simulate v2's shipped response models, old code and this checkout side by side.

    python benchmarks/bench_response.py --against 70754ca [--episodes 256] [--kinds ...]

Builds the model set shipped beside the default policy (sampling and greedy 41 x 256, rates
of random action 0.1, 0.25 and 0.4 at 21 x 256) with ``python -m irl.response``, once in a
git worktree of ``--against`` and once in this checkout, kind by kind in turn (never two at
once), and prints each model's simulation time (the model file's own clock), the ratio, and
whether the two files hold the same returns bit for bit and equal the shipped file.
``--episodes`` below 256 times a smaller design (the shipped files are then not compared).
Random-action models of this checkout are keyed per episode (irl.response.rationality), so
they match neither the old code nor the shipped files: the same distribution, other numbers.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from irl.response import load_response

sys.path.insert(0, str(Path(__file__).parent))
from reference_checkout import ROOT, env_for, reference_checkout  # noqa: E402

POLICY = "irl/data/derk_policy_v2.pt"
KINDS = {  # name: (irl.response arguments, the shipped file)
    "sampling": ([], "derk_policy_v2.response.npz"),
    "greedy": (["--deterministic"], "derk_policy_v2.greedy.response.npz"),
    "random0.1": (["--epsilon", "0.1", "--grid", "21"], "derk_policy_v2.random0.1.response.npz"),
    "random0.25": (["--epsilon", "0.25", "--grid", "21"],
                   "derk_policy_v2.random0.25.response.npz"),
    "random0.4": (["--epsilon", "0.4", "--grid", "21"], "derk_policy_v2.random0.4.response.npz"),
}


def build(checkout: Path, args: list[str], out: Path) -> float:
    cmd = [sys.executable, "-m", "irl.response", "--policy", str(ROOT / POLICY), "--out",
           str(out), "--no-progress", *args]
    subprocess.run(cmd, cwd=checkout, env=env_for(checkout), check=True,
                   stdout=subprocess.DEVNULL)
    return float(load_response(out).info["seconds"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", metavar="REF", required=True, help="git commit to compare with")
    p.add_argument("--episodes", type=int, default=256, help="episodes per design point")
    p.add_argument("--kinds", nargs="+", choices=tuple(KINDS), default=list(KINDS))
    args = p.parse_args()
    rows, total = [], {"old": 0.0, "new": 0.0}
    with reference_checkout(args.against) as old, tempfile.TemporaryDirectory() as tmp:
        for kind in args.kinds:
            extra, shipped = KINDS[kind]
            extra = [*extra, "--episodes", str(args.episodes)]
            times, models = {}, {}
            for side, checkout in (("old", old), ("new", ROOT)):
                out = Path(tmp) / f"{kind}.{side}.npz"
                times[side] = build(checkout, extra, out)
                models[side] = load_response(out)
                total[side] += times[side]
            same = np.array_equal(models["old"].returns, models["new"].returns)
            as_shipped = "-"
            if args.episodes == 256:
                ship = load_response(ROOT / "irl" / "data" / shipped)
                as_shipped = str(np.array_equal(ship.returns, models["new"].returns))
            design = f"{len(models['new'].design)} x {args.episodes}"
            rows.append((kind, design, times["old"], times["new"], same, as_shipped))
            print(f"{kind:>10} {design:>9}: {times['old']:6.1f} s -> {times['new']:6.1f} s "
                  f"({times['old'] / times['new']:.2f}x); same returns {same}; "
                  f"new equals shipped {as_shipped}", flush=True)
    print(f"{'all':>10} {'':>9}: {total['old']:6.1f} s -> {total['new']:6.1f} s "
          f"({total['old'] / total['new']:.2f}x, new/old {total['new'] / total['old']:.2f})")


if __name__ == "__main__":
    main()
