"""Where the contextual policy that ships with the package lies, with its card."""

from __future__ import annotations

from pathlib import Path

SHIPPED_POLICY = Path(__file__).resolve().parent / "data" / "derk_policy.pt"
SHIPPED_CARD = SHIPPED_POLICY.with_suffix(".json")
