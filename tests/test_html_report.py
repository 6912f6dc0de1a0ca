"""``report.html``: a results folder as one self-contained page, checked in a real browser.

One real session of the trivial Python system (``trivial_system.TrivialPython``) on a tiny rendered
synthetic sequence (12 frames, 96x64), in its own cache: two columns with two repeats (so the table has
a spread), a system that fails at frame 5 (``fail_at``), both run as two interleaved A/B variants (so
every cell has comparisons; B works 0.12 s a frame, A none). The session writes ``report.html``; headless
Chromium renders it, and the tests read the rendered DOM (``--dump-dom``) and a screenshot: the table's
cells carry the entries of ``tables/*.md``, every image has decoded, the failed runs' reason, the
verdicts and the findings are on the page. Where pytest-html is installed the same session writes its
``--html`` page too, and each test's entry holds its cell's figures and run plots.
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from html.parser import HTMLParser
from pathlib import Path

import pytest

import capability
from pytest_slamsqueeze.cli import main as cli
from pytest_slamsqueeze.datasets.synthetic import render

TESTS = Path(__file__).resolve().parent

SYSTEM = '''
from trivial_system import TrivialPrepared as Trivial, TrivialPython


class Failing(TrivialPython):
    name = "failing"

    def prepare(self, sequence, frames, sensor, cache_dir):
        return {"first_stamp": frames[0].stamp, "fail_at": 5}
'''
CELLS = '''
import pytest


@pytest.mark.slam(system="htmlsys:Trivial")
@pytest.mark.squeeze(columns=[{"label": "no deadline", "deadline": False}, {"label": "deadline"}], repeats=2)
def test_a(slam_run):
    pass


@pytest.mark.slam(system="htmlsys:Failing")
@pytest.mark.squeeze(deadline=False, experiment="F")
def test_fails(slam_run):
    pass
'''
FAILURE = "RuntimeError: asked to fail at frame 5"
# no host marks: only failed runs are drawn (the VM host's CPU steal marks runs too: 5-42 % here)
QUIET = ["--squeeze-quiet-cores", "100", "--squeeze-quiet-steal", "100", "--squeeze-slow-host", "0"]


def has_pytest_html() -> bool:
    try:
        import pytest_html  # noqa: F401
    except ImportError:
        return False
    return True


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if (path := shutil.which(name)) is not None:
            return path
    capability.skip("chromium", "no chromium on PATH (apt: chromium)")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return render(tmp_path_factory.mktemp("synth") / "seq", frames=12, width=96, height=64, seed=3)


@pytest.fixture(scope="module")
def session(tmp_path_factory, tiny) -> Path:
    """The session's results folder (``pytest-report.html`` beside it where pytest-html is installed)."""
    folder = tmp_path_factory.mktemp("project")
    (folder / "htmlsys.py").write_text(SYSTEM)
    (folder / "test_cells.py").write_text(textwrap.dedent(CELLS))
    results = folder / "results"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(folder)]), SLAMSQUEEZE_HOST="alpha")
    env.pop("PYTEST_ADDOPTS", None)
    extra = ["--html", str(folder / "pytest-report.html"), "--self-contained-html"] if has_pytest_html() else []
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "test_cells.py",
           "--squeeze-dataset", f"synthetic:{tiny}", "--squeeze-repeats", "1", "--squeeze-rate", "20",
           "--squeeze-results", str(results), "--squeeze-cache", str(folder / "cache"),
           "--squeeze-tolerance", "loss=5", "--squeeze-variant", "a:option.busy_s=0",
           "--squeeze-variant", "b:option.busy_s=0.12", *QUIET, *extra]
    done = subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True, timeout=400)
    out = done.stdout + done.stderr
    # B's deadline cell regresses (loss) against A: that test fails, the others pass
    assert done.returncode in (0, 1) and "1 failed" in out and "2 passed" in out, out[-4000:]
    assert f"open {results / 'report.html'}" in out, out[-3000:]
    return results


