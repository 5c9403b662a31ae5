"""Which game a trained policy plays, read from the policy itself.

A policy trained by :mod:`selfplay` carries a ``metadata`` dict holding the arena it was
trained in (``arena_config``, an :meth:`ArenaConfig.to_dict`) and the names of its sub-rewards
(``subreward_names``). The arena reads them duck-typed, so it needs no import of the
packages that train: any object with such a ``metadata`` dict (or a ``subreward_names``
attribute), or a bound method of one (``policy.act``), says which game it plays; a plain
callable says nothing and plays whatever game it is given.
"""

from __future__ import annotations

from typing import Any

from arena.config import DEFAULT, PAPER, ArenaConfig


def _owner(policy: Any) -> Any:
    """The object that carries the metadata: the policy, or the owner of a bound method."""
    if isinstance(getattr(policy, "metadata", None), dict) or \
            getattr(policy, "subreward_names", None) is not None:
        return policy
    return getattr(policy, "__self__", policy)


def policy_subrewards(policy: Any) -> tuple[str, ...] | None:
    """The sub-rewards ``policy`` was trained on (``policy.subreward_names`` or
    ``policy.metadata["subreward_names"]``); None when it does not say."""
    owner = _owner(policy)
    names = getattr(owner, "subreward_names", None)
    meta = getattr(owner, "metadata", None)
    if names is None and isinstance(meta, dict):
        names = meta.get("subreward_names")
    return None if names is None else tuple(names)


def policy_config(policy: Any) -> ArenaConfig | None:
    """The arena ``policy`` was trained in: its metadata's ``arena_config`` with its
    ``subreward_names``; the paper's for metadata that stores neither (checkpoints written
    before either was stored were all trained in it); None for an object without metadata.

    Raises ValueError when the stored names are not sub-rewards of the arena."""
    owner = _owner(policy)
    meta = getattr(owner, "metadata", None)
    names = policy_subrewards(owner)
    if not isinstance(meta, dict):
        return None if names is None else _with_names(DEFAULT, names)
    stored = meta.get("arena_config")
    config = ArenaConfig.from_dict(stored) if stored else PAPER
    return config if names is None else _with_names(config, names)


def _with_names(config: ArenaConfig, names: tuple[str, ...]) -> ArenaConfig:
    if names == config.subrewards:
        return config
    try:
        return config.replace(subrewards=names)
    except ValueError:
        raise ValueError(f"policy subreward_names {list(names)} are not sub-rewards of the "
                         f"arena (arena.config.ALL_SUBREWARDS)") from None


def check_policy_subrewards(policy: Any, subrewards: tuple[str, ...], what: str,
                            hint: str = "build the env from the policy "
                                        "(arena.parallel_env(policy=...))") -> None:
    """Raise ValueError, naming both lists, if ``policy`` says it was trained on sub-rewards
    other than ``subrewards``: its w would weigh something else. Silent when it does not
    say (a plain callable)."""
    trained = policy_subrewards(policy)
    if trained is not None and trained != tuple(subrewards):
        raise ValueError(f"{what}: the policy was trained on sub-rewards {list(trained)}, this "
                         f"arena computes {list(subrewards)}: {hint}")


def config_for(config: ArenaConfig | None, overrides: dict[str, Any],
               policy: Any = None) -> ArenaConfig:
    """The arena of an env: ``config`` (default: the default game) or, with ``policy``, the
    arena the policy was trained in; then the keyword ``overrides`` of its fields.

    With both ``config`` and ``policy``, they must be the same arena; overrides may change
    any field but the sub-rewards the policy was trained on. An unknown key, a policy that
    does not say its arena, and every disagreement raise ValueError naming what differs."""
    if policy is None:
        base = config or DEFAULT
    else:
        trained = policy_config(policy)
        if trained is None:
            raise ValueError(f"policy: expected a trained policy whose metadata names its arena "
                             f"(arena_config, subreward_names), as selfplay.checkpoint."
                             f"ContextualPolicy has; got {type(policy).__name__}")
        if config is not None and config != trained:
            given, want = config.to_dict(), trained.to_dict()
            diff = "; ".join(f"{k}: config {given[k]!r}, policy {want[k]!r}"
                             for k in want if given[k] != want[k])
            raise ValueError(f"config and policy disagree ({diff}): pass the policy alone, "
                             f"with keyword overrides for the fields to change")
        base = trained
    out = base.replace(**overrides) if overrides else base
    if policy is not None:
        check_policy_subrewards(policy, out.subrewards, "subrewards override",
                                "keep the policy's sub-rewards")
    return out


def arena_for(policies: list[Any], config: ArenaConfig | None = None) -> ArenaConfig:
    """The arena for ``policies`` playing together: ``config``, which every policy that names
    its sub-rewards must have been trained on; or, if None, the one arena the policies that
    name theirs were trained in (the default game when none does). ValueError otherwise."""
    if config is not None:
        for policy in policies:
            check_policy_subrewards(policy, config.subrewards, "policy")
        return config
    found: list[ArenaConfig] = []
    for policy in policies:
        trained = policy_config(policy)
        if trained is not None and trained not in found:
            found.append(trained)
    if len(found) > 1:
        raise ValueError(f"the policies were trained in different arenas (sub-rewards "
                         f"{[list(c.subrewards) for c in found]}): pass the config to play")
    return found[0] if found else DEFAULT
