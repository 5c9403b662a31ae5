"""From demonstrations to every player's posterior over w, in one call.

    import irl

    posterior = irl.infer_weights("players.npz")          # the shipped policy and its models
    posterior.to_csv("weights.csv")
    posterior.to_dataframe()                               # with pandas installed

:func:`infer_weights` loads the policy and the demonstrations, checks that they describe the
same game, takes the policy's response models (given, shipped beside the policy as
``<stem>.response.npz`` and ``<stem>.greedy.response.npz``, or simulated once) and returns
the amortised :class:`irl.amortised.Posterior` of every player. ``python -m irl.infer`` runs
the same steps from the command line; gradient IRL (the paper's Algorithm 2) is
:func:`irl.gradient.solve_population`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from irl.action_read import read_ensemble
from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.compat import check_match, env_factory_from_config
from irl.coplayers import infer_unknown_coplayers, use_library
from irl.demos import check_expected, load_demos
from irl.ensemble import WIDEN, members_for
from irl.lineup import World, check_coplayers, stored_world
from irl.policy_fit import OTHER_WORLD, UNKNOWN_WORLD, overridden
from irl.response import DesignConfig, ResponseModel, load_response, policy_sha256
from irl.response.simulate import build_response
from irl.shipped import DEFAULT_POLICY, PAPER_PAIR_POLICY, response_files
from irl.trajectories import BotPolicy, Trajectories
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy

__all__ = ["coplayer_notes", "infer_weights", "load_inputs", "models_world", "response_models"]

PathLike = str | os.PathLike


def load_inputs(policy: PathLike | ContextualPolicy, demos: PathLike | Trajectories
                ) -> tuple[ContextualPolicy, Trajectories]:
    """The policy and the demonstrations, the demos validated against what the policy was
    trained on (observation names, sub-reward names, env config); ValueError names every
    difference."""
    if not isinstance(policy, ContextualPolicy):
        policy = ContextualPolicy.load(policy)
    expect: dict[str, Any] = {key: policy.metadata[key] for key in
                              ("observation_names", "subreward_names", "env_config")
                              if policy.metadata.get(key) is not None}  # fmt: skip
    if isinstance(demos, Trajectories):
        if "env_config" not in demos.metadata:
            raise ValueError("the demonstrations' metadata has no env_config: record them "
                             "with irl.simulate or load them with irl.load_demos")
        meta = {**demos.metadata, "subreward_names": list(demos.subreward_names),
                "observation_names": list(demos.observation_names)}
        check_expected("the demonstrations", meta, expect)
    else:
        demos = load_demos(demos, expect=expect)
    check_match(policy, env_factory_from_config(demos.metadata["env_config"]))
    return policy, demos


def default_bot(env_config: dict[str, Any]) -> BotPolicy | None:
    """The units the player does not control: heuristic bots in the arena, none elsewhere."""
    return BOTS["heuristic"]() if env_config.get("env", "VectorArena") == "VectorArena" else None


def response_models(policy: ContextualPolicy, env_config: dict[str, Any],
                    response: Sequence[PathLike | ResponseModel] | None = None,
                    policy_path: PathLike | None = None, design: DesignConfig | None = None,
                    greedy_level: bool = False, bot: BotPolicy | None = None,
                    progress: bool = True, simulate: Any = None,
                    save_dir: PathLike | None = None, shipped: bool = True
                    ) -> list[ResponseModel]:
    """The response models to infer with, each checked against ``policy`` and ``env_config``:
    ``response`` (files or models) if given; else those shipped beside ``policy_path`` (or,
    without a path, beside the package's policy that ``policy`` is: :func:`shipped_for`); else
    simulated here with ``design`` (the sampling policy, and with ``greedy_level`` the greedy
    one too), saved to ``save_dir`` when given. ``shipped=False`` skips the shipped ones: a
    design asked for is simulated even for a policy that has models beside it."""
    if response:
        return [load_response(r, policy, env_config) if not isinstance(r, ResponseModel)
                else _checked(r, policy, env_config) for r in response]  # fmt: skip
    beside = [] if not shipped else (response_files(policy_path) if policy_path is not None
                                     else shipped_for(policy))
    if beside:
        return [load_response(path, policy, env_config) for path in beside]
    factory = env_factory_from_config(env_config)
    bot = default_bot(env_config) if bot is None else bot
    models = []
    for greedy in (False, True) if greedy_level else (False,):
        config = DesignConfig(**{**(vars(design) if design else {}), "deterministic": greedy})
        model = build_response(policy, factory, config, bot, progress=progress,
                               simulate=simulate)
        model.check(env_config=env_config, where="the response model just simulated")
        if save_dir is not None:
            model.save(Path(save_dir) / f"response_model{'_greedy' if greedy else ''}.npz")
        models.append(model)
    return models


def shipped_for(policy: ContextualPolicy) -> list[Path]:
    """The response models shipped beside one of the package's own policies, if ``policy``
    (a loaded object, whose file is not known) is that policy by its tensors' sha256."""
    sha = policy_sha256(policy)
    for path in (DEFAULT_POLICY, PAPER_PAIR_POLICY):
        files = response_files(path)
        if files and load_response(files[0]).policy_sha256 == sha:
            return files
    return []


def _checked(model: ResponseModel, policy: ContextualPolicy, env_config: dict[str, Any]
             ) -> ResponseModel:
    model.check(policy, env_config, where="the response model given")
    return model


def models_world(models: Sequence[ResponseModel]) -> World | None:
    """The world (who played the other units) the response models were simulated in; they
    must agree on it."""
    worlds = [stored_world(m.info, m.env_config) for m in models]
    for other in worlds[1:]:
        if other != worlds[0]:
            raise ValueError("response models of different worlds cannot be combined: "
                             f"{worlds[0] and worlds[0].summary()} against "
                             f"{other and other.summary()}")
    return worlds[0]


def coplayer_notes(demos: Trajectories, models: Sequence[ResponseModel],
                   ignore_coplayers: bool = False) -> tuple[str, ...]:
    """Refuse demonstrations whose co-players differ from those the response models
    assume (unless ``ignore_coplayers``); the notes say what was not checked or overridden."""
    return tuple(check_coplayers(demos, models_world(models), ignore_coplayers,
                                 where="the response model"))


def infer_weights(demos: PathLike | Trajectories,
                  policy: PathLike | ContextualPolicy = DEFAULT_POLICY,
                  response: Sequence[PathLike | ResponseModel] | None = None,
                  config: AmortisedConfig | None = None, users: Sequence[int] | None = None,
                  population_prior: bool = False, design: DesignConfig | None = None,
                  ignore_coplayers: bool = False, progress: bool = True,
                  coplayers: str = "auto",
                  ensemble: Sequence[PathLike | ResponseModel] | None = None,
                  widen: str = "unlike", from_actions: bool = True) -> Posterior:
    """Every player's posterior over w from their demonstrations (amortised IRL).

    Args:
        demos: a demonstrations file (:mod:`irl.demos`) or :class:`irl.Trajectories`.
        policy: the contextual policy (a checkpoint path or a loaded policy) trained on the
            demonstrations' game; default: the shipped v2 policy.
        response: its response models, files or :class:`irl.response.ResponseModel`; default:
            the ones shipped beside ``policy`` (sampling and greedy), else one simulated here
            with ``design`` (a few minutes; save it with ``python -m irl.response`` to reuse).
        config: the estimator's settings (:class:`irl.amortised.AmortisedConfig`).
        users: the user ids to infer, in this order (default: every user of ``demos``).
        population_prior: fit the prior over the rationality levels to these players.
        design: how a missing response model is simulated (:class:`irl.response.DesignConfig`).
        ignore_coplayers: infer even when the demonstrations' co-players (who played the
            other units, schema v2) differ from the response models' (heuristic bots for
            the shipped ones); the Posterior's ``notes`` then say so.
        progress: show a progress bar while simulating.
        coplayers: ``"auto"``: when the demonstrations do not say who played the other
            units (a version-1 file, ``unknown`` in the lineup) and no ``response`` is given,
            infer the co-players' kind per player over the library beside the policy
            (:mod:`irl.coplayers`: heuristic bots, random bots, the policy at population
            weights); ``"model"``: assume the response models' co-players; ``"library"``:
            always the library.
        ensemble: response models of other policies trained the same way (other seeds), whose
            spread around this policy's widens the intervals of players who are not this
            policy; default: the members shipped beside the default policy
            (:func:`irl.ensemble.members_for`; none for other policies), ``()``: none.
        widen: which players the ensemble's spread widens: ``"unlike"`` those whose own
            actions the policy would not take (the action test, :mod:`irl.policy_fit`;
            its p-value is the Posterior's ``action_fit_p``), ``"all"`` every player,
            ``"none"`` no one (the players are still tested).
        from_actions: read the players who act like the policy from their own actions
            (:mod:`irl.action_read`: the likelihood of their actions under the policy, which
            needs no model of the co-players; column ``from_actions``); False: every player
            from their returns, as the paper does.

    Returns:
        The :class:`irl.amortised.Posterior`, one row per user with ``players`` their ids;
        its ``notes`` say what could not be checked (e.g. a version-1 file's co-players).

    Raises:
        ValueError: the policy, the demonstrations and the response models do not describe
            the same game, or the same co-players (naming both sides).
    """
    if widen not in WIDEN:
        raise ValueError(f"widen must be one of {WIDEN}, got {widen!r}")
    policy_path = None if isinstance(policy, ContextualPolicy) else policy
    policy, demos = load_inputs(policy, demos)
    library_beside = policy_path if policy_path is not None else (
        DEFAULT_POLICY if shipped_for(policy) == response_files(DEFAULT_POLICY) else None)
    config = config or AmortisedConfig()
    env = demos.metadata["env_config"]
    members = [m if isinstance(m, ResponseModel) else load_response(m, env_config=env) for m in
               (members_for(policy).values() if ensemble is None else ensemble)]  # fmt: skip
    if use_library(coplayers, demos, library_beside, bool(response) or design is not None):
        post = infer_unknown_coplayers(demos, policy, library_beside, config, users,
                                       population_prior)
        return read_ensemble(post, policy, demos, (), config, members, widen,
                             UNKNOWN_WORLD if members else None, from_actions)
    models = response_models(policy, demos.metadata["env_config"], response, policy_path,
                             design=design, progress=progress)
    notes = coplayer_notes(demos, models, ignore_coplayers)
    # The members' spread describes the models' world: not one the check was overridden for.
    blocked = OTHER_WORLD if overridden(notes) else None
    estimator = AmortisedEstimator(models, config,
                                   members if widen == "all" and not blocked else ())
    post = read_ensemble(estimator.infer_demos(demos, users, population_prior), policy, demos,
                         models, config, members, widen, blocked, from_actions)
    return replace(post, notes=(*notes, *post.notes))
