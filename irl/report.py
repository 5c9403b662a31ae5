"""One self-contained HTML page of a population's recovered reward weights.

:func:`write_report` writes it (``report.html`` beside the results of ``python -m irl.infer``
and ``python -m irl.demo``): the run's summary (players, episodes, method; Pearson rho, MAE
and interval coverage of each weight where the truth is known), a histogram of each weight
over the population, every player's estimate and credible interval sorted by the estimate
with the truth marked, a table sortable by any column (each weight with its interval, the
truth, level probabilities, flags) and relative links to the replay recordings beside it.
CSS, the sort's JavaScript and the figures (base64 PNGs) are inline: the page fetches
nothing. Every input is checked before anything is written; the write is atomic.
:func:`report_from_results` builds the page from a folder's ``recovered_weights.json``
(:func:`irl.plots.write_results`).
"""

from __future__ import annotations

import base64
import html
import json
import os
import shlex
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from arena.atomic import atomic_write_text
from irl.metrics import interval_scores
from irl.plots import population_intervals_png, weight_histograms_png

__all__ = ["REPORT", "report_from_results", "write_report"]

REPORT = "report.html"
"""The page's file name in a results folder."""

_CSS = """body{font:14px/1.45 system-ui,sans-serif;margin:2em auto;max-width:1200px;padding:0 1em;
color:#222}h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em}img{max-width:100%}
table{border-collapse:collapse;font-size:13px}td,th{padding:3px 8px;border-bottom:1px solid #ddd;
text-align:right;white-space:nowrap}th{background:#f3f3f3;position:sticky;top:0}
table.sortable th{cursor:pointer}table.sortable th:hover{background:#e4e4e4}
th[data-dir=asc]::after{content:" \\25B2"}th[data-dir=desc]::after{content:" \\25BC"}
td.text{text-align:left}td.out{color:#c00;font-weight:600}td.flag{color:#b60;font-weight:600}
.facts{font-size:1.1em}code{background:#f3f3f3;padding:1px 4px}"""

_SORT_JS = """document.querySelectorAll("table.sortable th").forEach((th, i) => {
  th.addEventListener("click", () => {
    const body = th.closest("table").tBodies[0], dir = th.dataset.dir === "asc" ? -1 : 1;
    th.parentNode.querySelectorAll("th").forEach(h => delete h.dataset.dir);
    th.dataset.dir = dir > 0 ? "asc" : "desc";
    const key = r => r.cells[i].dataset.v, rows = Array.from(body.rows);
    rows.sort((a, b) => {  // numbers as numbers, blanks last either way
      const x = key(a), y = key(b), nx = Number(x), ny = Number(y);
      if (x === "" || y === "") return (x === "") - (y === "");
      return dir * (!isNaN(nx) && !isNaN(ny) ? nx - ny
                    : x.localeCompare(y, undefined, {numeric: true}));
    });
    rows.forEach(r => body.appendChild(r));
  });
});"""


