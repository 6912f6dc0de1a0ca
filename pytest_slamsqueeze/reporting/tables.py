"""The paper's table: cells by row (system, sensor) and column (constraint), and its renderings.

An entry is ``loss/ATE/SPE [K]``, or ``loss / x`` for a failed cell. Cells are
the dicts a session wrote to ``cells/*.json``; the plots use the same table
model, so both show the same rows and columns.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CROSS = "\u00d7"


@dataclass
class Table:
    experiment: str
    dataset: str
    columns: list[str] = field(default_factory=list)
    rows: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)  # row -> column -> cell
    notes: list[str] = field(default_factory=list)

    @property
    def title(self) -> str:
        return f"{self.experiment} on {self.dataset}"


def load_cells(results_dir: Path) -> list[dict[str, Any]]:
    cells = []
    for path in sorted((Path(results_dir) / "cells").glob("*.json")):
        try:
            cells.append(json.loads(path.read_text()))
        except (OSError, ValueError):
            continue
    return cells


def row_label(cell: dict[str, Any]) -> str:
    sensor = cell.get("labels", {}).get("sensor")
    return f"{cell['system']} {sensor}" if sensor else cell["system"]


def column_label(cell: dict[str, Any]) -> str:
    binding = cell.get("labels", {}).get("cap_binding") or {}
    return cell["column"] + ("*" if binding and not all(binding.values()) else "")


def tables(cells: list[dict[str, Any]]) -> list[Table]:
    by_key: dict[tuple[str, str], Table] = {}
    order: dict[tuple[str, str], dict[str, int]] = {}
    for cell in cells:
        exp = cell.get("labels", {}).get("experiment") or "results"
        key = (exp, cell["dataset"])
        table = by_key.setdefault(key, Table(experiment=exp, dataset=cell["dataset"]))
        col = column_label(cell)
        order.setdefault(key, {})
        order[key][col] = min(order[key].get(col, 10**6), int(cell.get("labels", {}).get("column_index", 0)))
        table.rows.setdefault(row_label(cell), {})[col] = cell
        if col.endswith("*"):
            note = "* cap above this host's cores: not binding"
            if note not in table.notes:
                table.notes.append(note)
    for key, table in by_key.items():
        table.columns = sorted(order[key], key=lambda c: (order[key][c], c))
    return sorted(by_key.values(), key=lambda t: (t.experiment, t.dataset))


def entry(cell: dict[str, Any] | None) -> str:
    if cell is None:
        return ""
    return str(cell.get("entry", ""))


def render_text(table: Table) -> str:
    header = ["system"] + table.columns
    body = [[row] + [entry(cells.get(c)) for c in table.columns] for row, cells in sorted(table.rows.items())]
    widths = [max(len(r[i]) for r in [header] + body) for i in range(len(header))]
    lines = [f"{table.title}: frame loss (%) / ATE (m) / SPE (m) [K poses]; {CROSS} = failed cell"]
    lines.append("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in body]
    lines += table.notes
    return "\n".join(lines)


def render_markdown(table: Table) -> str:
    lines = [f"### {table.title}", "", "Entry: frame loss (%) / ATE (m) / SPE (m) [K]; " + CROSS + " marks a failed cell.", ""]
    lines.append("| System | " + " | ".join(table.columns) + " |")
    lines.append("|---" * (len(table.columns) + 1) + "|")
    for row, cells in sorted(table.rows.items()):
        lines.append(f"| {row} | " + " | ".join(entry(cells.get(c)) for c in table.columns) + " |")
    lines += [""] + table.notes
    return "\n".join(lines) + "\n"


def render_csv(table: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["system", "column", "frame_loss_pct", "ate_m", "spe_m", "poses", "failed", "cpu_mean_cores",
                "runs", "entry"])
    for row, cells in sorted(table.rows.items()):
        for col in table.columns:
            c = cells.get(col)
            if c is None:
                continue
            w.writerow([row, col, _num(c.get("frame_loss_pct")), _num(c.get("ate_m")), _num(c.get("spe_m")),
                        _num(c.get("poses")), int(bool(c.get("failed"))), _num(c.get("cpu_mean_cores")),
                        len(c.get("runs", [])), entry(c)])
    return buf.getvalue()


def _num(v: Any) -> str:
    return "" if v is None else f"{v:.6g}"


def _latex_entry(cell: dict[str, Any] | None) -> str:
    if cell is None:
        return ""
    text = entry(cell)
    return text.replace(f"/ {CROSS}", r"/ \fail")


def render_latex(table: Table) -> str:
    """A table* in the paper's form: its ``L``/``E`` column types and ``\\fail`` colour the entries."""
    cols = "L" + "E" * len(table.columns)
    lines = [
        "% needs the paper's preamble: \\slamname (L columns), \\rescell (E columns) and \\fail",
        r"\begin{table*}[t]",
        rf"\caption{{{table.experiment}: results on {_tex(table.dataset)}. An entry shows frame loss (\%)\,/\,ATE (m)"
        r"\,/\,SPE (m) [$K$].}",
        r"\centering", r"\scriptsize", r"\setlength{\tabcolsep}{3.3pt}",
        rf"\begin{{tabular}}{{@{{}}{cols}@{{}}}}", r"\toprule",
        "System & " + " & ".join(_tex(c) for c in table.columns) + r" \\", r"\midrule",
    ]
    for row, cells in sorted(table.rows.items()):
        name = row.split()[0]
        lines.append(f"{_tex(name if len(row.split()) == 1 else row)} & "
                     + " & ".join(_latex_entry(cells.get(c)) for c in table.columns) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def _tex(s: str) -> str:
    return s.replace("_", r"\_").replace("%", r"\%").replace("*", r"$^*$")


