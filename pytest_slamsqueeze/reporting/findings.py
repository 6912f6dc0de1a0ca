"""The findings report: the paper's findings against a session's cells, as text, Markdown and JSON.

``write(results_dir, ctx)`` evaluates the findings on the cell files (never on
live objects, so xdist workers' cells count and ``slamsqueeze report DIR``
gives the same report), writes ``findings.md`` and ``findings.json`` and
returns the outcomes. The context (host cores, GPU, installed systems, skip
reasons) is stored in ``findings.json``, so a re-render decides the same way.
A check that raises is an error, not a verdict: ``write`` still writes the
findings that could be checked, with the error in both files, then raises
``FindingCheckError`` again so the caller fails loudly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.evaluation.findings import (
    METHOD,
    NOT_REPRODUCED,
    REPRODUCED,
    UNDECIDABLE,
    Context,
    FindingCheckError,
    Outcome,
    evaluate,
)
from pytest_slamsqueeze.reporting.tables import load_cells
from pytest_slamsqueeze.evaluation.results import not_quiet

MARK = {REPRODUCED: "reproduced", NOT_REPRODUCED: "NOT reproduced", UNDECIDABLE: "not decidable"}


def counts(outcomes: list[Outcome]) -> str:
    n = {v: sum(o.verdict == v for o in outcomes) for v in MARK}
    return (f"{n[REPRODUCED]} reproduced, {n[NOT_REPRODUCED]} not reproduced, "
            f"{n[UNDECIDABLE]} not decidable here")


def render_text(outcomes: list[Outcome], ctx: Context | None = None) -> str:
    lines = [f"Paper findings: {counts(outcomes)}"]
    if ctx is not None and ctx.busy():
        lines.append(f"caveat: {ctx.busy()}")
    for o in outcomes:
        lines.append(f"{o.id:<5} {MARK[o.verdict]:<15} {o.title}")
        if o.reason:
            lines.append(f"      {'why' if o.verdict == UNDECIDABLE else 'so'}: {o.reason}")
        for m in o.measured:
            lines.append(f"      measured: {m}")
        if o.verdict != UNDECIDABLE or o.measured:
            lines.append(f"      paper: {o.paper}")
    return "\n".join(lines)


def render_markdown(outcomes: list[Outcome], ctx: Context | None = None) -> str:
    caveat = [f"Caveat: {ctx.busy()}.", ""] if ctx is not None and ctx.busy() else []
    lines = ["# Paper findings", "", counts(outcomes) + ".", "", *caveat,
             "| finding | verdict | statement | measured | paper |", "|---|---|---|---|---|"]
    for o in outcomes:
        measured = "<br>".join(_md(m) for m in ([o.reason] if o.reason else []) + o.measured)
        lines.append(f"| {o.id} | {MARK[o.verdict]} | {_md(o.title)} | {measured} | {_md(o.paper)} |")
    lines += ["", "## Criteria", "", _md(METHOD), ""]
    lines += [f"- **{o.id}**: {_md(o.criterion)}" for o in outcomes]
    return "\n".join(lines) + "\n"


def render_errors(error: FindingCheckError) -> str:
    """The findings whose check raised, for the top of findings.md: not verdicts, bugs to fix."""
    lines = ["## Errors", "", "These checks raised; they are errors to fix (in the check or the cell files), "
             "not verdicts:", ""]
    lines += [f"- **{fid}**: `{type(exc).__name__}: {_md(str(exc))}`" for fid, exc in error.errors.items()]
    return "\n".join(lines) + "\n"


def _md(s: str) -> str:
    return s.replace("|", "\\|")


def write(results_dir: Path, ctx: Context | None = None) -> list[Outcome]:
    """Evaluate on ``results_dir/cells``; write findings.md and findings.json; return the outcomes.

    The caveat's counts of runs the quiet-host check marked are taken here, from the very cells
    evaluated, into ``ctx`` (the caller's object, so what it renders afterwards says the same).
    """
    results_dir = Path(results_dir)
    if ctx is None:
        ctx = stored_context(results_dir)
    cells = load_cells(results_dir)
    ctx.not_quiet_runs, ctx.checked_runs = quiet_counts(cells)
    try:
        outcomes = evaluate(cells, ctx)
    except FindingCheckError as exc:
        _write(results_dir, exc.outcomes, ctx, exc)
        raise
    _write(results_dir, outcomes, ctx, None)
    return outcomes


def _write(results_dir: Path, outcomes: list[Outcome], ctx: Context, error: FindingCheckError | None) -> None:
    md = render_markdown(outcomes, ctx)
    data: dict[str, Any] = {"context": ctx.to_dict(), "summary": counts(outcomes), "caveat": ctx.busy(),
                            "findings": [o.to_dict() for o in outcomes]}
    if error is not None:
        md = md.replace("\n\n", "\n\n" + render_errors(error) + "\n", 1)
        data["errors"] = {fid: f"{type(exc).__name__}: {exc}" for fid, exc in error.errors.items()}
    (results_dir / "findings.md").write_text(md)
    (results_dir / "findings.json").write_text(json.dumps(data, indent=2, sort_keys=True))


def quiet_counts(cells: list[dict[str, Any]]) -> tuple[int, int]:
    """(runs with the quiet-host warning, runs) over the cells' runs."""
    warnings = [r.get("warnings") or [] for c in cells for r in c.get("run_results") or []]
    return sum(not_quiet(ws) for ws in warnings), len(warnings)


def stored_context(results_dir: Path) -> Context:
    """The context an earlier ``write`` stored, else an empty one (host unknown)."""
    try:
        return Context.from_dict(json.loads((Path(results_dir) / "findings.json").read_text()).get("context"))
    except (OSError, ValueError, TypeError, AttributeError):
        return Context()


FINDINGS_FILE = "slamsqueeze/findings"


def failure_reports(nodeid: str, text: str) -> list[Any]:
    """The pytest reports of one failed testcase (setup, call, teardown) for what fails a session as a whole."""
    from pytest import TestReport

    base = dict(nodeid=nodeid, location=(nodeid.split("::")[0], 0, nodeid), keywords={}, sections=[],
                duration=0.0, user_properties=[])
    return [TestReport(outcome=outcome, when=when, longrepr=longrepr, **base)
            for when, outcome, longrepr in (("setup", "passed", None), ("call", "failed", text),
                                            ("teardown", "passed", None))]


def junit_reports(outcomes: list[Outcome], xunit2: bool = False) -> tuple[list[tuple[str, str]], list[Any]]:
    """(suite properties, pytest reports) of one JUnit testcase per finding: passed (reproduced), failed (not
    reproduced), skipped (not decidable, the reason as the skip message). Under xunit2 a testcase has no
    properties, so they go on the suite, named ``<test id>|slam.*``."""
    from pytest import TestReport

    suite_props: list[tuple[str, str]] = []
    reports: list[Any] = []
    for o in outcomes:
        nodeid = f"{FINDINGS_FILE}::{o.experiment}::finding_{o.id.replace('.', '_')}"
        props = [("slam.finding", o.id), ("slam.verdict", o.verdict), ("slam.statement", o.title),
                 ("slam.criterion", o.criterion), ("slam.paper", o.paper), ("slam.measured", " | ".join(o.measured))]
        if o.reason:
            props.append(("slam.reason", o.reason))
        if xunit2:
            suite_props += [(f"{nodeid}|{name}", value) for name, value in props]
            props = []
        base = dict(nodeid=nodeid, location=(FINDINGS_FILE, 0, o.id), keywords={o.id: 1}, sections=[],
                    duration=0.0, user_properties=props)
        if o.verdict == UNDECIDABLE:
            reports.append(TestReport(outcome="skipped", when="setup",
                                      longrepr=(FINDINGS_FILE, 0, f"Skipped: {o.reason}"), **base))
        else:
            detail = "\n".join([o.title, f"criterion: {o.criterion}"] + [f"measured: {m}" for m in o.measured]
                               + [f"paper: {o.paper}"] + ([f"so: {o.reason}"] if o.reason else []))
            reports += [TestReport(outcome="passed", when="setup", longrepr=None, **base),
                        TestReport(outcome="failed" if o.verdict == NOT_REPRODUCED else "passed", when="call",
                                   longrepr=f"not reproduced: {detail}" if o.verdict == NOT_REPRODUCED else None,
                                   **base)]
        reports.append(TestReport(outcome="passed", when="teardown", longrepr=None, **base))
    return suite_props, reports