def browse(page: Path, tmp_path: Path, size: str = "1400,3000") -> tuple[str, Path]:
    """The DOM Chromium rendered (after the page's scripts ran) and a screenshot of it."""
    exe = chromium()
    common = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
              f"--user-data-dir={tmp_path / 'chromium-profile'}", f"--window-size={size}"]
    shot = tmp_path / "shot.png"
    dom = subprocess.run(common + ["--virtual-time-budget=5000", "--dump-dom", page.as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0 and "<body" in dom.stdout, dom.stderr[-2000:]
    done = subprocess.run(common + [f"--screenshot={shot}", page.as_uri()], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    return dom.stdout, shot


class Page(HTMLParser):
    """What a page shows: the text of every section and table cell, the images, the body's attributes."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.body: dict[str, str] = {}
        self.images: list[str] = []
        self.sections: dict[str, list[str]] = {}
        self.tables: list[list[list[str]]] = []  # per <table class="results">: rows of cell texts
        self._section: str | None = None
        self._cell: list[str] | None = None
        self._in_results = False
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "body":
            self.body = a
        elif tag == "img":
            self.images.append(a.get("src", ""))
        elif tag in ("section", "header"):
            self._section = a.get("id", tag)
            self.sections.setdefault(self._section, [])
        elif tag == "table" and "results" in a.get("class", ""):
            self._in_results = True
            self.tables.append([])
        elif tag == "tr" and self._in_results:
            self.tables[-1].append([])
        elif tag in ("td", "th") and self._in_results:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._in_results = False
        elif tag in ("section", "header"):
            self._section = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)
        if self._section is not None:
            self.sections[self._section].append(data)

    def text(self, section: str) -> str:
        return re.sub(r"\s+", " ", " ".join(self.sections.get(section, [])))


def markdown_tables(results: Path) -> list[list[list[str]]]:
    """The rows (header first) of every tables/*.md, in the page's order (by experiment)."""
    out = []
    for path in sorted((results / "tables").glob("*.md")):
        rows = [[c.strip() for c in line.strip().strip("|").split("|")]
                for line in path.read_text().splitlines() if line.startswith("| ")]
        out.append(rows)
    return out


def pngs(results: Path) -> list[Path]:
    return sorted(results.glob("plots/*.png")) + sorted(results.glob("runs/*/*/*.png"))


def test_the_session_page_renders_in_chromium_with_every_table_cell_image_and_failure(session, tmp_path) -> None:
    page = session / "report.html"
    raw = page.read_text()
    # self-contained: every image inline, no external URL anywhere
    assert not re.search(r"""(?:src|href)\s*=\s*["']?(?:https?:|//|file:)""", raw)
    assert "url(" not in raw and "@import" not in raw
    assert re.findall(r'<img [^>]*src="([^"]{0,22})', raw) == ["data:image/png;base64,"] * len(pngs(session))
    dom, shot = browse(page, tmp_path)
    shown = Page(dom)
    # every image decoded, as the browser itself says (the page's script counts them once loaded)
    assert shown.body.get("data-images") == "loaded", shown.body
    assert int(shown.body["data-image-count"]) == len(shown.images) == len(pngs(session)) >= 4
    # the tables: the same rows, columns and entries as tables/*.md (the spread included)
    expected = markdown_tables(session)
    assert [t[1:] for t in shown.tables] == [[r for r in t if not r[0].startswith("---")][1:] for t in expected]
    assert [t[0][1:] for t in shown.tables] == [t[0][1:] for t in expected]
    cells = {json.loads(p.read_text())["uid"]: json.loads(p.read_text()) for p in (session / "cells").glob("*.json")}
    trivial = [t for t in shown.tables if t[0][1:] == ["no deadline", "deadline"]][0]
    assert {r[0] for r in trivial[1:]} == {"trivial [a] stereo", "trivial [b] stereo"}
    assert all("\u00b1" in e for r in trivial[1:] for e in r[1:])  # two repeats: mean ± sd
    failing = [t for t in shown.tables if t is not trivial][0]
    assert all("\u00d7" in e for r in failing[1:] for e in r[1:])  # the failed cells
    # the failed runs, each with its reason
    failures = shown.text("failures")
    failed_runs = [(uid, r) for uid, c in cells.items() for r in c["run_results"] if r["outcome"] != "succeeded"]
    assert len(failed_runs) == 2 and failures.count(FAILURE) >= 2, failures
    for uid, _ in failed_runs:
        assert uid in failures
    # the comparisons: every verdict of every B cell, with its figures
    comparisons = shown.text("comparisons")
    verdicts = [(uid, v) for uid, c in cells.items() for v in (c["labels"].get("ab") or {}).get("verdicts", [])]
    assert len(verdicts) >= 6 and "Interleaved A/B comparisons" in comparisons
    deadline_b = cells["test_cells--trivial-stereo-synthetic-deadline@b--deadline"]["labels"]["ab"]
    assert deadline_b["regressions"] == ["loss"] and "REGRESSED" in comparisons
    loss = [v for v in deadline_b["verdicts"] if v["metric"] == "loss"][0]
    assert f"{loss['effect']:+.4g}%" in comparisons and f"[{loss['lo']:+.4g}, {loss['hi']:+.4g}]%" in comparisons
    assert f"{sum(1 for _ in verdicts)} comparisons:" in comparisons
    # the findings, each with its verdict and numbers
    findings = json.loads((session / "findings.json").read_text())
    text = shown.text("findings")
    assert findings["summary"] in text
    for f in findings["findings"]:
        assert f["id"] in text and f["verdict"] in text and (f.get("reason") or "") in text
    assert "No run carried a warning." in shown.text("warnings")  # QUIET: no host marks this time
    head = shown.text("header")
    assert "session" in head and "alpha" in head and "a (option.busy_s=0), b (option.busy_s=0.12)" in head
    assert "2 failed and 0 invalid run(s)" in head and f"{len(verdicts)} comparison(s), 1 regressed" in head
    # the screenshot: a real picture, not a blank or single-colour page
    import matplotlib.image

    assert shot.stat().st_size > 30_000
    pixels = matplotlib.image.imread(shot)
    assert pixels.shape[:2] == (3000, 1400)
    flat = pixels[..., :3].reshape(-1, 3)
    assert flat.std(axis=0).max() > 0.05
    assert len({tuple(p) for p in (flat[::97] * 255).astype(int).tolist()}) > 50


def test_report_and_merge_write_the_same_page_from_the_folder(session, tmp_path) -> None:
    page = (session / "report.html").read_text()
    # slamsqueeze report on a copy: the very same page (same plots drawn, same findings, same header)
    copy = tmp_path / "copy"
    shutil.copytree(session, copy)
    (copy / "report.html").unlink()
    assert cli(["report", str(copy), "--plots", "failed"]) == 0
    assert (copy / "report.html").read_text() == page
    # merged (once whole, once split in two by cell): the same page below the header, which names the merge
    assert cli(["merge", str(session), "--into", str(tmp_path / "m1")]) == 0
    parts = [tmp_path / "split" / f"part{k}" for k in (1, 2)]
    for i, path in enumerate(sorted((session / "cells").glob("*.json"))):
        cell = json.loads(path.read_text())
        (parts[i % 2] / "cells").mkdir(parents=True, exist_ok=True)
        shutil.copy(path, parts[i % 2] / "cells" / path.name)
        for name in {Path(r["artifacts"]["summary"]).parent.parent.name for r in cell["run_results"]}:
            shutil.copytree(session / "runs" / name, parts[i % 2] / "runs" / name, dirs_exist_ok=True)
    for part in parts:
        shutil.copy(session / "findings.json", part / "findings.json")  # the host's context
    assert cli(["merge", *map(str, parts), "--into", str(tmp_path / "m2")]) == 0
    merged = [(tmp_path / m / "report.html").read_text() for m in ("m1", "m2")]
    below = [p.split("</header>", 1)[1] for p in [page] + merged]
    assert below[0] == below[1] == below[2]
    assert "merge of 1 results folder(s)" in merged[0] and "merge of 2 results folder(s)" in merged[1]
    assert "part1 (host alpha" in merged[1]
    assert str(tmp_path) not in merged[1] and str(session) not in page  # no absolute paths on the page
    assert cli(["merge", *map(str, parts), "--into", str(tmp_path / "m3")]) == 0
    assert (tmp_path / "m3" / "report.html").read_text() == merged[1]  # deterministic


def test_host_warnings_and_invalid_runs_are_on_the_page(session, tmp_path) -> None:
    folder = tmp_path / "marked"
    shutil.copytree(session, folder)
    path = folder / "cells" / "test_cells--trivial-stereo-synthetic-no-deadline@a--no-deadline.json"
    cell = json.loads(path.read_text())
    cell["run_results"][0]["warnings"] = ["host not quiet: 1.50 cores used outside the run (threshold 0.25)"]
    cell["run_results"][1]["valid"] = False
    cell["run_results"][1]["invalid_reason"] = "cpu: wrote 30000 100000, read back max 100000 (injected)"
    path.write_text(json.dumps(cell, indent=2, sort_keys=True))
    assert cli(["report", str(folder), "--plots", "none", "--spread", "range"]) == 0
    shown = Page((folder / "report.html").read_text())
    warnings = shown.text("warnings")
    assert "host not quiet: 1.50 cores used outside the run" in warnings and cell["uid"] in warnings
    assert "1 of 10 runs carried the quiet-host warning" in warnings  # the findings' caveat
    assert "2 failed and 1 invalid run(s)" in shown.text("header") and "1 run(s) with a warning" in shown.text("header")
    failures = shown.text("failures")
    assert "invalid" in failures and "read back max 100000 (injected)" in failures
    assert "\u2013" in shown.tables[-1][1][1] and " !" in shown.tables[-1][1][1]  # range spread, the quiet mark
    assert len(shown.images) == len(pngs(folder))  # --plots none draws nothing new; the page shows what is there


def pytest_html_tests(session: Path) -> dict[str, list[dict]]:
    """pytest-html's entries per test id (the page keeps them as JSON in ``data-jsonblob``)."""
    if not has_pytest_html():
        pytest.skip("pytest-html is not installed (it belongs to the [test] extra)")
    page = (session.parent / "pytest-report.html").read_text()
    blob = re.search(r'data-jsonblob="([^"]*)"', page)
    assert blob is not None, page[:2000]
    return json.loads(html.unescape(blob.group(1)))["tests"]


def test_pytest_html_entries_carry_each_cells_figures_and_plots(session) -> None:
    import base64

    entries = pytest_html_tests(session)
    cells = {json.loads(p.read_text())["uid"]: json.loads(p.read_text()) for p in (session / "cells").glob("*.json")}
    assert len(entries) == 3
    for test_id, reports in entries.items():
        extras = [x for r in reports for x in r["extras"]]
        figures = [x["content"] for x in extras if x["format_type"] == "html"]
        assert len(figures) == 1 and 'class="slamsqueeze-figures"' in figures[0], test_id
        # the test's cell (B's, the one compared), its entry with the spread, and its verdicts
        cell = [c for c in cells.values() if c["labels"]["nodeid"] == test_id and c["labels"]["variant"]["name"] == "b"]
        assert len(cell) == 1 and cell[0]["uid"] in figures[0]
        from pytest_slamsqueeze.reporting.tables import entry

        assert html.escape(entry(cell[0], "pm")) in figures[0]
        assert f"<b>A/B:</b> {html.escape(cell[0]['labels']['ab']['summary'])}" in figures[0]
        images = [x for x in extras if x["format_type"] == "image"]
        if "test_fails" in test_id:  # the failed runs' plots (--squeeze-plots failed), inline (self-contained)
            assert FAILURE in figures[0]
            assert sorted(x["name"].rsplit("/", 1)[1] for x in images) == ["timeline.png", "trajectory.png"]
            for x in images:
                assert x["content"].startswith("data:image/png;base64,")
                assert base64.b64decode(x["content"].split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
        else:
            assert images == [], test_id  # succeeded runs without warnings: not drawn
    failed = entries["test_cells.py::test_a[trivial-stereo-synthetic-deadline]"]
    assert [r["result"] for r in failed] == ["Failed"] and "REGRESSED loss" in failed[0]["extras"][0]["content"]


def test_pytest_html_page_shows_the_extras_in_chromium(session, tmp_path) -> None:
    pytest_html_tests(session)
    page = session.parent / "pytest-report.html"
    exe = chromium()
    done = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                           f"--user-data-dir={tmp_path / 'chromium-profile'}", "--virtual-time-budget=5000",
                           "--dump-dom", page.as_uri() + "?collapsed="],  # every entry expanded
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    shown = Page(done.stdout)
    text = re.sub(r"\s+", " ", done.stdout)
    assert done.stdout.count('class="slamsqueeze-figures"') == 3
    # pytest-html shows a test's images as a gallery: the first one, and its counter over both
    assert len([s for s in shown.images if s.startswith("data:image/png;base64,")]) == 1
    assert re.search(r'media__name">failing-stereo-synthetic-no-deadline@b/r1/timeline.png</div>\s*'
                     r'<div class="media__counter">1 / 2</div>', done.stdout)
    assert FAILURE in text and "REGRESSED loss" in text
