"""The saved-baseline gate replayed over real sessions of the same code: its false verdicts before and after
the between-session term.

    python benchmarks/bench_baseline_replay.py RESULTS... [--variant a] [--tolerance T (default: the plugin's)]

Each RESULTS is one session's results folder (``cells/*.json``), given oldest first. Every session from
the second on is compared, cell by cell, with a baseline that holds the sessions before it, saved in order
through the product's own ``baseline.save`` (so the last one is "the baseline" and the rest its history),
exactly as a user who runs ``--squeeze-save main`` after each session would have it. Two readings per
comparison:

* **before**: the stored cell's runs against today's, judged by the runs' own spread (what the gate did up
  to this change: ``gate.compare_sides`` without the saved sessions);
* **after**: ``baseline.compare``, which adds the day-to-day term from the history and decides nothing
  with fewer than ``verdict.MIN_SESSIONS`` saves.

With the same code on every side, every ``regressed`` or ``improved`` is a false verdict. ``--variant a``
reads an interleaved session's reference side (the cells named ``...@a``) as that session's sample, so the
interleaved A/A and planted sessions' A sides count too; ``--other b`` also compares each interleaved
session's B side with the same baseline (not saved): a planted session's B side is the power check. The level is the session's family level, as
the plugin sets it (Bonferroni over the cells and metrics compared).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pytest_slamsqueeze.evaluation import baseline, gate  # noqa: E402
from pytest_slamsqueeze.evaluation import verdict as vd  # noqa: E402
from pytest_slamsqueeze.evaluation.results import Cell  # noqa: E402


def session_cells(folder: Path, variant: str | None) -> dict[str, dict]:
    """A session's cell files by uid; with ``variant``, only that side's cells, renamed as a plain session's."""
    out = {}
    for path in sorted((folder / "cells").glob("*.json")):
        data = json.loads(path.read_text())
        uid = data.get("uid", data["key"])
        if "@" in uid:
            if variant is None or f"@{variant}--" not in uid + "--":
                continue
            data = json.loads(json.dumps(data).replace(f"@{variant}", ""))
            subject = (data.get("labels") or {}).get("fingerprint", {}).get("subject") or {}
            subject.pop("variant", None)
            uid = data.get("uid", data["key"])
        if data.get("run_results"):
            out[uid] = data
    return out


def replay(folders: list[Path], variant: str | None, tolerance: dict[str, float], alpha: float,
           other: str | None = None) -> list[dict]:
    """``other``: also compare each interleaved session's other side (``b``) with the same baseline, not
    saved: the planted sessions' B side is a real regression, the A/A sessions' B side the same code."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp)
        for i, folder in enumerate(folders):
            cells = session_cells(folder, variant)
            if i:
                rows.append(_compare(store, cells, tolerance, alpha, str(folder), i))
                b_side = session_cells(folder, other) if other else {}
                if b_side and any("@" in path.name for path in (folder / "cells").glob("*.json")):
                    rows.append(_compare(store, b_side, tolerance, alpha, f"{folder} side {other}", i))
            baseline.save(list(cells.values()), store, "main")
    return rows


def _compare(store: Path, cells: dict[str, dict], tolerance: dict[str, float], alpha: float, name: str,
             saves: int) -> dict:
    host = next(iter(cells.values())).get("labels", {}).get("host") or "localhost"
    stored = baseline.load(store, "main", host)
    per = vd.bonferroni(alpha, len(cells) * gate.comparisons_per_cell(tolerance))
    before, after = Counter(), Counter()
    shown = []
    for uid, data in sorted(cells.items()):
        base = stored.get(uid)
        if base is None:
            continue
        now = Cell.from_dict(data)
        old = gate.compare_sides(gate.Comparison(now.key), base.get("runs") or [],
                                 [r.to_dict() for r in now.runs], tolerance, per)
        new = baseline.compare(now, base, tolerance, per)
        before[_word(old)] += 1
        after[_word(new)] += 1
        loss = next((v for v in new.verdicts if v.metric == "loss"), None)
        if _word(old) in (vd.REGRESSED, vd.IMPROVED) or _word(new) in (vd.REGRESSED, vd.IMPROVED):
            shown.append(f"{now.key}: before {old.summary}; after {new.summary}" + (f" ({loss.line()})" if loss else ""))
    return {"session": name, "saves": saves, "before": dict(before), "after": dict(after), "shown": shown}


def _word(cmp: gate.Comparison) -> str:
    return cmp.summary.split(" ")[0].lower() if not cmp.summary.startswith("no change") else vd.NO_CHANGE


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--variant", default=None, help="read this side of interleaved sessions (a)")
    ap.add_argument("--other", default=None, help="also compare this side of interleaved sessions, unsaved (b)")
    ap.add_argument("--tolerance", default=gate.DEFAULT_TOLERANCE)
    ap.add_argument("--alpha", type=float, default=0.05, help="the family-wise level (--squeeze-alpha)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = replay(args.results, args.variant, gate.parse_tolerance(args.tolerance), args.alpha, args.other)
    total_b, total_a = Counter(), Counter()
    for row in rows:
        total_b.update(row["before"])
        total_a.update(row["after"])
        print(f"{row['session']} (against {row['saves']} save(s)): before {row['before']}  after {row['after']}")
        for line in row["shown"]:
            print(f"    {line}")
    print(f"all {len(rows)} comparisons of sessions: before {dict(total_b)}  after {dict(total_a)}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
