"""Where the contextual policies that ship with the package lie, with their cards and
response models."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
SHIPPED_POLICY_V2 = DATA / "derk_policy_v2.pt"
"""The second shipped policy: the default game's sub-rewards (damage_to_units, hp_healed),
2M steps, chosen for identifiability on validation seeds; its card ``derk_policy_v2.json``
and its response models (sampling and greedy) lie beside it."""
SHIPPED_CARD_V2 = SHIPPED_POLICY_V2.with_suffix(".json")
SHIPPED_POLICY = SHIPPED_POLICY_V2
"""The shipped policy: v2, which plays the default game (``arena.DEFAULT``)."""
SHIPPED_CARD = SHIPPED_CARD_V2
DEFAULT_POLICY = SHIPPED_POLICY_V2
"""The default policy of the main job ``irl.demo`` and of ``irl.experiments.derk``."""
PAPER_PAIR_POLICY = DATA / "derk_policy.pt"
"""The first shipped policy: the paper's literal (dmg, heal), 10M steps; it plays
``arena.PAPER``. What measures the paper's pair names it explicitly."""
PAPER_PAIR_CARD = PAPER_PAIR_POLICY.with_suffix(".json")


def response_files(policy: str | Path) -> list[Path]:
    """The response models shipped beside a policy file (``<stem>.response.npz``, then
    ``<stem>.greedy.response.npz``), those that exist."""
    p = Path(policy)
    names = (f"{p.stem}.response.npz", f"{p.stem}.greedy.response.npz")
    return [p.with_name(n) for n in names if p.with_name(n).exists()]
