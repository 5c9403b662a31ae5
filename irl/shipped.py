"""Where the contextual policies that ship with the package lie, with their cards and
response models."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
PAPER_PAIR_POLICY = DATA / "derk_policy.pt"
"""The first shipped policy: the paper's literal (dmg, heal), 10M steps (issue 9)."""
SHIPPED_POLICY = PAPER_PAIR_POLICY
"""The first shipped policy, which other tools and benchmarks measure against."""
SHIPPED_CARD = SHIPPED_POLICY.with_suffix(".json")
SHIPPED_POLICY_V2 = DATA / "derk_policy_v2.pt"
"""The second: the Derk event pair (damage_to_units, hp_healed), 2M steps, chosen for
identifiability on validation seeds (issue 12); its card ``derk_policy_v2.json`` and its
response models (sampling and greedy) lie beside it."""
SHIPPED_CARD_V2 = SHIPPED_POLICY_V2.with_suffix(".json")
DEFAULT_POLICY = SHIPPED_POLICY_V2
"""The default policy of the main job ``irl.demo`` and of ``irl.experiments.derk``."""


def response_files(policy: str | Path) -> list[Path]:
    """The response models shipped beside a policy file (``<stem>.response.npz``, then
    ``<stem>.greedy.response.npz``), those that exist."""
    p = Path(policy)
    names = (f"{p.stem}.response.npz", f"{p.stem}.greedy.response.npz")
    return [p.with_name(n) for n in names if p.with_name(n).exists()]
