"""The budget frontier: what each least-budget search found, at a glance.

Read from ``budgets/*.json`` (written by ``surface/budget_search.py``, one per
search), so ``slamsqueeze report DIR`` redraws them from a copied folder:

* ``tables/budget-frontier.md`` and ``.csv``: per search, each probe (budget,
  runs, decision, and frame loss / ATE / SPE / K as mean with its 95 %
  interval over the probe's runs), the least budget and its bracket;
* ``tables/budget-ranking.md``: per question ("least cores for loss <= 10 %
  and ATE <= 0.05 m" on a dataset and setting), the systems ranked by their
  least budget, with the bracket, the probes and runs it cost, and what stayed
  undecided: the table a team picking a system for its board reads;
* ``plots/budget-<search>.png``: per search, frame loss, ATE and SPE against
  the budget, each probe a point with its interval coloured by its decision,
  the thresholds as lines and the least budget marked.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.evaluation import budget
from pytest_slamsqueeze.evaluation.gate import EVERY, SUCCEEDED

FOLDER = budget.FOLDER
#: what the frontier shows of each probe: (record field, label, unit, digits, which runs)
SHOWN = (("frame_loss_pct", "frame loss", "%", 1, EVERY), ("ate_m", "ATE", "m", 3, SUCCEEDED),
         ("spe_m", "SPE", "m", 3, SUCCEEDED), ("poses", "K", "", 0, SUCCEEDED))
#: the threshold keys drawn on each panel of the plot
PANEL_KEYS = {"frame_loss_pct": "loss", "ate_m": "ate", "spe_m": "spe"}
DECISION_COLOUR = {budget.PASS: "#2ca02c", budget.FAIL: "#d62728", budget.UNDECIDED: "#ff7f0e"}


def load_searches(results_dir: Path) -> list[dict[str, Any]]:
    """Every search record of the folder, in name order; ``file``: its file's stem (the search's uid, or
    ``uid@host`` in a merged folder where several hosts ran it), which names its plot."""
    out = []
    for path in sorted((Path(results_dir) / FOLDER).glob("*.json")):
        try:
            out.append(json.loads(path.read_text()) | {"file": path.stem})
        except (OSError, ValueError, TypeError):
            continue
    return out


def plot_path(results_dir: Path, rec: dict[str, Any]) -> Path:
    from pytest_slamsqueeze.reporting.plotkit import stem

    return Path(results_dir) / "plots" / f"budget-{stem(rec.get('file') or rec['uid'])}.png"


def who(rec: dict[str, Any], searches: list[dict[str, Any]]) -> str:
    """``system sensor``, and ``@host`` where the searches come from several hosts (a merged folder), as the
    cell tables name a merged cell."""
    several = len({str(r.get("host") or "") for r in searches}) > 1
    return f"{rec.get('system')} {rec.get('sensor')}" + (f" @{rec.get('host')}" if several else "")


def _values(probe: dict[str, Any], field: str, which: str) -> list[float | None]:
    records = [r for r in probe.get("records") or [] if r.get("valid", True) is not False]
    if which == SUCCEEDED:
        records = [r for r in records if r.get("outcome") == "succeeded"]
    return [r.get(field) for r in records]


def figure(probe: dict[str, Any], field: str, which: str, digits: int) -> str:
    """``mean [lo, hi]`` (the 95 % t-interval of the mean), ``mean`` for one run, ``×`` for none."""
    mean, lo, hi = budget.interval(_values(probe, field, which))
    if mean is None:
        return "\u00d7"
    if lo is None or hi is None:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _title(rec: dict[str, Any], searches: list[dict[str, Any]]) -> str:
    return f"{who(rec, searches)} on {rec.get('dataset')} ({rec.get('setting')})"


def _question(rec: dict[str, Any]) -> str:
    s = rec["search"]
    return f"least {budget.NOUN.get(s['axis'], s['axis'])} for {' and '.join(s['thresholds'])}"


def _probes_sorted(rec: dict[str, Any]) -> list[dict[str, Any]]:
    return sorted(rec["search"].get("probes") or [], key=lambda p: p["value"])


def frontier_markdown(searches: list[dict[str, Any]]) -> str:
    parts = ["# Budget frontier", "",
             "Each probe's figures are the mean and its 95 % interval over the probe's runs (frame loss: every "
             "valid run; ATE, SPE, K: the succeeded ones); the decision is at the search's own level "
             "(its alpha over every test the search could make). \u00d7: undefined (no run succeeded).", ""]
    for rec in searches:
        s = rec["search"]
        parts += [f"## {_title(rec, searches)}", "", s.get("line", ""), ""]
        head = [f"{s['axis']} ({s['unit']})", "runs", "decision", *(f"{label} ({unit})" if unit else label
                                                                  for _, label, unit, _, _ in SHOWN), "why"]
        parts.append("| " + " | ".join(head) + " |")
        parts.append("|" + "---|" * len(head))
        for p in _probes_sorted(rec):
            mark = " **least**" if s.get("budget") is not None and math.isclose(p["value"], s["budget"]) else ""
            row = [f"{p['value']:g}{mark}", str(p["runs"]), p["decision"],
                   *(figure(p, f, w, d) for f, _, _, d, w in SHOWN), p.get("why", "").replace("|", "/")]
            parts.append("| " + " | ".join(row) + " |")
        parts.append("")
    return "\n".join(parts)


def frontier_csv(searches: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["search", "system", "sensor", "dataset", "setting", "axis", "unit", "value", "runs", "decision",
                "least", *(f"{f}_{s}" for f, *_ in SHOWN for s in ("mean", "lo", "hi"))])
    for rec in searches:
        s = rec["search"]
        for p in _probes_sorted(rec):
            least = s.get("budget") is not None and math.isclose(p["value"], s["budget"])
            figures = []
            for f, _, _, _, which in SHOWN:
                figures += ["" if v is None else f"{v:.6g}" for v in budget.interval(_values(p, f, which))]
            w.writerow([rec["uid"], rec.get("system"), rec.get("sensor"), rec.get("dataset"), rec.get("setting"),
                        s["axis"], s["unit"], f"{p['value']:g}", p["runs"], p["decision"], int(least), *figures])
    return buf.getvalue()


def ranking_markdown(searches: list[dict[str, Any]]) -> str:
    """Per question (cap, thresholds, dataset, setting): the systems from the least budget up; those whose
    search found none last."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for rec in searches:
        groups.setdefault((_question(rec), str(rec.get("dataset")), str(rec.get("setting"))), []).append(rec)
    parts = ["# Budget ranking", "",
             "The least budget is the lowest probe that met every threshold at confidence; the least budget "
             "itself lies in the bracket (highest failed probe below, least budget] at the stated confidence.",
             ""]
    for (question, dataset, setting), recs in sorted(groups.items()):
        parts += [f"## {question} ({dataset}, {setting})", ""]
        parts.append("| rank | system | least | bracket | resolved to the step | probes | runs | undecided at | wall |")
        parts.append("|---|---|---|---|---|---|---|---|---|")
        ranked = sorted(recs, key=lambda r: (r["search"].get("budget") is None, r["search"].get("budget") or 0,
                                             str(r.get("system")), str(r.get("host"))))
        for i, rec in enumerate(ranked, 1):
            s = rec["search"]
            unit = s["unit"]
            if s.get("budget") is None:
                least, bracket = f"none ({s.get('status')})", f"above {s.get('below'):g} {unit}" if s.get("below") else "?"
            else:
                least = f"{s['budget']:g} {unit}"
                bracket = f"({s.get('below') or 0:g}, {s['budget']:g}]"
            undecided = ", ".join(f"{v:g}" for v in s.get("undecided") or []) or "-"
            parts.append(f"| {i} | {who(rec, searches)} | {least} | {bracket} | "
                         f"{'yes' if s.get('resolved') else 'no'} (step {s['step']:g}) | {len(s.get('probes') or [])} | "
                         f"{s.get('runs')} | {undecided} | {s.get('wall_s', 0):.0f} s |")
        parts.append("")
    return "\n".join(parts)


