"""The layout of an arena recording: entity paths, what is sent to each, the viewer blueprint.

Everything that names a place in a recording lives here, so the writer, the blueprint and the
tests agree on the paths; :func:`send_episode` sends a buffered episode with one columnar
``send_columns`` call per entity path. A recording holds one or more *episodes*, each under a prefix
(``""`` for a single episode, ``"/expert"`` and ``"/inferred"`` side by side); the layout of
one episode is::

    {prefix}/arena/field        walls (static LineStrips2D)
    {prefix}/arena/statues      statues: Points2D, label with HP
    {prefix}/arena/units        the 6 units: Points2D (team class id, label "home_0 87 HP")
    {prefix}/arena/headings     heading arrows (Arrows2D)
    {prefix}/arena/trails       the last 10 positions of every unit (LineStrips2D)
    {prefix}/arena/focus        unit -> focus target lines (LineStrips2D)
    {prefix}/hp                 HP of the 8 entities (Scalars, one series each)
    {prefix}/rewards/{unit}     one unit's sub-rewards, scalar reward and weights (Scalars:
                                series "damage_to_units", "hp_healed", ..., "reward",
                                "w_damage_to_units", "w_hp_healed", ...)
    {prefix}/events             attacks, heals, kills, deaths (TextLog)
    {prefix}/info               seed, config and policy metadata (TextDocument)

View contents name these paths one by one: a trailing ``*`` pattern matched nothing in 0.41.
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
import threading
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
import rerun_bindings as _bindings
from rerun.chunk import Chunk, RrdReader

from arena.config import ArenaConfig
from arena.layout import TEAM_OF_ENTITY, U
from arena.pettingzoo_env import AGENT_NAMES
from arena.render import TEAM_COLOURS
from replays.buffer import ENTITY_NAMES, jsonable

if TYPE_CHECKING:
    from replays.buffer import EpisodeBuffer

UNIT_NAMES: tuple[str, ...] = tuple(AGENT_NAMES)
HOME, AWAY, DEAD = 0, 1, 2  # class ids of the annotation context
DEAD_COLOUR = (150, 150, 150)
ARENA_PARTS = ("field", "statues", "trails", "focus", "units", "headings")
TRAIL_LENGTH = 10  # positions per unit trail


def prefix_of(label: str) -> str:
    """The entity-path prefix of an episode label: ``""`` -> ``""``, ``"expert"`` ->
    ``"/expert"``."""
    label = label.strip("/")
    return f"/{label}" if label else ""


def paths(prefix: str) -> dict[str, str]:
    """Every entity path of the episode under ``prefix`` (see the module docstring)."""
    p = prefix
    out = {part: f"{p}/arena/{part}" for part in ARENA_PARTS}
    out.update(arena=f"{p}/arena", hp=f"{p}/hp", events=f"{p}/events", info=f"{p}/info")
    for u in UNIT_NAMES:
        out[f"rewards/{u}"] = f"{p}/rewards/{u}"
    return out


@functools.cache
def annotation_context() -> rr.AnnotationContext:
    """Class ids -> team names and colours, shared by points, arrows and lines."""
    return rr.AnnotationContext([
        rr.ClassDescription(info=rr.AnnotationInfo(id=HOME, label="home",
                                                   color=TEAM_COLOURS[0])),
        rr.ClassDescription(info=rr.AnnotationInfo(id=AWAY, label="away",
                                                   color=TEAM_COLOURS[1])),
        rr.ClassDescription(info=rr.AnnotationInfo(id=DEAD, label="dead", color=DEAD_COLOUR)),
    ])


def reward_series(subreward_names: Sequence[str]) -> list[str]:
    """Series names of ``{prefix}/rewards/{unit}``, in column order."""
    return [*subreward_names, "reward", *(f"w_{n}" for n in subreward_names)]


def series_colours() -> list[tuple[int, int, int]]:
    """One colour per entity (6 units, 2 statues): team hue, units a little lighter."""
    out = []
    for name in ENTITY_NAMES:
        base = np.array(TEAM_COLOURS[0 if name.startswith("home") else 1], float)
        k = int(name[-1]) if name[-1].isdigit() else -1
        shade = 1.0 if k < 0 else 0.55 + 0.2 * k
        out.append(tuple(int(c) for c in np.clip(base * shade, 0, 255)))
    return out


@functools.lru_cache(maxsize=64)
def static_chunks(prefix: str, config: ArenaConfig,
                  subreward_names: tuple[str, ...]) -> tuple[Chunk, ...]:
    """What does not change over an episode (walls, series names and colours), built once
    per layout and sent with one ``send_chunks`` call rather than one ``log`` each."""
    p, colours = paths(prefix), series_colours()
    h = config.half_size
    border = [[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]]
    out = [
        Chunk.from_columns(p["field"], [], rr.LineStrips2D.columns(
            strips=[border, [[-h, h], [h, -h]]], colors=[(80, 80, 80), (200, 200, 200)],
            radii=[0.15, 0.05]).partition([2])),
        Chunk.from_columns(p["hp"], [], rr.SeriesLines.columns(
            names=list(ENTITY_NAMES), colors=colours).partition([len(ENTITY_NAMES)])),
    ]
    names = reward_series(subreward_names)
    for u in UNIT_NAMES:
        out.append(Chunk.from_columns(p[f"rewards/{u}"], [], rr.SeriesLines.columns(
            names=names).partition([len(names)])))
    return tuple(out)


def episode_column(prefix: str, half_size: float, title: str | None) -> rrb.Container:
    """The views of one episode: arena large, HP and rewards beside it, events below."""
    p = paths(prefix)
    h = half_size + 1.0
    arena = rrb.Spatial2DView(
        name=title or "arena", origin=p["arena"],
        contents=[p[part] for part in ARENA_PARTS],
        visual_bounds=rrb.VisualBounds2D(x_range=[-h, h], y_range=[-h, h]),
    )
    hp = rrb.TimeSeriesView(name="HP", origin=p["hp"], contents=[p["hp"]])
    rewards = [rrb.TimeSeriesView(name=f"rewards {u}", origin=p[f"rewards/{u}"],
                                  contents=[p[f"rewards/{u}"]]) for u in UNIT_NAMES]
    info = rrb.TextDocumentView(name="info", origin=p["info"], contents=[p["info"]])
    events = rrb.TextLogView(name="events", origin=p["events"], contents=[p["events"]])
    side = rrb.Vertical(hp, rrb.Tabs(*rewards, info), row_shares=[1, 1])
    top = rrb.Horizontal(arena, side, column_shares=[3, 2])
    return rrb.Vertical(top, events, row_shares=[3, 1])


def make_blueprint(prefixes: Sequence[str], config: ArenaConfig,
                   titles: Sequence[str | None] | None = None) -> rrb.Blueprint:
    """The embedded layout: one column per episode, side by side when there are several."""
    titles = tuple(titles) if titles is not None else (None,) * len(prefixes)
    return _blueprint(tuple(prefixes), config.half_size, titles)


@functools.lru_cache(maxsize=64)
def _blueprint(prefixes: tuple[str, ...], half_size: float,
               titles: tuple[str | None, ...]) -> rrb.Blueprint:
    columns = [episode_column(p, half_size, t) for p, t in zip(prefixes, titles, strict=True)]
    root = columns[0] if len(columns) == 1 else rrb.Horizontal(*columns)
    return rrb.Blueprint(root)


class _BlueprintStreams:
    """Embeds a blueprint in a file without leaking a stream per file.

    ``RecordingStream.save(path, default_blueprint=...)`` builds a fresh blueprint stream each
    time, and rerun-sdk 0.41 never frees it (2 threads and its buffers per file, not reclaimed
    by the orphan sweep). Here one blueprint stream per application id lives for the process;
    each file gets the blueprint re-logged into a fresh memory sink of that stream, which is
    exactly what ``save`` does inside. If those internals are missing (another rerun
    version), it falls back to the public ``save``.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._streams: dict[str, rr.RecordingStream] = {}
        self._chunks: dict[tuple[str, int], list[Chunk]] = {}

    def _stream(self, app: str) -> rr.RecordingStream:
        stream = self._streams.get(app)
        if stream is None:
            stream = rr.RecordingStream._from_native(_bindings.new_blueprint(
                application_id=app, make_default=False, make_thread_default=False,
                default_enabled=True))
            self._streams[app] = stream
        return stream

    def _blueprint_chunks(self, app: str, blueprint: rrb.Blueprint) -> list[Chunk]:
        """The blueprint as chunks, made once: re-sending them is ~20x cheaper than
        re-logging the blueprint's ~30 parts."""
        key = (app, id(blueprint))  # blueprints come from the lru_cache of _blueprint
        if key not in self._chunks:
            stream = self._stream(app)
            memory = stream.memory_recording()
            stream.set_time("blueprint", sequence=0)
            blueprint._log_to_stream(stream)
            with tempfile.TemporaryDirectory() as tmp:
                path = os.path.join(tmp, "blueprint.rbl")
                with open(path, "wb") as f:
                    f.write(memory.storage.drain_as_bytes())
                reader = RrdReader(path)
                self._chunks[key] = reader.stream(store=reader.blueprints()[0]).to_chunks()
        return self._chunks[key]

    def save(self, rec: rr.RecordingStream, path: str, blueprint: rrb.Blueprint) -> None:
        app = rec.get_application_id() or ""
        try:
            with self._lock:
                chunks = self._blueprint_chunks(app, blueprint)
                stream = self._stream(app)
                storage = stream.memory_recording().storage
                stream.send_chunks(chunks)
                _bindings.save(path=str(path), default_blueprint=storage,
                               recording=rec.to_native())
        except (AttributeError, TypeError, IndexError):  # pragma: no cover - other internals
            rec.save(path, default_blueprint=blueprint)


