"""Unknown co-players: who played the other units, inferred per player as a nuisance level.

A version-1 file, or a log whose lineup says ``unknown``, does not tell a model of the world
who the player's teammates and opponents were, and the returns a w is read from depend on
them as much as on w. Instead of assuming heuristic bots, the co-players' kind becomes a
level of the amortised posterior, like the rationality levels: a small library of response
models of one policy in different worlds,

==================  ========================================================================
kind                the other five units
==================  ========================================================================
``bot:heuristic``   the paper's heuristic bots (the default models: sampling and greedy)
``bot:random``      bots acting uniformly at random
``population``      the policy itself at w drawn uniformly from the simplex (the mean field
                    of a population nobody knows: :func:`irl.match_play.build_match_response`)
==================  ========================================================================

is inferred jointly, every player's posterior over w is the mixture over the kinds, and
:func:`coplayer_probability` says how likely each kind is for each player. A player no kind
reproduces (``Posterior.misfit``: the best fit's p-value below 0.001) is flagged, not
forced onto the nearest one.

The library's models are shipped beside the default policy
(``<stem>.vs-random.response.npz``, ``<stem>.vs-population.response.npz``);
``python -m irl.coplayers --policy P`` simulates them for another policy (about 5 min).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from arena.cli import dataclass_parser, parse_dataclass
from arena.outputs import check_output_file
from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.amortised.surrogate import group_prior, group_shares
from irl.compat import env_factory_from_config
from irl.match_play import build_match_response
from irl.response import DesignConfig, ResponseModel, load_response
from irl.response.simulate import build_response, default_env_config
from irl.shipped import DEFAULT_POLICY, response_files
from irl.trajectories import Trajectories
from selfplay.bots import RandomBot
from selfplay.checkpoint import ContextualPolicy

__all__ = ["COPLAYER_MODES", "KINDS", "coplayer_library", "coplayer_probability",
           "infer_unknown_coplayers", "library_files", "library_note", "simulate_library",
           "unknown_coplayers", "use_library"]

KINDS = ("bot:heuristic", "bot:random", "population")
SUFFIX = {"bot:random": "vs-random", "population": "vs-population"}
"""File name part of each kind's model beside the policy (heuristic bots: the default's)."""
LIBRARY_DESIGN = DesignConfig(episodes=256, grid=21)
"""The design of the simulated kinds' models (the population's: 21 x 256 matches)."""
PathLike = str | os.PathLike
PROG = ("irl.coplayers", "crlirl-coplayers")


def library_files(policy_path: PathLike) -> dict[str, list[Path]]:
    """Each kind's model files beside ``policy_path``, the kinds whose files exist."""
    p = Path(policy_path)
    out = {"bot:heuristic": response_files(p)}
    for kind, part in SUFFIX.items():
        out[kind] = [f for f in [p.with_name(f"{p.stem}.{part}.response.npz")] if f.exists()]
    return {k: v for k, v in out.items() if v}


def tagged(model: ResponseModel, kind: str) -> ResponseModel:
    """``model`` as the level of co-players ``kind`` (its level name gains ``@kind``)."""
    if kind not in KINDS:
        raise ValueError(f"co-player kind {kind!r}: expected one of {KINDS}")
    return replace(model, info={**model.info, "coplayers_kind": kind})


def coplayer_library(policy: Any, env_config: dict[str, Any],
                     policy_path: PathLike = DEFAULT_POLICY) -> list[ResponseModel]:
    """The library's models, tagged by kind and checked against ``policy`` and the game;
    FileNotFoundError names the kinds without a model beside ``policy_path``."""
    files = library_files(policy_path)
    missing = [k for k in KINDS if k not in files]
    if missing:
        raise FileNotFoundError(f"no co-player model of {missing} beside {policy_path}: "
                                f"simulate them with python -m irl.coplayers --policy "
                                f"{policy_path}")  # fmt: skip
    return [tagged(load_response(f, policy, env_config), kind)
            for kind in KINDS for f in files[kind]]  # fmt: skip


COPLAYER_MODES = ("auto", "model", "library")


def unknown_coplayers(demos: Trajectories) -> bool:
    """The demonstrations do not say who played the other units of some episode: a
    version-1 file, or a lineup with ``unknown`` co-players."""
    if not demos.has_lineup:
        return True
    others = demos.lineup != np.char.add("player:", demos.users.astype(str))[:, None]
    return bool(np.any((demos.lineup == "unknown") & others))


def use_library(mode: str, demos: Trajectories, policy_path: PathLike | None,
                response_given: bool) -> bool:
    """Whether to infer with the co-player library: ``"library"`` always (refused beside
    response models of one's own), ``"model"`` never, ``"auto"`` when the demonstrations do
    not say who the co-players were and the library lies beside the policy."""
    if mode not in COPLAYER_MODES:
        raise ValueError(f"coplayers: expected one of {COPLAYER_MODES}, got {mode!r}")
    if mode == "model":
        return False
    if mode == "library":
        if response_given:
            raise ValueError("coplayers='library' infers with the library's own response "
                             "models: give no response models with it")
        if policy_path is None:
            raise ValueError("coplayers='library' needs the policy's file, beside which the "
                             "library lies")
        return True
    return (not response_given and policy_path is not None and unknown_coplayers(demos)
            and set(library_files(policy_path)) == set(KINDS))


