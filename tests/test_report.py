"""The population's HTML report (irl/report.py): one self-contained, escaped, atomic page."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from irl.plots import write_results
from irl.report import REPORT, report_from_results, write_report


class Page(HTMLParser):
    """What the tests look at: every src/href, the table's header and body rows."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.links: list[tuple[str, str]] = []
        self.scripts: list[dict[str, str | None]] = []
        self.header: list[str] = []
        self.rows: list[list[str]] = []
        self._where: list[str] = []
        self._cell: list[str] | None = None
        self.feed(text)
        self.close()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.links += [(k, v or "") for k, v in attrs if k in ("src", "href")]
        if tag == "script":
            self.scripts.append(a)
        if tag == "table" and "sortable" in (a.get("class") or ""):
            self._where.append("sortable")
        if self._where and tag in ("thead", "tbody"):
            self._where.append(tag)
        if self._where and tag == "tr" and self._where[-1] == "tbody":
            self.rows.append([])
        if self._where and tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if self._where and tag in ("td", "th") and self._cell is not None:
            text = "".join(self._cell)
            (self.header if self._where[-1] == "thead" else self.rows[-1]).append(text)
            self._cell = None
        if self._where and tag in ("thead", "tbody", "table"):
            self._where.pop()

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def _population(p: int = 5, k: int = 2, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(k), p)
    truth = rng.dirichlet(np.ones(k), p)
    truth[1] = np.nan  # one player of unknown weights
    return {"ids": [10 + 3 * j for j in range(p)], "weights": w,
            "lower": np.clip(w - 0.1, 0, 1), "upper": np.clip(w + 0.1, 0, 1), "truth": truth,
            "subreward_names": [f"s{i}" for i in range(k)]}


def test_the_page_is_one_self_contained_file_with_a_row_per_player(tmp_path: Path) -> None:
    pop = _population(7, 3)
    (tmp_path / "replay_a_user10.rrd").write_bytes(b"rrd")
    cols = {"name": [f"player {u}" for u in pop["ids"]], "wide": [True, False] * 3 + [False],
            "misfit": [False] * 7, "p_greedy": np.linspace(0, 1, 7), "episodes": [4] * 7,
            "user_id": pop["ids"], "lower_s0": pop["lower"][:, 0]}  # the last two: hidden
    out = write_report(tmp_path / REPORT, **pop, columns=cols,
                       replays=[tmp_path / "replay_a_user10.rrd"],
                       summary={"method": "amortised", "config": {"lr": 0.1}})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay_a_user10.rrd", REPORT]
    text = out.read_text()
    page = Page(text)
    for _, url in page.links:  # nothing fetched from anywhere: data: images, relative links
        assert not url.lower().startswith(("http:", "https:", "//", "/")), url
    assert all("src" not in s for s in page.scripts) and len(page.scripts) == 1
    assert "<link" not in text and "@import" not in text
    assert len(page.rows) == 7 and [r[0] for r in page.rows] == [str(u) for u in pop["ids"]]
    assert page.header[:4] == ["player", *(f"w_s{i} (90% interval)" for i in range(3))]
    assert page.header[4:7] == ["true_s0", "true_s1", "true_s2"]
    assert page.header[7:] == ["name", "wide", "misfit", "p_greedy", "episodes"]
    assert all(len(r) == len(page.header) for r in page.rows)
    w, lo, hi = pop["weights"][0, 0], pop["lower"][0, 0], pop["upper"][0, 0]
    assert page.rows[0][1] == f"{w:.3f} [{lo:.2f}, {hi:.2f}]"
    assert page.rows[1][4] == "\u2013"  # unknown truth
    assert page.rows[0][8] == "yes" and page.rows[1][8] == ""
    assert "28 episodes" in text and "method: amortised" in text and "lr: 0.1" in text
    assert "Pearson rho" in text and "coverage" in text
    assert text.count("data:image/png;base64,") == 2


def test_intervals_and_truth_appear_only_when_given(tmp_path: Path) -> None:
    pop = _population()
    bare = {k: pop[k] for k in ("ids", "weights", "subreward_names")}
    page = Page(write_report(tmp_path / "bare.html", **bare).read_text())
    text = (tmp_path / "bare.html").read_text()
    assert page.header == ["player", "w_s0", "w_s1"]
    assert "[" not in "".join(page.rows[0]) and "Against the truth" not in text
    assert "interval" not in text
    page = Page(write_report(tmp_path / "truth.html", **bare, truth=pop["truth"]).read_text())
    text = (tmp_path / "truth.html").read_text()
    assert page.header == ["player", "w_s0", "w_s1", "true_s0", "true_s1"]
    assert "Pearson rho" in text and "coverage" not in text


