"""Copy a trained run's policy into the package as the paper-pair Derk policy, with its card.

    python benchmarks/ship_policy.py runs/derk

Writes ``irl/data/derk_policy.pt`` and ``irl/data/derk_policy.json`` (``PAPER_PAIR_POLICY``,
the first shipped policy; ``benchmarks/ship_v2.py`` ships the default one): the exact command,
seed, commit, preset, step count, training time and contextual evaluation figures, all taken
from the checkpoint's own metadata and the run's eval.json, so anyone can reproduce it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from arena.atomic import atomic_write, atomic_write_text
from irl.shipped import PAPER_PAIR_CARD, PAPER_PAIR_POLICY
from selfplay.checkpoint import load_policy


def main() -> None:
    run = Path(sys.argv[1])
    _, meta = load_policy(run / "policy.pt")
    report = json.loads((run / "eval.json").read_text())
    card = {k: meta.get(k) for k in ("command", "seed", "commit", "preset", "mode",
                                     "global_step", "updates", "train_time_s")}
    card["env_steps"] = report["env_steps"]
    card["evaluation_vs_heuristic_bots"] = report["evaluation"]
    card["checks"] = report["checks"]
    card["reproduce"] = f"{meta['command']}  # then: python benchmarks/ship_policy.py RUN"
    src = (run / "policy.pt").read_bytes()
    atomic_write(PAPER_PAIR_POLICY, lambda f: f.write(src))
    atomic_write_text(PAPER_PAIR_CARD, json.dumps(card, indent=2) + "\n")
    print(f"shipped {run / 'policy.pt'} -> {PAPER_PAIR_POLICY}\n{json.dumps(card, indent=2)}")


if __name__ == "__main__":
    main()