save_with_blueprint = _BlueprintStreams().save


# ------------------------------------------------------------------------------- columns
def _properties(buf: EpisodeBuffer) -> dict[str, dict[str, Any]]:
    """The episode's info split into property groups: scalars under 'episode', each dict
    (e.g. 'policy') under its own name, plus the arena config."""
    n = buf.n
    score = buf.score[n - 1] if n else np.zeros(2)
    episode = {"steps": n, "home_score": float(score[0]), "away_score": float(score[1]),
               "winner": buf.outcome()}
    groups: dict[str, dict[str, Any]] = {"episode": episode, "config": _config(buf.config)}
    for key, value in buf.info.items():
        if isinstance(value, Mapping):
            groups[str(key)] = dict(value)
        else:
            episode[str(key)] = value
    return {name: jsonable(g) for name, g in groups.items()}


@functools.lru_cache(maxsize=64)
def _config(config: ArenaConfig) -> dict[str, Any]:
    return config.to_dict()


def _any_values(group: Mapping[str, Any]) -> rr.AnyValues:
    """Property values (lists and dicts as JSON text); cached, since the config and policy
    groups repeat from episode to episode and building AnyValues costs ~20 us a value."""
    return _any_values_of(json.dumps(group, sort_keys=True, default=str))


@functools.lru_cache(maxsize=256)
def _any_values_of(text: str) -> rr.AnyValues:
    flat = {k: v if isinstance(v, bool | int | float | str) else json.dumps(v)
            for k, v in json.loads(text).items()}
    return rr.AnyValues(**flat)