def level_kind(name: str) -> str:
    """The co-player kind of a level name (``"sampled@bot:random"`` -> ``"bot:random"``;
    empty for a level of no library)."""
    return name.partition("@")[2].partition("#")[0]


def kind_prior(levels: Sequence[str]) -> np.ndarray:
    """(R,) one equal share per co-player kind, split between its rationality levels."""
    return group_prior([level_kind(name) for name in levels])


def coplayer_probability(post: Posterior) -> dict[str, np.ndarray]:
    """(P,) per kind: each player's posterior probability that the other units were that
    kind (the levels of one kind summed over their rationality)."""
    kinds = [level_kind(name) for name in post.levels]
    if not all(kinds):
        raise ValueError(f"the posterior's levels {post.levels} are no co-player library's")
    return group_shares(post.rationality, kinds)


def infer_unknown_coplayers(demos: Trajectories, policy: Any, policy_path: PathLike,
                            config: AmortisedConfig | None = None,
                            users: Sequence[int] | None = None,
                            population_prior: bool = False) -> Posterior:
    """Every player's posterior over w with the kind of their co-players a nuisance level
    (module docstring), from the library beside ``policy_path`` (``policy`` loaded, the
    demonstrations checked against it: :func:`irl.players.load_inputs`; the front door is
    ``irl.infer_weights(demos, coplayers="library")``). The notes say how many players each
    kind explains best and how many no kind fits; ``population_prior`` fits the prior over
    the levels (kinds and rationality) to these players first, instead of one share per
    kind."""
    models = coplayer_library(policy, demos.metadata["env_config"], policy_path)
    estimator = AmortisedEstimator(models, config or AmortisedConfig())
    ids, stats = estimator.demo_stats(demos, users)
    prior = (estimator.fit_level_prior(stats) if population_prior
             else kind_prior(estimator.levels))  # fmt: skip
    post = replace(estimator.infer(stats, prior), players=ids)
    return replace(post, notes=(*post.notes, library_note(post)))


def library_note(post: Posterior) -> str:
    """What a posterior of the co-player library found, for its notes."""
    prob = coplayer_probability(post)
    best = np.array(list(prob))[np.argmax(np.stack(list(prob.values()), axis=1), axis=1)]
    counts = ", ".join(f"{k} {int((best == k).sum())}" for k in prob)
    misfit = 0 if post.misfit is None else int(post.misfit.sum())
    return (f"co-players unknown: inferred per player over {list(prob)} (most likely: "
            f"{counts}); {misfit} players fit no kind (p < {post.misfit_alpha:g})")


def simulate_library(policy_path: PathLike, design: DesignConfig = LIBRARY_DESIGN,
                     progress: bool = True) -> list[Path]:
    """Simulate and save the models of the kinds other than heuristic bots beside the
    policy: random bots (:func:`irl.response.simulate.build_response`) and the population
    at uniform w (:func:`irl.match_play.build_match_response`), each written atomically."""
    policy = ContextualPolicy.load(policy_path)
    factory = env_factory_from_config(default_env_config(policy))
    if factory(1).agents_per_slot != 6:
        raise ValueError(f"{policy_path}: a co-player library needs the arena's six units")
    p = Path(policy_path)
    for part in SUFFIX.values():  # every file's place, before any simulation
        check_output_file(p.with_name(f"{p.stem}.{part}.response.npz"), "--policy's folder")
    out = []
    for kind, part in SUFFIX.items():
        if kind == "bot:random":
            model = build_response(policy, factory, design, RandomBot(), progress=progress)
        else:
            model = build_match_response(policy, factory, design, None, seed=design.seed,
                                         progress=progress, label="population")
        out.append(model.save(p.with_name(f"{p.stem}.{part}.response.npz")))
    return out


@dataclass(frozen=True)
class LibraryOptions:
    """What ``python -m irl.coplayers`` simulates."""

    policy: str = str(DEFAULT_POLICY)
    """Contextual policy checkpoint (arena); its library is written beside it."""
    episodes: int = LIBRARY_DESIGN.episodes
    """Episodes at every design point."""
    grid: int = LIBRARY_DESIGN.grid
    """Design points (w_0 evenly spaced for K = 2)."""
    seed: int = 0
    """Root seed of the designs."""
    no_progress: bool = False
    """Hide the progress bars."""

    def __post_init__(self) -> None:
        if not Path(self.policy).is_file():
            raise ValueError(f"--policy {self.policy}: no such checkpoint")
        if self.episodes < 2 or self.grid < 2:
            raise ValueError(f"--episodes and --grid: expected >= 2, got {self.episodes}, "
                             f"{self.grid}")


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    parser = dataclass_parser(LibraryOptions, PROG, __doc__)
    opts = parse_dataclass(parser, LibraryOptions, argv)
    torch.set_num_threads(1)  # small batches: one thread is faster on a shared CPU
    design = replace(LIBRARY_DESIGN, episodes=opts.episodes, grid=opts.grid, seed=opts.seed)
    try:
        paths = simulate_library(opts.policy, design, progress=not opts.no_progress)
    except ValueError as exc:  # the policy's game or the files' place, before simulating
        parser.error(str(exc))
    for path in paths:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
