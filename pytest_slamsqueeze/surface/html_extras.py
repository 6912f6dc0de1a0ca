"""pytest-html: each test's entry gets its cell's figures and plots (``report.extras``).

Only where pytest-html is installed and ``--html`` was given. A test that ran
a cell (``slam_run``, or ``slam_runner(record=True)``) gets, on the first
report after the cell exists (its setup's, or its call's):

* an HTML extra with the cell's figures: the table entry with its spread, the
  means, each run's outcome with its failure, invalid reason and warnings, and
  the A/B or baseline verdicts;
* a PNG extra per run plot (timeline, trajectory) for the runs
  ``--squeeze-plots`` draws (``failed``, the default: the runs that failed,
  were invalid or carry a warning). Those are drawn here, into the run's
  folder, because pytest-html writes a test's entry when the test ends and
  the session draws its plots only after the last test.

With ``--self-contained-html`` pytest-html inlines the images; without it,
it writes them beside the report. Uses only pytest-html's public API
(``pytest_html.extras``).
"""

from __future__ import annotations

import base64
from html import escape
from pathlib import Path
from typing import Any

ATTACHED = "_slamsqueeze_html_extras"


def wanted(config: Any) -> bool:
    if not getattr(config.option, "htmlpath", None):
        return False
    try:
        import pytest_html  # noqa: F401
    except ImportError:
        return False
    return True


def cell_html(cell: Any, spread: str) -> str:
    """The cell's figures as a small HTML block (a ``Cell``: the live object a test produced)."""
    from pytest_slamsqueeze.evaluation import verdict as vd

    runs = cell.runs
    rows = [("cell", cell.uid), ("entry", cell.entry(spread)), ("frame loss (%)", _f(cell.frame_loss_pct)),
            ("ATE (m)", _f(cell.ate_m)), ("SPE (m)", _f(cell.spe_m)), ("poses", _f(cell.poses)),
            ("CPU (mean cores)", _f(cell.cpu_mean_cores)), ("runs", str(len(runs)))]
    body = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in rows)
    run_rows = []
    for r in runs:
        reason = r.invalid_reason if r.valid is False else r.failure
        run_rows.append("<tr>" + "".join(f"<td>{escape(str(x))}</td>" for x in (
            f"r{r.labels.get('repeat', '?')}", "invalid" if r.valid is False else r.outcome, reason or "",
            f"{r.frame_loss_pct:.0f}", r.poses, "; ".join(r.warnings))) + "</tr>")
    parts = [f'<div class="slamsqueeze-cell"><table class="slamsqueeze-figures">{body}</table>',
             "<table class=\"slamsqueeze-runs\"><tr><th>run</th><th>outcome</th><th>reason</th><th>loss %</th>"
             "<th>poses</th><th>warnings</th></tr>" + "".join(run_rows) + "</table>"]
    for label in ("ab", "comparison"):
        cmp = cell.labels.get(label)
        if not cmp:
            continue
        lines = [f"{escape(str(cmp.get('summary', '')))}"]
        for data in cmp.get("verdicts") or []:
            v = vd.to_verdict(data)
            lines.append(f"{escape(v.metric)}: {escape(v.line())}")
        parts.append(f"<p><b>{'A/B' if label == 'ab' else 'baseline'}:</b> " + "<br>".join(lines) + "</p>")
    parts.append("</div>")
    return "".join(parts)


def _f(v: Any) -> str:
    return "–" if v is None else f"{v:.4g}"


def run_plots(cell: Any, drawn: str) -> list[Path]:
    """The cell's run plots that ``--squeeze-plots`` asks for, drawn now into each run's folder."""
    if drawn == "none":
        return []
    from pytest_slamsqueeze.reporting.plotkit import RunFolder
    from pytest_slamsqueeze.reporting.plots import _draw_run, worth_a_look

    out: list[Path] = []
    for k, r in enumerate(cell.runs, 1):
        summary = r.artifacts.get("summary")
        if not summary:
            continue
        run = RunFolder(Path(summary).parent, r.to_dict(), cell.key, cell.column, int(r.labels.get("repeat") or k))
        if drawn == "failed" and not worth_a_look(run):
            continue
        paths, _ = _draw_run(run)
        out += paths
    return out


def attach(item: Any, report: Any) -> None:
    """Add the cell's extras to ``report`` once per test (see the module's docstring)."""
    if report.when not in ("setup", "call") or getattr(item, ATTACHED, False):
        return
    cell = getattr(item, "_slamsqueeze_cell", None)
    if cell is None or not wanted(item.config):
        return
    setattr(item, ATTACHED, True)
    from pytest_html import extras

    from pytest_slamsqueeze.surface.session import STASH

    settings = item.config.stash[STASH].settings
    found = list(getattr(report, "extras", None) or [])
    found.append(extras.html(cell_html(cell, settings["spread"])))
    for path in run_plots(cell, settings["plots"]):
        try:
            data = base64.b64encode(path.read_bytes()).decode("ascii")
        except OSError:
            continue
        found.append(extras.png(data, name=f"{path.parent.parent.name}/{path.parent.name}/{path.name}"))
    report.extras = found
