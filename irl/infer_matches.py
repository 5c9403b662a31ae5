"""``irl.infer --match-model``: the population as the other units of every match
(:func:`irl.match_model.infer_matches`), with the other policies' spread of ``--ensemble``,
written as ``irl.infer`` writes every result set."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from irl.action_read import with_action_read
from irl.compat import env_factory_from_config
from irl.demos import user_names
from irl.ensemble import returns_spread
from irl.infer_options import InferOptions
from irl.infer_output import print_intervals, print_notes, true_weights
from irl.match_model import MatchConfig, infer_matches, summary
from irl.players import shipped_for
from irl.plots import plot_intervals, write_results
from irl.policy_fit import policy_fit, testable, unlike_note
from irl.response import load_response
from irl.trajectories import Trajectories
from selfplay.checkpoint import ContextualPolicy

__all__ = ["match_policy_spread", "run_matches"]


def match_policy_spread(opts: InferOptions, policy: ContextualPolicy, demos: Trajectories
                        ) -> np.ndarray | None:
    """The ensemble's spread of mean returns around this policy's
    (:func:`irl.ensemble.returns_spread`), against ``--response`` or the policy's shipped
    sampling model; None without an ensemble (:meth:`InferOptions.ensemble_files`)."""
    files = opts.ensemble_files(policy)
    if not files:
        return None
    env = demos.metadata["env_config"]
    others = [load_response(f, env_config=env) for f in files]
    own_files = list(opts.response) or shipped_for(policy)[:1]
    if not own_files:
        raise ValueError("--match-model --ensemble: give --response, this policy's own "
                         "response model, to measure the other policies' spread against "
                         "(python -m irl.response writes one)")
    own = load_response(own_files[0], policy=policy, env_config=env)
    return returns_spread(own, others)


def run_matches(opts: InferOptions, policy: ContextualPolicy, demos: Trajectories,
                bot: Any, ids: list[int], out: Path, notes: Sequence[str]) -> str:
    """``--match-model``: the population as the other units of every match, written to
    ``out``. The fixed point infers every player; ``ids`` are the rows written."""
    amortised = opts.amortised_config()
    if not any(item.startswith("features=") for item in opts.amortised):
        amortised = replace(amortised, features=MatchConfig().amortised.features)
    spread = match_policy_spread(opts, policy, demos)
    # The action test at each player's likeliest w: who the spread widens, before any
    # simulation (the policy's own players keep their intervals).
    fit = policy_fit(policy, demos, demos.user_ids()) if testable(policy, demos) else None
    listed = None if fit is None or opts.widen == "all" else tuple(
        int(u) for u in fit.players[fit.unlike])  # fmt: skip
    config = MatchConfig(seed=opts.seed, amortised=amortised, policy_spread=spread,
                         spread_players=None if spread is None else listed)
    if opts.design_given():
        design = opts.design_config(len(demos.subreward_names))
        config = replace(config, mean_field=design, design=design)
    result = infer_matches(demos, policy, env_factory_from_config(demos.metadata["env_config"]),
                           config, progress=not opts.no_progress)  # fmt: skip
    post = result.posterior
    if fit is not None:
        tested = {int(u): p for u, p in zip(fit.players, fit.p_value, strict=True)}
        post = replace(post, action_fit_p=np.array([tested[int(u)] for u in post.players]))
    row = {int(u): j for j, u in enumerate(post.players)}
    post = post.select(np.array([row[u] for u in ids]))
    if not opts.returns_only:
        post = with_action_read(post, policy, demos, amortised.wide_width)
    unlike = unlike_note(post, spread is not None)
    names, truth, sub = user_names(demos), true_weights(demos), tuple(demos.subreward_names)
    tw = np.stack([truth.get(u, np.full(len(sub), np.nan)) for u in ids])
    extra = {"name": [names.get(u, str(u)) for u in ids],
             **{k: v.tolist() for k, v in post.columns().items()
                if k != "user_id" and not k.startswith("w_hat_")}}  # fmt: skip
    write_results(out, ids, post.mean, sub, tw if truth else None, extra=extra,
                  summary={"method": "match_model", "level": post.level, **summary(result),
                           "policy": opts.policy, "demos": opts.demos,
                           "ensemble": opts.ensemble_files(policy),
                           "widen": opts.widen if spread is not None else None,
                           "policy_spread": config.policy_spread,
                           "coplayers": {"assumed": {key: result.models[0].info[key] for key in
                                                     ("world", "world_classes", "bots")
                                                     if key in result.models[0].info},
                                         "notes": [*notes, *post.notes,
                                                   *([unlike] if unlike else [])]}})  # fmt: skip
    plot_intervals(out / "intervals.png", post.mean[:, 0], post.lower[:, 0], post.upper[:, 0],
                   tw[:, 0] if truth else None, name=f"w_{sub[0]}", level=post.level)
    print_intervals(ids, post.mean, post, sub, names, truth)
    print_notes([*post.notes, *([unlike] if unlike else [])])
    return f"{len(ids)} users in {result.seconds:.1f} s (match model)"