def test_every_string_is_escaped(tmp_path: Path) -> None:
    pop = _population()
    pop["subreward_names"] = ["<script>alert(1)</script>", "b&c"]
    out = write_report(tmp_path / REPORT, **pop, title="<i>run</i>",
                       columns={"<th>": ["<b>x</b>", "'", '"', "&", "<"]},
                       summary={"policy": "<img src=http://example.com/x.png>"})
    text = out.read_text()
    assert "<script>alert" not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "<b>x" not in text and "<i>run" not in text and "<img src=http" not in text
    assert text.count("<script") == 1
    page = Page(text)
    assert "w_b&c (90% interval)" in page.header and "<th>" in page.header
    assert [r[-1] for r in page.rows] == ["<b>x</b>", "'", '"', "&", "<"]


def test_replay_links_are_relative_with_the_rerun_command(tmp_path: Path) -> None:
    pop = _population()
    (tmp_path / "sub").mkdir()
    files = [tmp_path / "replay_attacker_user3.rrd", tmp_path / "sub" / "replay b.rrd"]
    for f in files:
        f.write_bytes(b"rrd")
    text = write_report(tmp_path / REPORT, **pop, replays=files).read_text()
    hrefs = [url for kind, url in Page(text).links if kind == "href"]
    assert hrefs == ["replay_attacker_user3.rrd", "sub/replay%20b.rrd"]
    assert "rerun replay_attacker_user3.rrd" in text
    assert "rerun &#x27;sub/replay b.rrd&#x27;" in text  # quoted for the shell, then escaped
    with pytest.raises(ValueError, match="replay .*missing.rrd: no such file"):
        write_report(tmp_path / REPORT, **pop, replays=[tmp_path / "missing.rrd"])


@pytest.mark.parametrize("change, said", [
    ({"weights": np.full((5, 2), np.nan)}, r"weights: 10 non-finite values .*expected finite"),
    ({"weights": np.ones((4, 2))}, r"weights: shape \(4, 2\); expected \(5, 2\)"),
    ({"weights": [[0.5], [0.5, 0.5]]}, r"weights: not an array of numbers"),
    ({"subreward_names": ["a", "b", "c"]}, r"weights: shape \(5, 2\); expected \(5, 3\)"),
    ({"truth": np.full((5, 2), np.inf)}, r"truth: 10 non-finite .*NaN: unknown"),
    ({"upper": None}, r"lower and upper: only one given"),
    ({"lower": np.ones((5, 2)), "upper": np.zeros((5, 2))}, r"lower > upper"),
    ({"ids": [1, 1, 2, 3, 4]}, r"ids: \[1\] more than once; expected one row"),
    ({"ids": []}, r"ids: shape \(0,\)"),
    ({"columns": {"name": ["a"]}}, r"column 'name': 1 values; expected 5"),
    ({"level": 90}, r"level: 90; expected a credible level in \(0, 1\)"),
])  # fmt: skip
def test_bad_input_is_refused_before_anything_is_written(tmp_path: Path, change: dict,
                                                         said: str) -> None:
    old = tmp_path / REPORT
    old.write_text("the earlier report")
    with pytest.raises(ValueError, match=said):
        write_report(old, **{**_population(), **change})
    assert old.read_text() == "the earlier report"
    assert [p.name for p in tmp_path.iterdir()] == [REPORT]  # no temporary file left


def test_the_report_of_a_results_folder(tmp_path: Path) -> None:
    pop = _population(6)
    names = pop["subreward_names"]
    extra = {"name": [f"u{u}" for u in pop["ids"]], "episodes": [3] * 6,
             "p_sampled": [0.25] * 6, **{f"lower_{n}": pop["lower"][:, i]
                                         for i, n in enumerate(names)},
             **{f"upper_{n}": pop["upper"][:, i] for i, n in enumerate(names)}}  # fmt: skip
    write_results(tmp_path, pop["ids"], pop["weights"], names, pop["truth"], extra=extra,
                  summary={"method": "amortised", "level": 0.8})
    out = report_from_results(tmp_path, title="a run", summary={"method": "gradient"},
                              columns={"wide": [False] * 5 + [True]})
    assert out == tmp_path / REPORT
    text = out.read_text()
    page = Page(text)
    assert len(page.rows) == 6 and page.header[1] == "w_s0 (80% interval)"
    assert page.header[3:5] == ["true_s0", "true_s1"]  # NaN truth came back as null
    assert page.header[5:] == ["name", "episodes", "p_sampled", "wide"]
    assert [r[-1] for r in page.rows] == [""] * 5 + ["yes"]
    assert "method: amortised" in text and "18 episodes" in text
    write_results(tmp_path, pop["ids"], pop["weights"], names)  # no truth, no intervals
    page = Page(report_from_results(tmp_path).read_text())
    assert page.header == ["player", "w_s0", "w_s1"]