def write_report(path: str | os.PathLike, *, ids: Sequence[Any], weights: np.ndarray,
                 subreward_names: Sequence[str], lower: np.ndarray | None = None,
                 upper: np.ndarray | None = None, truth: np.ndarray | None = None,
                 columns: Mapping[str, Sequence[Any]] | None = None,
                 replays: Sequence[str | os.PathLike] = (), level: float = 0.9,
                 title: str = "Recovered reward weights",
                 summary: Mapping[str, Any] | None = None) -> Path:
    """Write the population's page to ``path`` atomically; returns ``path``.

    ``ids`` (P,) the players; ``weights`` (P, K) their point estimates, one column per name
    of ``subreward_names``; ``lower``/``upper`` (P, K) the ends of each weight's ``level``
    credible interval (both or neither); ``truth`` (P, K) the true weights, NaN where
    unknown; ``columns`` more table columns of P values each (names, episodes, flags such as
    ``wide``/``misfit`` (bools), level probabilities ``p_<level>``, ``epsilon``, ``fit_p``
    ...; ``user_id`` and the weight cells' own parts ``w_hat_/lower_/upper_/w_true_<name>``
    are left out); ``replays`` recordings to link (relative to the page's folder);
    ``summary`` the run's facts (``method``, ``episodes``, ...; scalars, lists and flat dicts
    are shown). Raises ValueError naming the input that was wrong before writing anything.
    """
    path, names, pid = Path(path), [str(n) for n in subreward_names], np.asarray(ids)
    if pid.ndim != 1 or len(pid) == 0:
        raise ValueError(f"ids: shape {pid.shape}; expected a 1-D sequence of player ids, "
                         "at least one")
    twice = [u for u, n in Counter(pid.tolist()).items() if n > 1]
    if twice:
        raise ValueError(f"ids: {twice[:8]} more than once; expected one row per player")
    w = _matrix("weights", weights, len(pid), names)
    if (lower is None) != (upper is None):
        raise ValueError("lower and upper: only one given; expected both ends of the "
                         "intervals or neither")
    iv = None if lower is None else (_matrix("lower", lower, len(pid), names),
                                     _matrix("upper", upper, len(pid), names))  # fmt: skip
    if iv is not None and np.any(iv[0] > iv[1] + 1e-12):
        raise ValueError("lower > upper for some players; expected lower <= upper")
    t = None if truth is None else _matrix("truth", truth, len(pid), names, unknown=True)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: {level}; expected a credible level in (0, 1)")
    hidden = {"user_id", *(f"{p}_{n}" for p in ("w_hat", "lower", "upper", "w_true")
                           for n in names)}  # fmt: skip
    cols = {str(k): list(np.atleast_1d(np.asarray(v, dtype=object)))
            for k, v in (columns or {}).items() if str(k) not in hidden}  # fmt: skip
    for key, values in cols.items():
        if len(values) != len(pid):
            raise ValueError(f"column {key!r}: {len(values)} values; expected {len(pid)}, "
                             "one per player")
    missing = [str(r) for r in replays if not Path(r).is_file()]
    if missing:
        raise ValueError(f"replay {missing[0]}: no such file; expected recordings written "
                         "beside the report")
    links = [Path(os.path.relpath(os.path.abspath(r), os.path.abspath(path.parent))).as_posix()
             for r in replays]  # fmt: skip
    info = dict(summary or {})
    if "episodes" not in info and "episodes" in cols:
        info["episodes"] = int(np.nansum(np.asarray(cols["episodes"], float)))
    body = [f"<h1>{_e(title)}</h1>", _header(len(pid), info, level, iv is not None),
            _scores(w, iv, t, names), "<h2>The population</h2>",
            _img(weight_histograms_png(w, names, t), "each weight's histogram"),
            "<h2>Every player</h2>", _img(population_intervals_png(
                w, names, *(iv or (None, None)), t, level), "every player's estimate"),
            "<h2>Table</h2><p>Click a column's header to sort by it.</p>",
            _table(pid, w, iv, t, names, cols, level), _replays(links)]
    return atomic_write_text(path, "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset="
                             f"\"utf-8\"><title>{_e(title)}</title><style>{_CSS}</style>"
                             "</head><body>\n" + "\n".join(body)
                             + f"\n<script>{_SORT_JS}</script>\n</body></html>\n")