def send_episode(rec: rr.RecordingStream, prefix: str, buf: EpisodeBuffer,
                 label: str) -> None:
    """Every entity path of one episode: static chunks, then one ``send_columns`` each."""
    cfg, n, p = buf.config, buf.n, paths(prefix)
    rec.send_chunks(static_chunks(prefix, cfg, tuple(buf.subreward_names)))
    if n > 0:
        _send_series(rec, p, buf)
    props = _properties(buf)
    suffix = f"_{label}" if label else ""
    for name, group in props.items():
        rec.send_property(f"{name}{suffix}", _any_values(group))
    doc = "\n\n".join(f"## {name}\n```json\n{json.dumps(group, indent=1, default=str)}\n```"
                      for name, group in props.items())
    rec.log(p["info"], rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN), static=True)


def _strips(points: np.ndarray) -> Any:
    """Strips of equal length (S, L, 2) as the Arrow array rerun stores, built in one go:
    rerun's own conversion walks the strips in a Python loop (~1 ms per 1000 strips)."""
    dtype = getattr(rr.components.LineStrip2DBatch, "_ARROW_DATATYPE", None)
    if dtype is None or len(points) == 0:  # pragma: no cover - another rerun version
        return points
    s, length = points.shape[:2]
    offsets = pa.array(np.arange(0, s * length + 1, length, dtype=np.int32))
    values = pa.FixedSizeListArray.from_arrays(
        pa.array(np.ascontiguousarray(points, np.float32).reshape(-1)), 2)
    return pa.ListArray.from_arrays(offsets, values.cast(dtype.value_type), type=dtype)


