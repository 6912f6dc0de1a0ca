"""``report.html``: one self-contained page of a results folder, readable offline from a CI artifact.

``write_html(results_dir)`` reads only the folder (``cells/*.json``, ``skips/``,
``plots/*.png``, the run folders' PNGs and logs, ``findings.json``,
``merge.json``), so a session's end, ``slamsqueeze report DIR`` and
``slamsqueeze merge`` write the same page from the same files. The page holds:
the header (session or merge, hosts, when the runs ran, the cells' settings,
counts linking to the sections), per experiment the table with its spread
(the entries ``tables.entry`` gives, so the numbers are those of
``tables/*.md``) and its metrics plot, every failed or invalid run with its
reason (and its runner log's tail), the A/B or baseline comparisons (verdict,
effect, interval, tolerance, p, level, the repeats a side it needs), the host
warnings (quiet-host marks, the findings' caveat; a merge's notes are in the
header), the paper's findings with their numbers, the skipped points, and
every plot inline.

Self-contained: images are ``data:image/png;base64`` URIs, the style is
inline, nothing names an external URL. A few lines of inline script only
mark the body ``data-images="loaded"`` once every image has decoded (what a
browser test reads back); the page needs no script to be read. The output is
deterministic (sorted, no time of rendering, no absolute paths), so merging
the same folders twice gives the same bytes, and a session's page and the
page of its folder split and merged back differ only in their header.
"""

from __future__ import annotations

import base64
from datetime import datetime, timezone
from html import escape
from pathlib import Path
from typing import Any, Iterable

from pytest_slamsqueeze.core.files import read_json
from pytest_slamsqueeze.evaluation.results import SPREADS
from pytest_slamsqueeze.reporting.tables import CROSS, SPREAD_TEXT, Table, entry, load_cells, not_quiet, tables

FILE = "report.html"
LOG_TAIL_LINES = 20