def plot_search(rec: dict[str, Any], path: Path, title: str | None = None) -> Path:
    """Frame loss, ATE and SPE against the budget: each probe with its interval, thresholds, the least budget."""
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from pytest_slamsqueeze.reporting.plotkit import STYLE, save

    s = rec["search"]
    probes = _probes_sorted(rec)
    bounds = s.get("bounds") or {}
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(11.0, 3.7), layout="constrained")
        axes = fig.subplots(1, 3, sharex=True)
        for ax, (field, label, unit, _, which) in zip(axes, SHOWN[:3]):
            xs = [p["value"] for p in probes]
            means = [budget.interval(_values(p, field, which)) for p in probes]
            ax.plot([x for x, m in zip(xs, means) if m[0] is not None], [m[0] for m in means if m[0] is not None],
                    color="0.6", lw=0.8, zorder=1)
            for x, (mean, lo, hi), p in zip(xs, means, probes):
                c = DECISION_COLOUR.get(p["decision"], "0.3")
                if mean is None:  # undefined: no run succeeded
                    ax.plot([x], [0], marker="x", ms=7, mew=1.8, color=c, ls="none", zorder=3)
                    continue
                err = [[mean - lo], [hi - mean]] if lo is not None and hi is not None else None
                ax.errorbar([x], [mean], yerr=err, fmt="o", ms=4.5, color=c, capsize=3, zorder=3)
            key = PANEL_KEYS[field]
            if key in bounds:
                ax.axhline(bounds[key], color="0.25", ls="--", lw=0.9)
            if s.get("budget") is not None:
                ax.axvline(s["budget"], color="#1f77b4", lw=1.2, alpha=0.8)
                if s.get("below"):
                    ax.axvspan(s["below"], s["budget"], color="#1f77b4", alpha=0.08)
            ax.set_title(label)
            ax.set_ylabel(f"{label} ({unit})")
            ax.set_xlabel(f"{s['axis']} cap ({s['unit']})")
        handles = [Line2D([], [], ls="none", marker="o", color=c, label=f"probe: {d}") for d, c in DECISION_COLOUR.items()]
        handles += [Line2D([], [], color="0.25", ls="--", label="threshold"),
                    Line2D([], [], color="#1f77b4", label="least budget (shaded: its bracket)"),
                    Line2D([], [], ls="none", marker="x", color="0.3", label="undefined (no run succeeded)")]
        fig.legend(handles=handles, loc="outside lower center", ncols=6, frameon=False)
        fig.suptitle(f"{title or _title(rec, [rec])}: {s.get('line', '')}", fontsize=8, wrap=True)
        return save(fig, path)


def write(results_dir: Path, draw: bool = True) -> list[Path]:
    """The frontier and ranking tables and (``draw``) one plot per search; nothing when the folder holds no
    search."""
    results_dir = Path(results_dir)
    searches = load_searches(results_dir)
    if not searches:
        return []
    out = results_dir / "tables"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in (("budget-frontier.md", frontier_markdown(searches)), ("budget-frontier.csv", frontier_csv(searches)),
                       ("budget-ranking.md", ranking_markdown(searches))):
        (out / name).write_text(text)
        written.append(out / name)
    for rec in searches if draw else []:
        written.append(plot_search(rec, plot_path(results_dir, rec), _title(rec, searches)))
    return written
