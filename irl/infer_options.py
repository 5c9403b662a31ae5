"""The options of ``python -m irl.infer``, declared once as a frozen dataclass.

Every field is one command-line option (:func:`arena.cli.add_dataclass_arguments`; its
docstring is the option's help). The estimators' own settings reach the command line whole:
``--amortised KEY=VALUE`` sets any :class:`irl.amortised.AmortisedConfig` field, ``--design
KEY=VALUE`` any :class:`irl.response.DesignConfig` field of a response model simulated here,
``--irl KEY=VALUE`` any :class:`irl.gradient.IRLConfig` field. The older one-setting flags
(``--level``, ``--response-episodes``, ``--response-grid``, ``--iterations``, ``--lr``,
``--n-sim``, ``--init``) stay as shorthands for one release.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from arena.cli import option, parse_overrides, positive_int
from irl.amortised import AmortisedConfig
from irl.ensemble import WIDEN, members_for
from irl.gradient import PRESETS, IRLConfig
from irl.response import DesignConfig
from irl.response.design import MAX_DESIGN_POINTS, default_grid, design_size, finest_grid
from irl.shipped import DEFAULT_POLICY, response_files
from selfplay.bots import BOTS
from selfplay.checkpoint import ContextualPolicy

__all__ = ["INFER_OUTPUTS", "InferOptions", "check_design", "check_unit"]

INFER_OUTPUTS = ("recovered_weights.csv", "recovered_weights.json", "intervals.png",
                 "convergence_user_*.png", "response_model*.npz", "report.html")
"""The files ``irl.infer`` writes into --out (the names that mark an older run's folder)."""


def check_design(design: DesignConfig, k: int, option: str = "--design") -> None:
    """Raise ValueError unless ``design`` can be simulated and fitted for K = ``k``
    sub-rewards: at most :data:`irl.response.design.MAX_DESIGN_POINTS` points, and no more
    terms in its polynomial of total degree ``degree`` than points (checked before anything
    is simulated)."""
    points = design_size(k, design.grid)
    if points > MAX_DESIGN_POINTS:
        fit = finest_grid(k)
        raise ValueError(f"{option}: grid {design.grid} gives {points:,} design points for K = "
                         f"{k} sub-rewards ({points * design.episodes:,} episodes); expected at "
                         f"most {MAX_DESIGN_POINTS:,} points: grid <= {fit} "
                         f"({design_size(k, fit):,} points)")
    terms = math.comb(design.degree + k - 1, k - 1)  # monomials of degree <= d in K-1 vars
    if terms > points:
        least = next(g for g in range(design.grid, design.grid + 10 * terms)
                     if math.comb(g - 1 + k - 1, k - 1) >= terms)
        raise ValueError(f"{option}: grid {design.grid} gives {points} design points for "
                         f"K = {k} sub-rewards, but degree {design.degree} needs at least "
                         f"{terms}; expected grid >= {least} or a lower degree")


def check_unit(unit: int, units: tuple[str, ...], option: str = "--learner-unit") -> None:
    """Raise ValueError unless ``unit`` indexes one of the env's ``units``."""
    if isinstance(unit, bool) or not 0 <= unit < len(units):
        span = "0" if len(units) == 1 else f"0-{len(units) - 1}"
        raise ValueError(f"{option} {unit}: expected {span} (this env's units: "
                         f"{', '.join(units)})")

_GRADIENT_SHORTHANDS = ("iterations", "lr", "n_sim", "init")


@dataclass(frozen=True)
class InferOptions:
    """One run of ``python -m irl.infer``."""

    demos: str
    """Demonstrations file (.npz, format in irl/demos.py): the players' episodes."""
    out: str
    """Folder for the results (created)."""
    policy: str = str(DEFAULT_POLICY)
    """Contextual policy checkpoint (selfplay.checkpoint.save_policy) trained on the same game
    as the demos; default: the shipped policy, irl/data/derk_policy_v2.pt."""
    method: str | None = field(default=None, metadata=option(choices=("amortised", "gradient")))
    """amortised (the default: posteriors from the response models, with intervals; more
    accurate on every population measured) or gradient (the paper's population IRL,
    simulating per player; chosen by default when --preset, --irl or a gradient shorthand
    is given)."""
    response: tuple[str, ...] = field(default=(), metadata=option(nargs="+", metavar="FILE"))
    """Amortised: response model file(s) of this policy and env (python -m irl.response; one
    per rationality level, e.g. a sampling and a --deterministic one; with two or more
    --epsilon rates each player's rate is read continuously between them and reported as
    epsilon with its interval). Default: the models shipped beside the policy
    (<stem>.response.npz, <stem>.greedy.response.npz), else (or with --design, a
    --response-* shorthand or --greedy-level) one simulated here and saved to OUT."""
    greedy_level: bool = False
    """Amortised, no response model given or shipped: also simulate the policy acting
    greedily and infer each player's rationality level (sampling or greedy) jointly with w."""
    population_prior: bool = False
    """Amortised, several levels: fit the prior over the rationality levels to these players
    (empirical Bayes; written as level_prior in the summary) instead of one share per kind of
    player."""
    ensemble: tuple[str, ...] = field(default=(), metadata=option(nargs="+", metavar="FILE"))
    """Amortised: response models of other policies trained the same way (other seeds); their
    spread around this policy widens the intervals of the players --widen names. Default:
    the two shipped beside the default policy (irl/data/derk_policy_v2_seed1, _seed2), none
    for other policies. With --match-model the spread is of the mean returns, against this
    policy's shipped sampling model or the one --response names."""
    widen: str = field(default="unlike", metadata=option(choices=WIDEN))
    """Amortised: whom the ensemble's spread widens. unlike: the players whose own actions
    this policy would not take (the action test of irl.policy_fit, column unlike_policy),
    by the spread times irl.ensemble.UNLIKE_SCALE, as a policy the ensemble has not seen may
    lie that far; the policy's own players keep their intervals. all: every player, by the
    spread as measured. none: no one (the players are still tested)."""
    returns_only: bool = False
    """Amortised: read every player's w from their returns alone, as the paper does. By
    default the players whose own actions the policy explains (the action test, two-sided,
    at their estimate) are read from their actions (irl.action_read, column from_actions),
    which needs no model of the co-players and pins w several times closer."""
    refine: int = 0
    """Amortised: then run this many gradient-IRL iterations (the --preset's other settings)
    from every player's posterior mean; w becomes the refined one, the intervals stay the
    amortised posterior's (0: no refinement)."""
    amortised: tuple[str, ...] = field(default=(), metadata=option(nargs="*",
                                                                   metavar="KEY=VALUE"))
    """AmortisedConfig fields to override, e.g. --amortised level=0.8 covariance=pooled (the
    fields are listed below)."""
    level: float | None = None
    """Amortised: credible level of the intervals (default 0.9); shorthand for --amortised
    level=X."""
    design: tuple[str, ...] = field(default=(), metadata=option(nargs="*", metavar="KEY=VALUE"))
    """DesignConfig fields of a response model simulated here, e.g. --design episodes=256
    grid=21 (default: DesignConfig's 256 episodes x 41 points for K = 2 sub-rewards; for
    K > 2 the simplex lattice of 21 per axis, 231 points for K = 3, or the finest of at most
    2,000 points, the MO experiments' design; seed and learner unit are --seed's and
    --learner-unit's)."""
    response_episodes: int | None = None
    """Amortised: episodes per design point of a response model simulated here; shorthand
    for --design episodes=N."""
    response_grid: int | None = None
    """Amortised: design points per axis of a response model simulated here; shorthand for
    --design grid=N."""
    preset: str | None = field(default=None, metadata=option(choices=tuple(sorted(PRESETS))))
    """Gradient: Table 2's hyperparameters to start from (default: derk)."""
    irl: tuple[str, ...] = field(default=(), metadata=option(nargs="*", metavar="KEY=VALUE"))
    """Gradient: IRLConfig fields to override after the preset, e.g. --irl iterations=80
    average_last=10."""
    iterations: int | None = None
    """Gradient: IRL iterations I; shorthand for --irl iterations=N."""
    lr: float | None = None
    """Gradient: Adam learning rate on nu; shorthand for --irl lr=X."""
    n_sim: int | None = None
    """Gradient: episodes simulated per user per iteration; shorthand for --irl n_sim=N."""
    init: str | None = field(default=None, metadata=option(choices=("random", "uniform")))
    """Gradient: initial weights, random nu (the paper) or uniform w; shorthand for --irl
    init=X."""
    seed: int = 0
    """Root seed; per-user seeds derive from (seed, user id), so any --users subset gives the
    same per-user result."""
    bot: str = field(default="heuristic", metadata=option(choices=tuple(sorted(BOTS))))
    """Policy of the units the player does not control (arena only; the paper's IRL uses the
    heuristic bot)."""
    learner_unit: int = 0
    """Arena unit (0-5) the player is simulated on (0 = home_0)."""
    overwrite: bool = False
    """Replace the results already in --out, whole (without it such a folder is refused;
    a new or empty folder needs no flag)."""
    match_model: bool = False
    """The demonstrations are a match log whose other units are players of the population
    (schema 2 lineups; a mixed log may have one kind of bot in some seats): infer with the
    population itself as the other units
    (irl.match_model, a fixed point that simulates its own models, about 2-4 min) instead of
    response models of bots; --design sets its designs, --amortised its estimator. With
    --method gradient: Algorithm 2 with every co-player at their current estimate
    (irl.match_gradient)."""
    coplayers: str = field(default="auto", metadata=option(
        choices=("auto", "model", "library")))  # fmt: skip
    """Amortised: who played the other units, where the demonstrations do not say (a
    version-1 file, ``unknown`` in the lineup). auto: then infer it per player over the
    co-player library beside the policy (irl.coplayers: heuristic bots, random bots, the
    policy at population weights; its probability per player in the p_* columns); model:
    assume the response models' co-players; library: always the library."""
    ignore_coplayers: bool = False
    """Infer even when the demonstrations say the other units of the players' matches were
    played by others than the model assumes (e.g. players, or another bot, where the model
    simulated heuristic bots); the results then say so. Without it such demonstrations are
    refused, naming both sides."""
    users: tuple[int, ...] = field(default=(), metadata=option(nargs="*", metavar="ID"))
    """Solve only these user ids (a shard; default: every user of the demos)."""
    shard_size: int | None = None
    """Gradient: users per batched rollout (bounds memory)."""
    plots: int = 20
    """Gradient: convergence PNGs for the first N users (0: none)."""
    smooth: int = 1
    """Moving-average window of the convergence plots (the paper uses 50 for 1200
    iterations)."""
    threads: int = 1
    """Torch CPU threads (1: the policy's batches are small, and more threads mostly wait on
    each other, many times slower on a busy machine)."""
    no_progress: bool = False
    """Hide the progress bar."""
    ray: str | None = field(default=None, metadata=option(nargs="?", const="local",
                                                          metavar="ADDRESS"))
    """Run on Ray (pip install 'crlirl[ray]'): gradient IRL's user shards, the response
    model's design points and the amortised per-player inference as Ray tasks, the same
    results as without; ADDRESS is a cluster (auto, HOST:6379), none starts a local Ray."""
    ray_shards: int | None = None
    """With --ray: shards (default: one per CPU of the Ray cluster)."""

    def ensemble_files(self, policy: ContextualPolicy) -> list[str]:
        """The ensemble's response models: --ensemble's, else the members shipped beside
        the policy (the default policy's; none for others); none with --widen none."""
        if self.widen == "none":
            return []
        return list(self.ensemble) or [str(p) for p in members_for(policy).values()]

    def __post_init__(self) -> None:
        if self.match_model and ((self.response and not self.ensemble) or self.refine
                                 or self.ray or self.shard_size or len(self.response) > 1):
            raise ValueError("--match-model simulates the population itself (amortised, or "
                             "gradient IRL with --method gradient): it takes no --refine, "
                             "--ray or --shard-size, and --response only as the one model of "
                             "this policy that --ensemble's spread is measured against")
        if self.match_model and self.ensemble and self.chosen_method() == "gradient":
            raise ValueError("--match-model --ensemble widens the amortised intervals; gradient "
                             "IRL (--method gradient) has none to widen: drop --ensemble")
        for name in ("threads", "smooth"):
            positive_int("InferOptions", name, getattr(self, name))
        for name in ("shard_size", "ray_shards", "response_episodes", "response_grid"):
            if getattr(self, name) is not None:
                positive_int("InferOptions", name, getattr(self, name))
        for name in ("refine", "plots", "learner_unit"):
            if isinstance(getattr(self, name), bool) or getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got "
                                 f"{getattr(self, name)!r}")
        if len(set(self.users)) != len(self.users):
            twice = sorted({u for u in self.users if self.users.count(u) > 1})
            raise ValueError(f"--users lists {twice} more than once; expected each id once")
        if self.coplayers == "library" and (self.response or self.match_model
                                            or self.design_given()):
            raise ValueError("--coplayers library infers with the library's own response "
                             "models: expected no --response, --design or --match-model")
        if self.refine and self.chosen_method() != "amortised":
            raise ValueError("--refine refines the amortised posterior means; expected "
                             "--method amortised with it")
        # Every estimator setting is checked now, before any file is read.
        self.amortised_config()
        self.design_config()
        self.irl_config()

    def design_given(self) -> bool:
        """Whether the user asked for a response model of their own design (--design, the
        --response-* shorthands, --greedy-level): it is then simulated even where models lie
        beside the policy."""
        return not self.response and bool(self.design or self.response_episodes is not None
                                           or self.response_grid is not None
                                           or self.greedy_level)  # fmt: skip

    def simulates_response(self) -> bool:
        """Whether the response models are simulated here: none given, and a design of one's
        own asked for or none shipped beside the policy."""
        return not self.response and (self.design_given() or not response_files(self.policy))

    def chosen_method(self) -> str:
        """--method, else gradient when a gradient-IRL option was given, else amortised."""
        if self.method:
            return self.method
        given = [self.preset, self.irl or None, *(getattr(self, n) for n in _GRADIENT_SHORTHANDS)]
        return "gradient" if any(v is not None for v in given) else "amortised"

    def amortised_config(self) -> AmortisedConfig:
        changes: dict[str, Any] = {} if self.level is None else {"level": self.level}
        changes |= parse_overrides(AmortisedConfig, self.amortised, option="--amortised")
        return _built(AmortisedConfig, changes, "--amortised")

    def design_config(self, k: int = 2) -> DesignConfig:
        """The design of a response model simulated here for K = ``k`` sub-rewards: where
        no grid is given, :func:`irl.response.design.default_grid`."""
        changes: dict[str, Any] = {"seed": self.seed, "learner_unit": self.learner_unit,
                                   "grid": default_grid(k)}
        changes |= {name: value for name, value in (("episodes", self.response_episodes),
                                                    ("grid", self.response_grid))
                    if value is not None}
        changes |= parse_overrides(DesignConfig, self.design, option="--design")
        return _built(DesignConfig, changes, "--design")

    def irl_config(self) -> IRLConfig:
        changes = {n: getattr(self, n) for n in _GRADIENT_SHORTHANDS
                   if getattr(self, n) is not None}
        changes |= parse_overrides(IRLConfig, self.irl, option="--irl")
        try:
            return dataclasses.replace(PRESETS[self.preset or "derk"], **changes)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--irl: {exc}") from None


def _built(cls: type, changes: dict[str, Any], option_name: str) -> Any:
    try:
        return cls(**changes)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{option_name}: {exc}") from None
