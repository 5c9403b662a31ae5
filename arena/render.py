"""``rgb_array`` frames of one arena: field, statues, units with heading, HP bars, focus lines."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from arena.config import ArenaConfig
from arena.layout import NO_TARGET, U
from arena.state import ArenaState

TEAM_COLOURS = ((52, 152, 219), (231, 76, 60))  # home blue, away red
_FIELD = (236, 240, 223)
_WALL = (80, 80, 80)


def render_arena(state: ArenaState, arena: int, config: ArenaConfig, size: int = 480
                 ) -> np.ndarray:
    """An (size, size, 3) uint8 picture of ``arena`` (y grows upwards, as in the world)."""
    margin = 1.0
    half = config.half_size + margin
    scale = size / (2 * half)

    def px(p: np.ndarray) -> tuple[float, float]:
        return ((p[0] + half) * scale, (half - p[1]) * scale)

    img = Image.new("RGB", (size, size), _WALL)
    draw = ImageDraw.Draw(img)
    lo, hi = px(np.array([-config.half_size, config.half_size])), px(
        np.array([config.half_size, -config.half_size]))
    draw.rectangle([lo, hi], fill=_FIELD)
    draw.line([px(np.array([-config.half_size, config.half_size])),
               px(np.array([config.half_size, -config.half_size]))], fill=(200, 205, 190), width=1)
    pos, hp, alive = state.pos[arena], state.hp[arena], state.alive[arena]

    for u in range(U):  # focus lines under everything else
        f = state.focus[arena, u]
        if alive[u] and f != NO_TARGET:
            draw.line([px(pos[u]), px(pos[f])], fill=TEAM_COLOURS[u // 3] + (0,), width=1)

    for s in range(2):
        e = U + s
        r = config.statue_radius * scale
        x, y = px(pos[e])
        colour = TEAM_COLOURS[s] if alive[e] else (120, 120, 120)
        draw.rectangle([x - r, y - r, x + r, y + r], fill=colour, outline=(0, 0, 0))
        _hp_bar(draw, x, y - r - 6, 2.5 * r, hp[e] / config.statue_hp)

    for u in range(U):
        x, y = px(pos[u])
        r = max(config.unit_radius * scale, 3.0)
        if not alive[u]:
            draw.line([x - r, y - r, x + r, y + r], fill=(90, 90, 90), width=2)
            draw.line([x - r, y + r, x + r, y - r], fill=(90, 90, 90), width=2)
            continue
        busy = state.cast_left[arena, u] > 0 or state.winddown_left[arena, u] > 0
        draw.ellipse([x - r, y - r, x + r, y + r], fill=TEAM_COLOURS[u // 3],
                     outline=(255, 215, 0) if busy else (0, 0, 0), width=2 if busy else 1)
        h = state.heading[arena, u]
        draw.line([x, y, x + 2 * r * np.cos(h), y - 2 * r * np.sin(h)], fill=(0, 0, 0), width=2)
        _hp_bar(draw, x, y - r - 5, 2.2 * r, hp[u] / config.unit_hp)
    return np.asarray(img, dtype=np.uint8)


def _hp_bar(draw: ImageDraw.ImageDraw, x: float, y: float, width: float, frac: float) -> None:
    draw.rectangle([x - width / 2, y - 2, x + width / 2, y + 2], fill=(60, 60, 60))
    frac = float(np.clip(frac, 0.0, 1.0))
    draw.rectangle([x - width / 2, y - 2, x - width / 2 + width * frac, y + 2],
                   fill=(46, 204, 113))