def _send_series(rec: rr.RecordingStream, p: dict[str, str], buf: EpisodeBuffer) -> None:
    cfg, n = buf.config, buf.n
    steps = buf.step[:n]
    index = [rr.TimeColumn("step", sequence=steps),
             rr.TimeColumn("time", duration=steps * cfg.step_seconds)]
    pos, hp, alive = buf.pos[:n], buf.hp[:n], buf.alive[:n]
    cls = np.where(alive, TEAM_OF_ENTITY[None, :], DEAD).astype(np.uint16)
    unit_cls = cls[:, :U].ravel()
    six = np.full(n, U)
    # One value per row is broadcast over the row's instances (radius, no class labels on
    # arrows and lines); cheaper than a static chunk per entity.
    no_labels = np.zeros(n, bool)

    hp_int = np.rint(hp).astype(np.int64).tolist()
    unit_labels = [f"{name} {h[j]} HP" if ok[j] else f"{name} dead"
                   for h, ok in zip(hp_int, alive.tolist(), strict=True)
                   for j, name in enumerate(UNIT_NAMES)]
    rec.send_columns(p["units"], index, [
        *rr.Points2D.columns(positions=pos[:, :U].reshape(-1, 2), class_ids=unit_cls,
                             labels=unit_labels).partition(six),
        *rr.Points2D.columns(radii=np.full(n, cfg.unit_radius, np.float32))])
    statue_labels = [f"{team} statue {h[U + j]} HP" for h in hp_int
                     for j, team in enumerate(("home", "away"))]
    rec.send_columns(p["statues"], index, [
        *rr.Points2D.columns(positions=pos[:, U:].reshape(-1, 2), class_ids=cls[:, U:].ravel(),
                             labels=statue_labels).partition(np.full(n, 2)),
        *rr.Points2D.columns(radii=np.full(n, cfg.statue_radius, np.float32))])
    length = 2.2 * cfg.unit_radius
    vec = np.stack([np.cos(buf.heading[:n]), np.sin(buf.heading[:n])], axis=-1) * length
    rec.send_columns(p["headings"], index, [
        *rr.Arrows2D.columns(origins=pos[:, :U].reshape(-1, 2), vectors=vec.reshape(-1, 2),
                             class_ids=unit_cls).partition(six),
        *rr.Arrows2D.columns(show_labels=no_labels)])

    # Trails: the last TRAIL_LENGTH positions, padded with the first one at the start.
    back = np.maximum(np.arange(n)[:, None] - np.arange(TRAIL_LENGTH - 1, -1, -1), 0)
    trails = pos[back][:, :, :U].transpose(0, 2, 1, 3).reshape(n * U, TRAIL_LENGTH, 2)
    rec.send_columns(p["trails"], index, [
        *rr.LineStrips2D.columns(strips=_strips(trails), class_ids=unit_cls).partition(six),
        *rr.LineStrips2D.columns(show_labels=no_labels)])

    focus = buf.focus[:n].astype(np.int64)
    has = (focus >= 0) & alive[:, :U]
    t, u = np.nonzero(has)
    lines = np.stack([pos[t, u], pos[t, focus[t, u]]], axis=1)
    rec.send_columns(p["focus"], index, [
        *rr.LineStrips2D.columns(strips=_strips(lines),
                                 class_ids=cls[t, u]).partition(has.sum(axis=1)),
        *rr.LineStrips2D.columns(show_labels=no_labels)])

    rec.send_columns(p["hp"], index, rr.Scalars.columns(scalars=hp))
    series = np.concatenate([buf.subrewards[:n], buf.rewards[:n, :, None], buf.weights[:n]],
                            axis=2)
    for j, name in enumerate(UNIT_NAMES):
        rec.send_columns(p[f"rewards/{name}"], index, rr.Scalars.columns(scalars=series[:, j]))

    events = list(buf.events)
    home, away = buf.score[n - 1]
    events.append((int(steps[-1]), "INFO",
                   f"END home {home:.0f} : away {away:.0f}, winner: {buf.outcome()}"))
    ev_steps = np.array([e[0] for e in events], np.int64)
    rec.send_columns(p["events"], [rr.TimeColumn("step", sequence=ev_steps),
                                   rr.TimeColumn("time", duration=ev_steps * cfg.step_seconds)],
                     rr.TextLog.columns(text=[e[2] for e in events],
                                        level=[e[1] for e in events]))
