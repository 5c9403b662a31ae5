"""The configuration of one self-play training run, and its command line.

:class:`TrainConfig`'s defaults are the recommended recipe (``RECOMMENDED``), the one the
shipped policy ``irl/data/derk_policy_v2.pt`` was trained with, so ``crlirl-train --out DIR``
trains it; ``PAPER_RECIPE`` holds the paper's settings. :func:`to_args` writes a config back
as the arguments of ``python -m selfplay.train``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from arena import ArenaConfig
from arena.cli import parse_overrides, positive_int
from arena.config import PRESETS as ARENA_PRESETS
from arena.outputs import check_output_dir
from selfplay.context import CONTEXTS
from selfplay.ppo_config import PRESETS, PPOConfig
from selfplay.schedule import MODES


def chosen_arena(arena: str, subrewards: tuple[str, ...] | None, owner: str) -> ArenaConfig:
    """The arena preset ``arena`` with ``subrewards`` (None: the preset's own)."""
    base = ARENA_PRESETS[arena]
    if subrewards is None:
        return base
    try:
        return base.replace(subrewards=subrewards)
    except ValueError as exc:
        raise ValueError(f"{owner}.subrewards: {exc}") from None


def check_arena_choice(config: Any, owner: str) -> None:
    """Validate a frozen run config's ``arena``, ``context`` and ``subrewards`` (made a
    tuple; None when it names the preset's own), so unknown names fail before any work,
    naming the known ones."""
    if config.arena not in ARENA_PRESETS:
        raise ValueError(f"{owner}.arena: expected one of {sorted(ARENA_PRESETS)}, "
                         f"got {config.arena!r}")
    if config.context not in CONTEXTS:
        raise ValueError(f"{owner}.context: expected one of {list(CONTEXTS)}, "
                         f"got {config.context!r}")
    if config.subrewards is not None:
        object.__setattr__(config, "subrewards", tuple(config.subrewards))
    chosen_arena(config.arena, config.subrewards, owner)
    if config.subrewards == ARENA_PRESETS[config.arena].subrewards:
        # Naming the preset's own sub-rewards is the same run as naming none: store one form.
        object.__setattr__(config, "subrewards", None)


RECOMMENDED_PPO: tuple[str, ...] = ("episodes_per_update=1", "norm_adv_per_context=true")
"""The recommended PPO overrides of the derk preset (one episode per update, advantages
normalised per context archetype)."""


@dataclass(frozen=True)
class TrainConfig:
    """One self-play training run."""

    out: str
    """Run folder (created if missing)."""
    preset: str = "derk"
    """PPO hyperparameters of Table 1: derk or nav5d (the --ppo overrides apply on top)."""
    arena: str = "default"
    """Arena preset (arena.config.PRESETS): default (the shipped policy's game, sub-rewards
    damage_to_units,hp_healed; derk_events is the same), paper (the paper's literal dmg,heal),
    paper_fixed, pistol, events."""
    subrewards: tuple[str, ...] | None = None
    """Sub-rewards phi the policy learns and w weighs, names from arena.config.ALL_SUBREWARDS,
    e.g. dmg_fixed,heal_fixed (default: the arena preset's; the default game's
    damage_to_units,hp_healed, the paper's dmg,heal)."""
    context: str = "one_hot"
    """How each episode draws w: one_hot (the paper's Dirichlet alpha -> 0), dirichlet
    (Dirichlet(1), uniform on the simplex), mix (half one-hot, half Dirichlet(1)) or grid
    (evenly spaced w: 11 points for K = 2, every 0.1 step of the simplex for K > 2)."""
    total_steps: int | None = 2_000_000
    """Learner transitions to train for (none: the preset's N_total, Table 1's 500,000 for
    derk)."""
    seed: int = 0
    """Seed of everything: arenas, network initialisation, contexts, action sampling."""
    resume: bool = False
    """Continue from OUT/checkpoint.pt if it exists (bit-identical to an uninterrupted run)."""
    mode: str = "shared"
    """shared: all six units learn one network; frozen: one learner per arena against a
    frozen copy (the paper); pool: against past snapshots."""
    refresh_every: int = 20
    """Updates between copies of the learner into the frozen bots (paper: 20)."""
    arenas: int | None = None
    """Arenas stepped together (default: the preset's N_arenas)."""
    hidden: tuple[int, ...] | None = None
    """Hidden layer widths, e.g. 128,128 (default: the preset's)."""
    ppo: tuple[str, ...] = RECOMMENDED_PPO
    """PPOConfig fields to override as KEY=VALUE on the preset, applied in order (a later KEY
    wins); default: the recommended episodes_per_update=1 norm_adv_per_context=true. Here a
    tuple replaces the default (() for the plain preset); on the command line --ppo KEY=VALUE
    adds to it, and --ppo alone clears it (the plain preset, as in the paper)."""
    checkpoint_every: int = 5
    """Updates between atomic checkpoints."""
    eval_every: int = 5
    """Updates between win-rate checks against heuristic bots (0: never)."""
    eval_episodes: int = 64
    """Episodes per w_dmg in the final evaluation."""
    record_every: int = 0
    """Updates between rerun recordings of the learner into OUT/replays (0: off)."""
    threads: int = 2
    """Torch threads (2: a 2-core machine's cores, 1.16x one thread's agent steps/s here;
    1 where the cores are busy with other work). A run is reproducible at its own thread
    count: the float rounding depends on it."""
    quiet: bool = False
    """No progress bar or table."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"TrainConfig.preset: expected one of {sorted(PRESETS)}, "
                             f"got {self.preset!r}")
        check_arena_choice(self, "TrainConfig")
        if self.mode not in MODES:
            raise ValueError(f"TrainConfig.mode: expected one of {list(MODES)}, got {self.mode!r}")
        for name in ("refresh_every", "checkpoint_every", "eval_episodes", "threads"):
            positive_int("TrainConfig", name, getattr(self, name))
        for name in ("total_steps", "arenas"):
            if getattr(self, name) is not None:
                positive_int("TrainConfig", name, getattr(self, name))
        for name in ("eval_every", "record_every", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"--{name.replace('_', '-')}: expected an integer >= 0"
                                 f"{' (0: never)' if name != 'seed' else ''}, got {value!r}")
        if self.hidden is not None:
            object.__setattr__(self, "hidden", tuple(self.hidden))
            if not self.hidden or any(isinstance(h, bool) or h < 1 for h in self.hidden):
                raise ValueError(f"--hidden: expected positive layer widths, e.g. 128,128, "
                                 f"got {self.hidden!r}")
        object.__setattr__(self, "ppo", tuple(self.ppo))
        self.ppo_config()  # unknown or mistyped overrides fail here, before any work

    def check_output(self) -> None:
        """Raise ValueError unless ``out`` can hold the run: not a file, its parent creatable
        and writable (checked before anything is built or trained)."""
        check_output_dir(self.out)

    def arena_config(self) -> ArenaConfig:
        """The arena the policy trains in: the preset with this run's sub-rewards."""
        return chosen_arena(self.arena, self.subrewards, "TrainConfig")

    def ppo_config(self) -> PPOConfig:
        """The preset with this run's changes applied."""
        changes: dict[str, Any] = {"preset": self.preset}
        if self.total_steps is not None:
            changes["total_steps"] = self.total_steps
        if self.arenas is not None:
            changes["num_arenas"] = self.arenas
        if self.hidden is not None:
            changes["hidden_sizes"] = tuple(self.hidden)
        changes.update(parse_overrides(PPOConfig, self.ppo, option="--ppo"))
        return dataclasses.replace(PRESETS[self.preset], **changes)


# The settings the shipped policy (irl/data/derk_policy_v2.pt) comes from, chosen for
# identifiability on validation seeds (docs/training.md): the Derk
# event pair, 2M learner steps. TrainConfig's defaults are these, so the plain command line
# trains this recipe. The first shipped policy is this recipe on the paper's pair at 10M
# (arena="paper", total_steps=10_000_000); PAPER_RECIPE is the paper's own set-up.
RECOMMENDED: dict[str, Any] = {
    "arena": "default", "mode": "shared", "total_steps": 2_000_000,
    "subrewards": ("damage_to_units", "hp_healed"), "ppo": RECOMMENDED_PPO,
}
PAPER_RECIPE: dict[str, Any] = {
    "arena": "paper", "mode": "frozen", "total_steps": None, "ppo": (),
}
"""The paper's settings (Section 4.2.2, Table 1's derk column): the literal (dmg, heal), one
learner per arena against a frozen copy, the preset's N_total, no PPO overrides."""


def command_line(config: TrainConfig) -> str:
    """The ``python -m selfplay.train`` command that runs ``config``."""
    return " ".join(["python -m selfplay.train", *to_args(config)])


def to_args(config: TrainConfig) -> list[str]:
    """Command-line arguments of ``python -m selfplay.train`` for ``config``."""
    out: list[str] = []
    for f in dataclasses.fields(TrainConfig):
        value = getattr(config, f.name)
        if value == f.default:
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag)
        elif f.name == "ppo":
            out += [flag, *ppo_args(config)]
        elif isinstance(value, tuple):
            out += [flag, ",".join(str(v) for v in value)]
        else:
            out += [flag, str(value)]
    return out


def ppo_from_cli(items: list[str] | None) -> tuple[str, ...]:
    """The ``ppo`` field from the command line's ``--ppo``: not given, the default; given
    with no items, none; given with items, the default's followed by them (a later KEY
    wins), so ``--ppo num_epochs=10`` changes one value of the recipe."""
    if items is None:
        return RECOMMENDED_PPO
    if not items:
        return ()
    return (*RECOMMENDED_PPO, *items)


def ppo_args(config: TrainConfig) -> list[str]:
    """The items of ``--ppo`` that give ``config.ppo``'s values under :func:`ppo_from_cli`
    (what the default sets and ``config.ppo`` does not is set back to the preset's)."""
    items, n = list(config.ppo), len(RECOMMENDED_PPO)
    if not items or tuple(items[:n]) == RECOMMENDED_PPO:
        return items[n:]
    given = parse_overrides(PPOConfig, items, option="--ppo")
    preset = PRESETS[config.preset]
    resets = [f"{key}={_cli_value(getattr(preset, key))}"
              for key in parse_overrides(PPOConfig, RECOMMENDED_PPO) if key not in given]
    return [*resets, *items]


def _cli_value(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)
