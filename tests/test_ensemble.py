"""An ensemble of independently trained policies (irl/ensemble.py): every member a level of
the amortised posterior under one prior share per policy."""

from __future__ import annotations

import numpy as np
import pytest

from irl.amortised import AmortisedEstimator
from irl.ensemble import (
    MEMBERS,
    default_own_models,
    ensemble_models,
    member_files,
    policy_prior,
    policy_probability,
    tag_policy,
)
from irl.response import load_response


def test_the_shipped_members_are_other_policies_of_the_same_game() -> None:
    own = default_own_models()
    files = member_files()
    assert tuple(files) == MEMBERS
    members = {n: load_response(p) for n, p in files.items()}
    shas = {m.policy_sha256 for m in members.values()} | {own[0].policy_sha256}
    assert len(shas) == 1 + len(MEMBERS)
    for m in members.values():
        assert m.subreward_names == own[0].subreward_names and m.env_config == own[0].env_config


def test_members_are_levels_with_one_prior_share_per_policy() -> None:
    own = default_own_models()
    members = {n: load_response(p) for n, p in member_files().items()}
    models = ensemble_models(own, members)
    est = AmortisedEstimator(models)
    assert est.levels == ("sampled#own", "greedy#own", "sampled#seed1", "sampled#seed2")
    np.testing.assert_allclose(policy_prior(est.levels), [1 / 6, 1 / 6, 1 / 3, 1 / 3])
    rng = np.random.default_rng(0)
    # Returns drawn from member seed1's own episodes at one design point.
    m = members["seed1"]
    returns = [m.returns[20, rng.choice(m.episodes, 64)] for _ in range(3)]
    post = est.infer(est.stats(returns), policy_prior(est.levels))
    prob = policy_probability(post)
    assert set(prob) == {"own", "seed1", "seed2"}
    np.testing.assert_allclose(sum(prob.values()), 1.0)
    with pytest.raises(ValueError, match="the policy itself"):
        ensemble_models(own, {"again": own[0]})
    with pytest.raises(ValueError, match="without # or @"):
        tag_policy(own[0], "a#b")
    with pytest.raises(ValueError, match="unless each names its policy"):
        AmortisedEstimator([own[0], members["seed1"]])


def test_the_experiment_compares_every_estimator_on_both_kinds_of_player(tmp_path) -> None:
    import json

    from irl.experiments.ensemble import ESTIMATORS, main
    from irl.shipped import DATA

    other = DATA / "derk_policy_v2_seed1.pt"
    assert main(["--out", str(tmp_path), "--players", str(other), "--seeds", "0",
                 "--episodes", "4"]) == 0
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert {(r["players"], r["estimator"]) for r in rows} == {
        (who, name) for who in ("own", "independent") for name in ESTIMATORS}
    tested = {r["players"]: r for r in rows if r["estimator"] == "tested"}
    assert tested["independent"]["unlike"] == 1.0 and tested["own"]["unlike"] < 0.1
    plain = {r["players"]: r for r in rows if r["estimator"] == "policy"}
    if tested["own"]["unlike"] == 0:  # no one widened: the policy's own intervals
        assert tested["own"]["width"] == pytest.approx(plain["own"]["width"])
    assert tested["independent"]["width"] > plain["independent"]["width"]
    assert "| tested |" in (tmp_path / "results.md").read_text()
