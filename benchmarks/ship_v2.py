"""Ship a trained run's policy as ``irl/data/derk_policy_v2.pt`` with its card and response models.

    python benchmarks/ship_v2.py --run runs/X --policy runs/X/policy.pt \\
        --validation runs/val_X/validation_derk_100.json \\
        --test runs/test_X/validation_derk_spread_greedy_0_1_2.json \\
        --responses runs/test_X/response_41x256.npz runs/test_X/response_greedy_41x256.npz

The card (``derk_policy_v2.json``) holds what reproduces and judges the policy, all read from
the checkpoint's metadata and the measurement files: the exact training command, seed,
commit, sub-rewards, context distribution, steps and training time, the evaluation against
heuristic bots, the identifiability diagnostic, and accuracy on validation and on reported
population seeds. The response models are copied beside it as
``derk_policy_v2.response.npz`` and ``derk_policy_v2.greedy.response.npz`` (the main job's
amortised IRL reads them). The checkpoint gains ``env_config`` if it lacks it (its
weights are untouched). The first shipped policy, ``derk_policy.pt``, is left alone.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from arena.atomic import atomic_write, atomic_write_text
from irl.response import load_response
from irl.shipped import DATA
from selfplay.checkpoint import ContextualPolicy

TARGET = DATA / "derk_policy_v2.pt"
CPU_NOTE = ("trained and measured on a 2-core CPU shared with two other engineers' jobs: "
            "wall times are inflated by contention (the same 3M-step command took 4.6 min "
            "on a quiet machine in the pilot)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="training run folder (eval.json)")
    p.add_argument("--policy", required=True, help="the checkpoint to ship")
    p.add_argument("--validation", nargs="+", default=[], help="validate_policy.py results "
                   "on validation seeds")
    p.add_argument("--test", nargs="+", default=[], help="results on reported seeds")
    p.add_argument("--responses", nargs="+", required=True,
                   help="response models: sampling first, then greedy")
    p.add_argument("--extra", default="{}", help="JSON merged into the card")
    args = p.parse_args()
    policy = ContextualPolicy.load(args.policy)
    meta = policy.metadata
    for r in args.responses:
        load_response(r, policy)  # refuses a model of another policy
    run = Path(args.run)
    steps = meta.get("global_step")
    stage = run / f"eval_{steps}.json"
    report = json.loads((stage if stage.exists() else run / "eval.json").read_text())
    card = {k: meta.get(k) for k in ("command", "seed", "commit", "preset", "mode", "context",
                                     "global_step", "updates", "train_time_s")}
    card["subrewards"] = meta.get("subreward_names")
    card["train_time_note"] = CPU_NOTE
    card["env_steps"] = report["env_steps"]
    card["evaluation_vs_heuristic_bots"] = report["evaluation"]
    card["checks"] = report["checks"]
    card["validation"] = [json.loads(Path(v).read_text()) for v in args.validation]
    card["test"] = [json.loads(Path(t).read_text()) for t in args.test]
    card["response_models"] = [f"{TARGET.stem}.response.npz",
                               f"{TARGET.stem}.greedy.response.npz"][:len(args.responses)]
    card.update(json.loads(args.extra))
    # Checkpoints from before env_config was stored get it here (what irl.response reads by
    # default); the weights, and so the response models' policy hash, stay as they are.
    arena = meta.get("arena_config")
    if "env_config" not in meta and arena:
        policy.metadata["env_config"] = {"env": "VectorArena", **arena}
    policy.save(TARGET)
    for r in args.responses:
        load_response(r, ContextualPolicy.load(TARGET))
    for name, r in zip(card["response_models"], args.responses, strict=True):
        data = Path(r).read_bytes()
        atomic_write(DATA / name, lambda f, d=data: f.write(d))
    atomic_write_text(TARGET.with_suffix(".json"), json.dumps(card, indent=1) + "\n")
    print(f"shipped {args.policy} -> {TARGET} with {card['response_models']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
