"""Does every env id of MO-Gymnasium and MOMAland go through the pipeline, or get a clear no?

    python benchmarks/every_env.py --out runs/every_env
    python benchmarks/every_env.py --out runs/every_env --ids fruit-tree-v0 momaland:catch_v0

For every env id (all that MO-Gymnasium registers, and MOMAland's modules, as
``momaland:NAME``) this runs the documented commands at toy budgets, each in a process of
its own: ``selfplay.train --env ...`` for 4,096 steps of episodes cut at 100 steps, then the
env's experiment (``irl.experiments.mo_gymnasium`` or ``irl.experiments.momaland``:
response model, amortised IRL, the reading from actions, one gradient-IRL iteration for
MO-Gymnasium, the diagnostic) with 4 players of 4 episodes. It prints one markdown row per
env: whether each step ran, its seconds, and the last line it printed (the refusal, where
the env was refused). The budgets test the wiring, not accuracy: the figures those runs
print mean nothing.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

TRAIN = ["--total-steps", "4096", "--max-episode-steps", "100", "--evaluate-episodes", "2",
         "--no-progress"]
MO_IRL = ["--users", "4", "--episodes", "4", "--seeds", "0", "--gradient-seeds", "0",
          "--gradient-iterations", "1", "--response-episodes", "4", "--no-progress"]
MOMALAND_IRL = ["--rounds", "4", "--seeds", "0", "--grid", "5", "--response-episodes", "4",
                "--match-rounds", "1", "--no-progress"]


def all_env_ids() -> list[str]:
    import gymnasium as gym
    import mo_gymnasium  # noqa: F401  (registers its envs)
    from momaland.utils.all_modules import all_environments

    mo = sorted(k for k, spec in gym.registry.items() if "mo_gymnasium" in str(spec.entry_point))
    return mo + [f"momaland:{name}" for name in sorted(all_environments)]


def run(argv: list[str], log: Path, timeout: float) -> tuple[int, float, str]:
    """Exit code, seconds and the last line printed of ``python -m argv``."""
    t0 = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True,
                              timeout=timeout)
        code, text = done.returncode, done.stdout + done.stderr
        said = done.stdout if code == 0 else done.stderr  # warnings go to stderr
    except subprocess.TimeoutExpired as exc:  # its output is bytes, whatever text= said
        code = -1
        out = b"".join(x for x in (exc.stdout, exc.stderr) if x).decode(errors="replace")
        text = said = f"{out}\ntimed out after {timeout:.0f} s"
    log.write_text(text)
    lines = [line.strip() for line in said.splitlines() if line.strip()]
    last = lines[-1] if lines else ""
    return code, time.perf_counter() - t0, last.split(": error: ", 1)[-1]  # argparse's prefix


def players_for(name: str) -> int:
    """Four players per agent of a MOMAland env (the experiment deals whole matches)."""
    from arena.momaland_batch import MOMAlandBatch

    return 4 * MOMAlandBatch(name, 1).agents_per_slot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="folder for every env's runs and logs")
    parser.add_argument("--ids", nargs="+", help="env ids (default: all of both libraries)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per command")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("| env | train | s | IRL | s | last line |")
    print("|---|---|---:|---|---:|---|")
    for env in args.ids or all_env_ids():
        multi = env.startswith("momaland:")
        env_arg = env if multi else f"mo-gymnasium:{env}"
        run_dir = out / env.replace(":", "_")
        code, secs, last = run(["selfplay.train", "--env", env_arg, "--out", str(run_dir),
                                *TRAIN], out / f"{run_dir.name}.train.log", args.timeout)
        irl, irl_secs = "", ""
        if code == 0:
            if multi:
                extra = ["--players", str(players_for(env.removeprefix("momaland:")))]
                argv = ["irl.experiments.momaland", *MOMALAND_IRL, *extra]
            else:
                argv = ["irl.experiments.mo_gymnasium", *MO_IRL]
            icode, isecs, last = run([*argv, "--policy", str(run_dir / "policy.pt"), "--out",
                                      str(run_dir / "irl")], out / f"{run_dir.name}.irl.log",
                                     args.timeout)  # fmt: skip
            irl, irl_secs = ("ran" if icode == 0 else f"exit {icode}"), f"{isecs:.0f}"
        status = "ran" if code == 0 else "refused" if code == 2 else f"exit {code}"
        print(f"| {env} | {status} | {secs:.0f} | {irl} | {irl_secs} | "
              f"{last[:200].replace('|', '/')} |", flush=True)


if __name__ == "__main__":
    main()
