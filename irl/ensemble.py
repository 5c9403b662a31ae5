"""An ensemble of independently trained contextual policies: which policy a player plays
like becomes a level of the amortised posterior.

Real players are not the policy the IRL uses; at best they are like another policy trained
the same way. A response model of one policy reads their returns as if they were its own,
and its intervals do not know the difference (90% coverage 0.58-0.77 for players of an
independently trained policy). Here the response models of several policies, trained by
one recipe from different seeds, are inferred jointly, each as its own level (its name
gains ``#<policy>``) under one prior share per policy: a player's posterior over w is the
mixture over the policies that explain them, so the spread between policies reaches the
interval where the policies disagree, and nowhere else.

The default policy ships with the response models of two independent policies
(``irl/data/derk_policy_v2_seed1.*``, ``..._seed2.*``: v2's recipe, seeds 1 and 2);
:func:`ensemble_models` returns them with the default policy's own.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from irl.amortised import AmortisedConfig, Posterior
from irl.amortised.features import Features
from irl.amortised.surrogate import group_prior, group_shares, policy_spread
from irl.response import ResponseModel, load_response, policy_sha256
from irl.shipped import DATA, DEFAULT_POLICY, response_files
from selfplay.checkpoint import ContextualPolicy

__all__ = ["MEMBERS", "default_own_models", "ensemble_models", "member_files", "members_for",
           "policy_prior", "policy_probability", "returns_spread", "tag_policy", "UNLIKE_SCALE",
           "WIDEN"]

MEMBERS = ("seed1", "seed2")
"""The independent policies shipped beside the default one (v2's recipe, other seeds)."""
WIDEN = ("unlike", "all", "none")
"""Whom an ensemble's spread widens: the players the action test flags (:mod:`irl.policy_fit`),
every player, or no one."""
UNLIKE_SCALE = 5.5
"""How far a policy the ensemble has not seen may lie from this one, in units of the
members' own spread around it: the factor by which the spread widens the intervals of players
the action test flags (:func:`irl.policy_fit.widen_unlike`). Two members estimate a spread
with two degrees of freedom, far too few to place a third policy: players of a further one
(seed 3, never shipped) were covered 47-53% at the spread as measured. Chosen on validation
seeds 100 and 101 with those players (90% coverage 0.91 and 0.91 at 5.5; 0.89 and 0.84 at
5; 0.98 and 0.93 at 6): ``benchmarks/policy_evidence.py``'s populations. A second one
(seed 5) lies nearer and is covered fully at 5.5 (0.91 and 0.87 at 2); over both, 5.5 is
nearest 90% on average, erring wide for the nearer policy."""
OWN = "own"
"""The level suffix of the policy the IRL uses."""
PathLike = str | os.PathLike


def tag_policy(model: ResponseModel, name: str) -> ResponseModel:
    """``model`` as the level of policy ``name`` in an ensemble (its name gains ``#name``)."""
    if not name or "#" in name or "@" in name:
        raise ValueError(f"policy name {name!r}: expected a non-empty name without # or @")
    return replace(model, info={**model.info, "policy_name": name})


def member_files(members: Sequence[str] = MEMBERS) -> dict[str, Path]:
    """The shipped sampling response model of every member."""
    out = {}
    for name in members:
        path = DATA / f"{Path(DEFAULT_POLICY).stem}_{name}.response.npz"
        if not path.exists():
            raise FileNotFoundError(f"no response model of ensemble member {name} at {path}")
        out[name] = path
    return out


def members_for(policy: ContextualPolicy) -> dict[str, Path]:
    """The members shipped beside ``policy`` when it is the shipped default policy (by its
    tensors' sha256), else none: the ensemble ``irl.infer`` and :func:`irl.infer_weights`
    use by default."""
    own = load_response(response_files(DEFAULT_POLICY)[0])
    return member_files() if policy_sha256(policy) == own.policy_sha256 else {}


def ensemble_models(own: Sequence[ResponseModel], members: dict[str, PathLike | ResponseModel],
                    env_config: dict[str, Any] | None = None) -> list[ResponseModel]:
    """The policy's own models (every rationality level) and one model per member, each
    tagged by its policy; the members are checked against the game of ``own``."""
    if not own:
        raise ValueError("an ensemble needs the policy's own response models")
    env = env_config if env_config is not None else own[0].env_config
    out = [tag_policy(m, OWN) for m in own]
    for name, m in members.items():
        model = m if isinstance(m, ResponseModel) else load_response(m, env_config=env)
        if model.policy_sha256 == own[0].policy_sha256:
            raise ValueError(f"ensemble member {name} is the policy itself: give other policies")
        out.append(tag_policy(model, name))
    return out


def level_policy(name: str) -> str:
    """The policy of a level name (``"sampled#seed1"`` -> ``"seed1"``; :data:`OWN` without
    one)."""
    return name.rpartition("#")[2] if "#" in name else OWN


def policy_prior(levels: Sequence[str]) -> np.ndarray:
    """(R,) one share per policy, split between its levels."""
    return group_prior([level_policy(name) for name in levels])


def policy_probability(post: Posterior) -> dict[str, np.ndarray]:
    """(P,) per policy: each player's posterior probability of playing like it."""
    return group_shares(post.rationality, [level_policy(name) for name in post.levels])


def default_own_models() -> list[ResponseModel]:
    """The default policy's shipped models (sampling, greedy)."""
    return [load_response(p) for p in response_files(DEFAULT_POLICY)]


def returns_spread(own: ResponseModel | None = None,
                   others: Sequence[ResponseModel] | None = None) -> np.ndarray:
    """(K, K) the other policies' spread of mean returns around this one's, ``mean_j mean_w
    (m_j(w) - m(w))(m_j(w) - m(w))^T`` (:func:`irl.amortised.surrogate.policy_spread` in the
    returns' own features): the part of a player's returns no w of this policy explains, as
    a match model's ``MatchConfig.policy_spread``. Default: the shipped default policy's
    sampling model and the shipped members'. Measured in the models' world (heuristic bots,
    for the shipped ones), used in any."""
    own = default_own_models()[0] if own is None else own
    others = [load_response(p) for p in member_files().values()] if others is None else others
    if not others:
        raise ValueError("returns_spread needs at least one other policy's response model")
    config = AmortisedConfig(features="returns")
    return policy_spread(own, list(others), Features.fit(own, "returns", config.levels), config)