def report_from_results(folder: str | os.PathLike, *, replays: Sequence[str | os.PathLike] = (),
                        title: str = "Recovered reward weights",
                        summary: Mapping[str, Any] | None = None,
                        columns: Mapping[str, Sequence[Any]] | None = None,
                        stem: str = "recovered_weights") -> Path:
    """:func:`write_report` of ``folder/<stem>.json`` (:func:`irl.plots.write_results`) into
    ``folder/report.html``: intervals when every weight has ``lower_``/``upper_`` columns,
    the truth when there are ``w_true_`` columns, every other column in the table, then
    ``columns`` (more, in the file's row order). ``summary`` gives defaults for the facts
    the file's own summary does not state."""
    folder = Path(folder)
    data = json.loads((folder / f"{stem}.json").read_text())
    names, rows = [str(n) for n in data["subreward_names"]], data["users"]

    def matrix(prefix: str) -> np.ndarray | None:
        keys = [f"{prefix}_{n}" for n in names]
        if not rows or any(k not in rows[0] for k in keys):
            return None
        return np.array([[np.nan if r.get(k) is None else r[k] for k in keys] for r in rows],
                        dtype=float).reshape(len(rows), len(names))

    info = {**(summary or {}), **data.get("summary", {})}
    return write_report(folder / REPORT, ids=[r["user_id"] for r in rows],
                        weights=matrix("w_hat"), subreward_names=names, lower=matrix("lower"),
                        upper=matrix("upper"), truth=matrix("w_true"), replays=replays,
                        columns={**{k: [r.get(k) for r in rows] for k in (rows or [{}])[0]},
                                 **(columns or {})},
                        level=float(info.get("level", 0.9)), title=title, summary=info)


def _matrix(label: str, values: Any, players: int, names: Sequence[str],
            unknown: bool = False) -> np.ndarray:
    """``values`` as a finite (players, K) float array (NaN allowed where ``unknown``)."""
    expected = (f"expected ({players}, {len(names)}): one row per player, one column per "
                f"sub-reward {list(names)}")
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{label}: not an array of numbers ({err}); {expected}") from None
    if a.shape != (players, len(names)):
        raise ValueError(f"{label}: shape {a.shape}; {expected}")
    bad = ~np.isfinite(a) & ~(np.isnan(a) if unknown else False)
    if bad.any():
        rows = sorted(set(np.nonzero(bad)[0].tolist()))
        raise ValueError(f"{label}: {int(bad.sum())} non-finite values (rows {rows[:8]}); "
                         "expected finite numbers" + (" (NaN: unknown)" if unknown else ""))
    return a


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v: Any) -> str:
    if isinstance(v, bool | np.bool_):
        return "yes" if v else ""
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        v = float(v)
        if not np.isfinite(v):
            return "\u2013"
        return f"{v:.3f}" if v == 0 or 1e-3 <= abs(v) < 1e5 else f"{v:.3g}"
    return str(v)


def _show(v: Any) -> str | None:
    """A summary value as one line, or None for what does not fit one (nested values)."""
    scalar = (str, int, float, bool, np.generic, type(None))
    if isinstance(v, scalar):
        text = _fmt(v) if not isinstance(v, bool) else str(v)
    elif isinstance(v, list | tuple) and all(isinstance(x, scalar) for x in v):
        text = ", ".join(_fmt(x) for x in v)
    elif isinstance(v, Mapping) and all(isinstance(x, scalar) for x in v.values()):
        text = ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    else:
        return None
    return text if len(text) <= 300 else text[:297] + "..."


def _header(players: int, info: Mapping[str, Any], level: float, intervals: bool) -> str:
    """The run's main facts on one line, then every summary value that fits one line."""
    facts = [f"{players} players"]
    if info.get("episodes") is not None:
        facts.append(f"{_fmt(info['episodes'])} episodes")
    elif info.get("episodes_per_user") is not None:
        facts.append(f"{_fmt(info['episodes_per_user'])} episodes per player")
    if info.get("method"):
        facts.append(f"method: {info['method']}")
    if intervals:
        facts.append(f"{level:.0%} credible intervals")
    rows = "".join(f"<tr><th>{_e(k)}</th><td class=\"text\">{_e(_show(v))}</td></tr>"
                   for k, v in info.items() if _show(v) is not None)
    return ("<p class=\"facts\">" + _e(" \u00b7 ".join(facts)) + "</p><details><summary>"
            f"Run details</summary><table>{rows}</table></details>")