STYLE = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1d232a;background:#fff}
header,section{padding:8px 24px}
header{background:#f1f4f8;border-bottom:1px solid #d4dbe3}
h1{font-size:22px;margin:8px 0}h2{font-size:18px;border-bottom:1px solid #d4dbe3;padding-bottom:2px;margin-top:22px}
h3{font-size:15px;margin:16px 0 6px}
table{border-collapse:collapse;margin:6px 0 10px}
th,td{border:1px solid #c9d1da;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#eef1f5}
td.entry{font-family:ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;white-space:nowrap}
.failed{background:#fde8e8}.warn{background:#fff6dc}.ok{background:#e8f6ec}
.regressed{background:#fde8e8;font-weight:600}.improved{background:#e8f6ec}.inconclusive{background:#fff6dc}
.notes{color:#4a5561;margin:2px 0 0 0;padding-left:18px}
pre{background:#f6f8fa;border:1px solid #d4dbe3;padding:6px 8px;overflow-x:auto;font-size:12px}
figure{display:inline-block;margin:4px 10px 10px 0;vertical-align:top}
figure img{max-width:680px;border:1px solid #d4dbe3}
figcaption{font-size:12px;color:#4a5561}
dl.facts{display:grid;grid-template-columns:max-content auto;gap:2px 14px;margin:6px 0}
dl.facts dt{font-weight:600}dl.facts dd{margin:0}
.muted{color:#6b7682}
a{color:#1a5fb4}
"""

# sets data-images on <body> once every <img> has decoded: "loaded", or "broken: N" (what a browser test reads)
SCRIPT = """
(function(){
  function check(){
    var imgs=[].slice.call(document.images);
    var pending=imgs.filter(function(i){return !i.complete;});
    if(pending.length){return setTimeout(check,20);}
    var broken=imgs.filter(function(i){return !(i.naturalWidth>0);}).length;
    document.body.setAttribute('data-image-count',String(imgs.length));
    document.body.setAttribute('data-images',broken?('broken: '+broken):'loaded');
  }
  if(document.readyState==='complete'){check();}else{window.addEventListener('load',check);}
})();
"""


# -- reading the folder ------------------------------------------------------------------------
def stored_spread(results_dir: Path) -> str:
    """The spread the folder's Markdown tables were written with (``tables.SPREAD_TEXT``), else ``pm``."""
    for path in sorted((Path(results_dir) / "tables").glob("*.md")):
        try:
            text = path.read_text()
        except OSError:
            continue
        for name in ("pm", "range"):
            if SPREAD_TEXT[name] in text:
                return name
        return "none"
    return "pm"


def _rel(results_dir: Path, path: Path) -> str:
    try:
        return str(path.relative_to(results_dir))
    except ValueError:
        return path.name


def _runs_folder(results_dir: Path, cell: dict[str, Any], run: dict[str, Any], k: int) -> Path | None:
    """A run's folder inside ``results_dir`` (found relative to it, as the plots are)."""
    from pytest_slamsqueeze.reporting.plots import _run_dir

    repeat = (run.get("labels") or {}).get("repeat") or k
    return _run_dir(results_dir, str(cell.get("key", "")), run, int(repeat))


def _img(path: Path, alt: str) -> str:
    try:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
    except OSError:
        return ""
    return f'<img alt="{escape(alt)}" src="data:image/png;base64,{data}">'


def _figure(results_dir: Path, path: Path) -> str:
    rel = _rel(results_dir, path)
    img = _img(path, rel)
    return f"<figure>{img}<figcaption>{escape(rel)}</figcaption></figure>" if img else ""


def _stem(text: str) -> str:
    from pytest_slamsqueeze.reporting.plotkit import stem

    return stem(text)


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _tail(path: Path | None, lines: int = LOG_TAIL_LINES) -> str:
    if path is None or not path.is_file():
        return ""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.rstrip("\n").splitlines()[-lines:]) if text.strip() else ""


def _table(head: list[str], rows: Iterable[tuple[list[str], str]], cls: str = "") -> str:
    """Rows of already-escaped cell HTML, each with a row class."""
    out = [f"<table{_class(cls)}><thead><tr>" + "".join(f"<th>{escape(h)}</th>" for h in head)
           + "</tr></thead><tbody>"]
    for cells, row_cls in rows:
        out.append(f"<tr{_class(row_cls)}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _class(name: str) -> str:
    return f' class="{escape(name)}"' if name else ""


def _ul(items: Iterable[str]) -> str:
    items = list(items)
    return "<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>" if items else ""


# -- sections --------------------------------------------------------------------------------------
def _when(results_dir: Path, cells: list[dict[str, Any]]) -> str:
    """When the runs ran, from the times of the run folders' own files (a merge copies them with their times):
    the run spec is written as a run starts, the events as it goes (the summary is rewritten at the
    session's end, by the host-speed judgement)."""
    stamps = []
    for cell in cells:
        for k, run in enumerate(cell.get("run_results") or [], 1):
            folder = _runs_folder(results_dir, cell, run, k)
            for name in ("spec.json", "events.csv"):
                if folder is not None and (folder / name).is_file():
                    stamps.append((folder / name).stat().st_mtime)
    if not stamps:
        return "not recorded (no run folder)"
    first, last = (datetime.fromtimestamp(t, timezone.utc).strftime("%Y-%m-%d %H:%M") for t in (min(stamps), max(stamps)))
    return f"{first} UTC" if first == last else f"{first} to {last} UTC"


def _values(cells: list[dict[str, Any]], get: Any) -> str:
    seen = sorted({str(v) for c in cells if (v := get(c)) not in (None, "", {})})
    return ", ".join(seen) if seen else "–"


def header(results_dir: Path, cells: list[dict[str, Any]], spread: str) -> str:
    merge = read_json(results_dir / "merge.json")
    if merge:
        inputs = merge.get("inputs") or []
        kind = (f"merge of {len(inputs)} results folder(s): "
                + "; ".join(f"{Path(str(i.get('folder'))).name} (host {i.get('host')}, {i.get('cells')} cell(s)"
                            + (f", shard {i['shard']}" if i.get("shard") else "") + ")" for i in inputs))
    else:
        shard = read_json(results_dir / "shard.json")
        kind = ("shard " + f"{shard.get('shard')}/{shard.get('of')} of a session" if "shard" in shard
                else "session")

    def fp_env(c: dict[str, Any]) -> str | None:
        env = ((c.get("labels") or {}).get("fingerprint") or {}).get("environment") or {}
        host = (c.get("labels") or {}).get("host") or "this host"
        if not env:
            return str(host) if (c.get("labels") or {}).get("host") else None
        return f"{host}: {env.get('cpu_model', '?')}, {env.get('host_cores', '?')} cores, kernel {env.get('kernel', '?')}"

    runs = sum(len(c.get("run_results") or []) for c in cells)

    def variant(c: dict[str, Any]) -> str | None:
        v = (c.get("labels") or {}).get("fingerprint", {}).get("subject", {}).get("variant")
        return v

    facts = [
        ("results", kind),
        ("hosts", _values(cells, fp_env)),
        ("runs ran", _when(results_dir, cells)),
        ("cells", f"{len(cells)} cell(s), {runs} run(s)"),
        ("experiments", _values(cells, lambda c: (c.get("labels") or {}).get("experiment") or "results")),
        ("systems", _values(cells, lambda c: c.get("system"))),
        ("datasets", _values(cells, lambda c: c.get("dataset"))),
        ("repeats", _values(cells, lambda c: (c.get("labels") or {}).get("repeats"))),
        ("camera rate (Hz)", _values(cells, lambda c: (c.get("labels") or {}).get("rate_hz"))),
        ("buffer", _values(cells, lambda c: (f"{(c.get('labels') or {}).get('capacity')} frames, "
                                             f"{(c.get('labels') or {}).get('policy')}")
                           if (c.get("labels") or {}).get("capacity") is not None else None)),
        ("runtime", _values(cells, lambda c: (c.get("labels") or {}).get("runtime"))),
        ("variants", _values(cells, variant)),
        ("spread", {"pm": "mean ± standard deviation over the repeats", "range": "lowest–highest over the repeats",
                    "none": "none (means)"}[spread]),
    ]
    dl = "".join(f"<dt>{escape(k)}</dt><dd>{escape(v)}</dd>" for k, v in facts)
    dl += f"<dt>at a glance</dt><dd>{glance(results_dir, cells)}</dd>"
    notes = [str(n) for key in ("duplicates", "dropped", "warnings") for n in merge.get(key) or []]
    return (f"<header><h1>slamsqueeze report</h1><dl class=\"facts\">{dl}</dl>"
            + (f"<p>Merge notes:</p>{_ul(escape(n) for n in notes)}" if notes else "") + "</header>")


def glance(results_dir: Path, cells: list[dict[str, Any]]) -> str:
    """One line of counts, each linking to its section (links inside the page only)."""
    runs = [r for c in cells for r in c.get("run_results") or []]
    failed = sum(r.get("outcome") != "succeeded" and r.get("valid") is not False for r in runs)
    invalid = sum(r.get("valid") is False for r in runs)
    warned = sum(bool(r.get("warnings")) for r in runs)
    verdicts = [v.get("verdict") for c in cells for label in ("ab", "comparison")
                for v in ((c.get("labels") or {}).get(label) or {}).get("verdicts") or []]
    findings = read_json(results_dir / "findings.json")
    parts = [f'<a href="#failures">{failed} failed and {invalid} invalid run(s)</a>',
             f'<a href="#warnings">{warned} run(s) with a warning</a>']
    if verdicts:
        parts.append(f'<a href="#comparisons">{len(verdicts)} comparison(s), '
                     f'{verdicts.count("regressed")} regressed</a>')
    if findings.get("summary"):
        parts.append(f'<a href="#findings">findings: {escape(str(findings["summary"]))}</a>')
    parts.append('<a href="#plots">plots</a>')
    return "; ".join(parts)


def _cell_class(cell: dict[str, Any] | None) -> str:
    if cell is None:
        return ""
    if cell.get("failed") or any(r.get("valid") is False for r in cell.get("run_results") or []):
        return "failed"
    return "warn" if not_quiet(cell) else "ok"


def table_html(table: Table, spread: str) -> str:
    """The experiment's table: the same rows, columns and entries as ``tables.render_markdown``."""
    head = ["system"] + table.columns
    rows = []
    for row, cells in sorted(table.rows.items()):
        tds = [escape(row)]
        for col in table.columns:
            cell = cells.get(col)
            text = entry(cell, spread)
            title = f' title="{escape(str(cell.get("uid") or cell.get("key")))}"' if cell else ""
            tds.append(f'<td class="entry {_cell_class(cell)}"{title}>{escape(text)}</td>')
        rows.append("<tr><td>" + tds[0] + "</td>" + "".join(tds[1:]) + "</tr>")
    caption = (f"Entry: frame loss (%) / ATE (m) / SPE (m) [K]; {CROSS} marks a failed cell"
               + SPREAD_TEXT[spread] + ".")
    return (f"<p class=\"muted\">{escape(caption)}</p><table class=\"results\"><thead><tr>"
            + "".join(f"<th>{escape(h)}</th>" for h in head) + "</tr></thead><tbody>" + "".join(rows)
            + "</tbody></table>" + (f"<ul class=\"notes\">{''.join(f'<li>{escape(n)}</li>' for n in table.notes)}</ul>"
                                   if table.notes else ""))


def tables_section(results_dir: Path, cells: list[dict[str, Any]], spread: str, shown: set[Path]) -> str:
    from pytest_slamsqueeze.reporting.report import phase_table

    parts = ["<section id=\"tables\"><h2>Tables</h2>"]
    every = tables(cells)
    if not every:
        parts.append("<p>No cells.</p>")
    for table in every:
        parts.append(f"<h3>{escape(table.title)}</h3>")
        parts.append(table_html(table, spread))
        plot = results_dir / "plots" / f"{_stem(f'{table.experiment}-{table.dataset}')}-metrics.png"
        if plot.is_file():
            parts.append(_figure(results_dir, plot))
            shown.add(plot)
    phases = phase_table(cells)
    if phases:
        parts.append(f"<h3>Phases</h3><pre>{escape(phases)}</pre>")
    parts.append("</section>")
    return "".join(parts)


def budgets_section(results_dir: Path, shown: set[Path]) -> str:
    """The least-budget searches (reporting/frontier.py): the ranking, each search's line and its plot."""
    from pytest_slamsqueeze.reporting import frontier

    searches = frontier.load_searches(results_dir)
    if not searches:
        return ""
    rows = []
    for rec in searches:
        s = rec["search"]
        least = "none" if s.get("budget") is None else f"{s['budget']:g} {s['unit']}"
        cls = "ok" if s.get("budget") is not None and s.get("resolved") else ("failed" if s.get("budget") is None
                                                                             else "warn")
        cells = [frontier.who(rec, searches), str(rec.get("setting")), " and ".join(s["thresholds"]),
                 least, f"({s.get('below') or 0:g}, {s['budget']:g}]" if s.get("budget") is not None else "",
                 str(len(s.get("probes") or [])), str(s.get("runs")),
                 ", ".join(f"{v:g}" for v in s.get("undecided") or []) or "-"]
        rows.append(([escape(c) for c in cells], cls))
    parts = ["<section id=\"budgets\"><h2>Least budgets</h2>",
             _table(["system", "setting", "thresholds", "least", "bracket", "probes", "runs", "undecided at"], rows,
                    "budgets")]
    for rec in searches:
        parts.append(f"<p>{escape(rec['file'])}: {escape(rec['search'].get('line', ''))}</p>")
        plot = frontier.plot_path(results_dir, rec)
        if plot.is_file():
            parts.append(_figure(results_dir, plot))
            shown.add(plot)
    parts.append("</section>")
    return "".join(parts)


def comparisons_section(cells: list[dict[str, Any]]) -> str:
    from pytest_slamsqueeze.evaluation import verdict as vd

    parts: list[str] = []
    for label, head in (("ab", "Interleaved A/B comparisons"), ("comparison", "Comparisons with the baseline")):
        compared = sorted((c for c in cells if (c.get("labels") or {}).get(label)),
                          key=lambda c: str(c.get("uid") or c["key"]))
        if not compared:
            continue
        parts.append(f"<h3>{escape(head)}</h3>")
        rows: list[tuple[list[str], str]] = []
        counts = {w: 0 for w in vd.VERDICTS}
        for c in compared:
            cmp = c["labels"][label]
            sides = cmp.get("sides") or ["A", "B"]
            summary = str(cmp.get("summary", ""))
            extra = [f"caution: {', '.join(cmp['cautions'])}"] if cmp.get("cautions") else []
            extra += [f"changed: {', '.join(cmp['changes'])}"] if cmp.get("changes") else []
            for data in cmp.get("verdicts") or []:
                v = vd.to_verdict(data)
                counts[v.verdict] = counts.get(v.verdict, 0) + 1
                needs = ("" if v.needs is None else (f"more than {vd.MAX_REPEATS_SAID}" if v.needs > vd.MAX_REPEATS_SAID
                                                     else str(v.needs)))
                u = v.unit
                interval = (f"[{v.lo:+.4g}, {v.hi:+.4g}]{u} ({vd._level(v.level_pct)})"
                            if v.lo is not None and v.hi is not None else "–")
                rows.append(([
                    escape(str(c.get("uid") or c["key"])), escape(f"{sides[0]} → {sides[1]}"), escape(v.metric),
                    f"<b>{escape(v.verdict.upper() if v.verdict == vd.REGRESSED else v.verdict)}</b>",
                    escape(f"{_fmt(v.mean_a)}{u} (n={v.n_a})" if v.mean_a is not None else f"– (n={v.n_a})"),
                    escape(f"{_fmt(v.mean_b)}{u} (n={v.n_b})" if v.mean_b is not None else f"– (n={v.n_b})"),
                    escape(f"{v.effect:+.4g}{u}" if v.effect is not None else "–"), escape(interval),
                    escape(f"{v.tolerance:g}{u}" if v.tolerance else "–"), escape(_fmt(v.p, 3)),
                    escape(_fmt(v.alpha, 3)), escape(needs or "–"),
                    escape("; ".join(x for x in [v.reason or "", summary] + extra if x)),
                ], v.verdict.replace(" ", "-")))
            if cmp.get("mismatches"):
                rows.append(([escape(str(c.get("uid") or c["key"])), escape(f"{sides[0]} → {sides[1]}"), "identity",
                              "<b>NOT COMPARED</b>"] + ["–"] * 8 + [escape(summary)], "regressed"))
        parts.append(_table(["cell", "sides", "metric", "verdict", "A: mean", "B: mean", "effect (B − A)",
                             "interval", "tolerance", "p", "level", "needs (repeats a side)", "notes"], rows,
                            "comparisons"))
        parts.append("<p>" + escape(f"{sum(counts.values())} comparisons: "
                                    + ", ".join(f"{n} {w}" for w, n in counts.items() if n)) + "</p>")
        lines = "\n".join(f"{c.get('uid') or c['key']}: {c['labels'][label].get('summary', '')}\n"
                          + "\n".join(f"  {ln.strip()}" for ln in c["labels"][label].get("lines") or [])
                          for c in compared)
        parts.append(f"<details><summary>the comparisons as the terminal printed them</summary><pre>{escape(lines)}"
                     "</pre></details>")
    if not parts:
        return ""
    return "<section id=\"comparisons\"><h2>Comparisons</h2>" + "".join(parts) + "</section>"


def findings_section(results_dir: Path) -> str:
    data = read_json(results_dir / "findings.json")
    if not data:
        return ("<section id=\"findings\"><h2>Paper findings</h2><p>No findings.json in this folder.</p>"
                "</section>")
    parts = ["<section id=\"findings\"><h2>Paper findings</h2>", f"<p>{escape(str(data.get('summary', '')))}</p>"]
    if data.get("caveat"):
        parts.append(f"<p class=\"warn\">Caveat: {escape(str(data['caveat']))}</p>")
    if data.get("errors"):
        parts.append("<p class=\"failed\">These checks raised (errors to fix, not verdicts):</p>"
                     + _ul(f"<b>{escape(k)}</b>: {escape(str(v))}" for k, v in sorted(data["errors"].items())))
    rows = []
    for f in data.get("findings") or []:
        verdict = str(f.get("verdict", ""))
        cls = {"reproduced": "ok", "not reproduced": "failed"}.get(verdict, "")
        measured = [escape(str(f["reason"]))] if f.get("reason") else []
        measured += [f"measured: {escape(str(m))}" for m in f.get("measured") or []]
        rows.append(([escape(str(f.get("id", ""))), f"<b>{escape(verdict)}</b>", escape(str(f.get("title", ""))),
                      "<br>".join(measured), escape(str(f.get("paper", ""))),
                      f"<details><summary>criterion</summary>{escape(str(f.get('criterion', '')))}</details>"], cls))
    parts.append(_table(["finding", "verdict", "statement", "measured", "paper", "criterion"], rows, "findings"))
    parts.append("</section>")
    return "".join(parts)


def failures_section(results_dir: Path, cells: list[dict[str, Any]]) -> str:
    rows = []
    for cell in sorted(cells, key=lambda c: str(c.get("uid") or c["key"])):
        for k, run in enumerate(cell.get("run_results") or [], 1):
            invalid = run.get("valid") is False
            if run.get("outcome") == "succeeded" and not invalid:
                continue
            labels = run.get("labels") or {}
            reason = run.get("invalid_reason") if invalid else run.get("failure")
            folder = _runs_folder(results_dir, cell, run, k)
            log = _tail(folder / "runner.log" if folder else None)
            where = escape(_rel(results_dir, folder)) if folder else "–"
            rows.append(([
                escape(str(cell.get("uid") or cell["key"])), escape(f"r{labels.get('repeat') or k}"),
                escape("invalid" if invalid else str(run.get("outcome", "failed"))),
                escape(str(reason or "no reason recorded")),
                escape(f"{run.get('delivered', '?')}/{run.get('selected', '?')} delivered, {run.get('dropped', '?')} "
                       f"dropped, {run.get('poses', '?')} poses"),
                where + (f"<details><summary>runner.log (last lines)</summary><pre>{escape(log)}</pre></details>"
                         if log else ""),
            ], "failed"))
    body = (_table(["cell", "run", "outcome", "reason", "frames", "run folder"], rows, "failures") if rows
            else "<p>Every run succeeded and was valid.</p>")
    return f"<section id=\"failures\"><h2>Failed and invalid runs</h2>{body}</section>"


def warnings_section(results_dir: Path, cells: list[dict[str, Any]]) -> str:
    rows = []
    for cell in sorted(cells, key=lambda c: str(c.get("uid") or c["key"])):
        for k, run in enumerate(cell.get("run_results") or [], 1):
            for w in run.get("warnings") or []:
                labels = run.get("labels") or {}
                rows.append(([escape(str(cell.get("uid") or cell["key"])), escape(f"r{labels.get('repeat') or k}"),
                              escape(str(w))], "warn"))
    data = read_json(results_dir / "findings.json")
    caveat = data.get("caveat")
    parts = ["<section id=\"warnings\"><h2>Host warnings</h2>"]
    if caveat:
        parts.append(f"<p class=\"warn\">{escape(str(caveat))}</p>")
    parts.append(_table(["cell", "run", "warning"], rows, "warnings") if rows else "<p>No run carried a warning.</p>")
    parts.append("</section>")
    return "".join(parts)


def skips_section(results_dir: Path) -> str:
    rows = []
    for path in sorted((results_dir / "skips").glob("*.json")):
        data = read_json(path)
        if data:
            rows.append(([escape(str(data.get(k, ""))) for k in ("experiment", "system", "sensor", "column", "reason")],
                         ""))
    if not rows:
        return ""
    return ("<section id=\"skips\"><h2>Skipped</h2>"
            + _table(["experiment", "system", "sensor", "column", "reason"], rows, "skips") + "</section>")


def plots_section(results_dir: Path, cells: list[dict[str, Any]], shown: set[Path]) -> str:
    parts = ["<section id=\"plots\"><h2>Plots</h2>"]
    rest = [p for p in sorted((results_dir / "plots").glob("*.png")) if p not in shown]
    if rest:
        parts.append("<h3>Experiments</h3>" + "".join(_figure(results_dir, p) for p in rest))
    seen: set[Path] = set()
    runs = []
    for cell in sorted(cells, key=lambda c: str(c.get("uid") or c["key"])):
        for k, run in enumerate(cell.get("run_results") or [], 1):
            folder = _runs_folder(results_dir, cell, run, k)
            if folder is None or folder in seen:
                continue
            seen.add(folder)
            pngs = sorted(folder.glob("*.png"))
            if pngs:
                outcome = "invalid" if run.get("valid") is False else str(run.get("outcome", ""))
                runs.append(f"<h3>{escape(str(cell.get('uid') or cell['key']))} "
                            f"r{escape(str((run.get('labels') or {}).get('repeat') or k))} ({escape(outcome)})</h3>"
                            + "".join(_figure(results_dir, p) for p in pngs))
    for folder in sorted((results_dir / "runs").glob("*/*")):  # run folders no cell names (a session cut short)
        if folder.is_dir() and folder not in seen and (pngs := sorted(folder.glob("*.png"))):
            runs.append(f"<h3>{escape(_rel(results_dir, folder))} (no cell)</h3>"
                        + "".join(_figure(results_dir, p) for p in pngs))
    parts += ["<h3 class=\"muted\">Runs</h3>"] + runs if runs else []
    if not rest and not runs:
        parts.append("<p>No plots in this folder (drawn with --squeeze-plots none?).</p>")
    parts.append("</section>")
    return "".join(parts)


# -- the page --------------------------------------------------------------------------------------
def render_html(results_dir: Path, spread: str | None = None) -> str:
    results_dir = Path(results_dir)
    spread = spread or stored_spread(results_dir)
    if spread not in SPREADS:
        raise ValueError(f"spread: {spread!r} is not one of {', '.join(SPREADS)}")
    cells = load_cells(results_dir)
    shown: set[Path] = set()
    body = [
        header(results_dir, cells, spread),
        "<main>",
        tables_section(results_dir, cells, spread, shown),
        budgets_section(results_dir, shown),
        failures_section(results_dir, cells),
        comparisons_section(cells),
        warnings_section(results_dir, cells),
        findings_section(results_dir),
        skips_section(results_dir),
        plots_section(results_dir, cells, shown),
        "</main>",
    ]
    title = "slamsqueeze report: " + ", ".join(t.title for t in tables(cells)) if cells else "slamsqueeze report"
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width\"><title>{escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>\n" + "\n".join(b for b in body if b)
            + f"\n<script>{SCRIPT}</script>\n</body></html>\n")


def write_html(results_dir: Path, spread: str | None = None) -> Path:
    """``<results_dir>/report.html`` from the folder's files (``spread``: that of its tables by default)."""
    results_dir = Path(results_dir)
    path = results_dir / FILE
    path.write_text(render_html(results_dir, spread), encoding="utf-8")
    return path