def _scores(w: np.ndarray, iv: tuple[np.ndarray, np.ndarray] | None, t: np.ndarray | None,
            names: Sequence[str]) -> str:
    if t is None or not np.isfinite(t).any():
        return ""
    head = ["weight", "players of known truth", "Pearson rho", "MAE"]
    rows = []
    for k, n in enumerate(names):
        known = np.isfinite(t[:, k])
        lo, hi = (t[:, k], t[:, k]) if iv is None else (iv[0][:, k], iv[1][:, k])
        got = (interval_scores(t[known, k], w[known, k], lo[known], hi[known])
               if known.any() else dict.fromkeys(("rho", "mae", "coverage"), np.nan))
        cells = [f"w_{n}", str(int(known.sum())), _fmt(got["rho"]), _fmt(got["mae"])]
        if iv is not None:  # the width over every player, known truth or not
            cells += [_fmt(got["coverage"]), _fmt(float(np.mean(hi - lo)))]
        rows.append("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in cells) + "</tr>")
    head += ["coverage", "mean width"] if iv is not None else []
    return ("<h2>Against the truth</h2><table><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head)
            + "</tr>" + "".join(rows) + "</table>")


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f"<p><img alt=\"{_e(alt)}\" src=\"data:image/png;base64,{data}\"></p>"


def _cell(value: Any, key: str = "", cls: str = "") -> str:
    if value is None or (isinstance(value, float | np.floating) and not np.isfinite(value)):
        return "<td data-v=\"\">\u2013</td>"
    if isinstance(value, bool | np.bool_):
        return f"<td data-v=\"{int(value)}\" class=\"flag\">{'yes' if value else ''}</td>"
    if not isinstance(value, int | float | np.integer | np.floating):
        return f"<td data-v=\"{_e(value)}\" class=\"text\">{_e(value)}</td>"
    attrs = f" class=\"{cls}\"" if cls else ""
    if key.startswith("p_") and 0.0 <= float(value) <= 1.0:
        pct = f"{100 * float(value):.1f}%"
        attrs += f" style=\"background:linear-gradient(90deg,#cfe0f5 {pct},transparent {pct})\""
    return f"<td data-v=\"{float(value)!r}\"{attrs}>{_e(_fmt(value))}</td>"


def _table(ids: np.ndarray, w: np.ndarray, iv: tuple[np.ndarray, np.ndarray] | None,
           t: np.ndarray | None, names: Sequence[str], cols: Mapping[str, Sequence[Any]],
           level: float) -> str:
    span = f" ({level:.0%} interval)" if iv is not None else ""
    head = ["player", *(f"w_{n}{span}" for n in names), *(f"true_{n}" for n in names
                                                          if t is not None), *cols]
    rows = []
    for j, u in enumerate(ids.tolist()):
        cells = [_cell(u)]
        for k in range(len(names)):
            text = _fmt(w[j, k]) + ("" if iv is None else
                                    f" [{iv[0][j, k]:.2f}, {iv[1][j, k]:.2f}]")  # fmt: skip
            cells.append(f"<td data-v=\"{float(w[j, k])!r}\">{_e(text)}</td>")
        for k in range(len(names)) if t is not None else ():
            out = iv is not None and not iv[0][j, k] <= t[j, k] <= iv[1][j, k]
            cells.append(_cell(float(t[j, k]), cls="out" if out else ""))  # NaN: a blank cell
        rows.append("<tr>" + "".join(cells + [_cell(v[j], key) for key, v in cols.items()])
                    + "</tr>")
    return ("<table class=\"sortable\"><thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in head)
            + "</tr></thead>\n<tbody>\n" + "\n".join(rows) + "\n</tbody></table>")


def _replays(links: Sequence[str]) -> str:
    if not links:
        return ""
    items = "".join(f"<li><a href=\"{_e(quote(href))}\">{_e(href)}</a>: "
                    f"<code>rerun {_e(shlex.quote(href))}</code></li>" for href in links)
    return ("<h2>Replays</h2><p>Rerun recordings beside this page; open one with the command "
            f"shown, from this folder.</p><ul>{items}</ul>")
