"""``slamsqueeze merge RESULTS... --into DIR``: one results folder from many (shards, hosts, sessions).

Every folder's cells, run folders, skips and least-budget searches
(``budgets/``) are copied into DIR, each cell and search keeping its host label
(``labels.host``, a search's ``host``); then DIR gets what a session writes at
its end, from the merged cells: ``results.json``, the tables (the budget
frontier and ranking too), the plots, the paper's findings (judged here on
every cell, with the hosts' contexts combined, as ``--findings`` or the shards'
``--squeeze-findings`` say: ``report``, ``junit`` or ``off``),
``metrics.json``/``.csv``, one JUnit file from the folders' ``junit.xml`` and
``--junit`` files, the baseline file set (cells and searches) when the shards
saved one (or ``--save``), and last ``report.html`` (reporting/html.py), whose
header names the merged folders.

One cell id (``cells/<uid>.json``) in several folders:

* different identities (system, sensor, dataset selection, caps, deadline,
  scenario, repeats, the system's version and settings: what a baseline
  comparison refuses on, and the subject a merge would silently mix) are
  refused: exit 2, naming both folders, the cell and every field that differs;
* the same identity on different hosts is two measurements, both kept, each
  cell file named ``...@host`` (what ``--dist each`` gives; a run folder
  too, wherever another folder has one of its name);
* the very same measurement twice (the same run ids: a folder given twice, a
  copy) is kept once;
* the same identity measured twice on one host (overlapping shards, a shard
  run again) is refused unless ``--allow-repeats``, which keeps the first
  folder's (in the order given) and lists the others in ``merge.json``: a
  table entry is one measurement, and silently choosing or pooling two
  sessions' runs would hide that they differ.

A search (``budgets/<search>.json``) is kept as its probe cells are: once per
host (``...@host`` where several hosts ran it), once when the same record
comes twice, and run again on one host only with ``--allow-repeats`` (the
first folder's).

Everything written is deterministic: cells keep their file names (so the
tables' order is the sessions'), the JUnit file orders its testcases by the
shards' collection order (else by name) and carries no time of the merge, so
a folder split by cell and merged back gives the same reports byte for byte.
"""

from __future__ import annotations

import argparse
import copy
import json
import shutil
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import datetime
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.core.files import read_json
from pytest_slamsqueeze.evaluation import budget
from pytest_slamsqueeze.evaluation.findings import Context, FindingCheckError
from pytest_slamsqueeze.evaluation.results import SPREADS
from pytest_slamsqueeze.reporting import PLOTS

SHARD_FILE = "shard.json"  # surface/shard.py writes it
JUNIT_FILE = "junit.xml"
FINDINGS_CLASS = "slamsqueeze.findings"  # the findings testcases' classname: judged again here
HOST_FACT = "slam."  # a suite's plain slam.* properties are its host's facts (surface/junit.host_facts)
IDENTITY_LABELS = ("experiment", "column_index", "sensor", "caps", "deadline", "rate_hz", "capacity", "policy",
                   "repeats", "runtime", "variant", "gpu_caps")


class MergeError(Exception):
    """What refuses a merge: the message names the folders, the cell and what differs."""


@dataclass
class Source:
    folder: Path
    index: int
    host: str
    shard: dict[str, Any] | None
    cells: list[tuple[str, dict[str, Any]]] = field(default_factory=list)  # (file stem, cell)


@dataclass
class Merged:
    into: Path
    cells: list[str] = field(default_factory=list)
    renamed: dict[str, str] = field(default_factory=dict)
    duplicates: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    outcomes: list[Any] = field(default_factory=list)
    context: Context | None = None
    junit: Path | None = None
    baselines: list[Path] = field(default_factory=list)
    written: list[Path] = field(default_factory=list)
    finding_error: str | None = None
    spread: str = "pm"
    findings: str = "report"

    @property
    def findings_failed(self) -> bool:
        """A finding not reproduced written as a failed JUnit testcase (``--findings junit``)."""
        from pytest_slamsqueeze.evaluation.findings import NOT_REPRODUCED

        return self.findings == "junit" and any(o.verdict == NOT_REPRODUCED for o in self.outcomes)


# -- reading the folders -------------------------------------------------------------------
def _load(folder: Path, index: int) -> Source:
    if not folder.is_dir():
        raise MergeError(f"{folder}: no such folder")
    if not any((folder / d).exists() for d in ("cells", "skips", SHARD_FILE)):
        raise MergeError(f"{folder} has no cells/, skips/ or {SHARD_FILE} (not a session results folder)")
    shard = read_json(folder / SHARD_FILE)
    src = Source(folder=folder, index=index, host="", shard=shard or None)
    for path in sorted((folder / "cells").glob("*.json")):
        cell = read_json(path)
        if "key" in cell:
            src.cells.append((path.stem, cell))
    hosts = sorted({str((c.get("labels") or {}).get("host") or "") for _, c in src.cells} - {""})
    src.host = (src.shard or {}).get("host") or (hosts[0] if len(hosts) == 1 else folder.name)
    return src


def _host(cell: dict[str, Any], src: Source) -> str:
    return str((cell.get("labels") or {}).get("host") or src.host)


def _tag(host: str) -> str:
    return "@" + "".join(c if c.isalnum() or c in "._-" else "-" for c in host)


def identity(cell: dict[str, Any]) -> dict[str, Any]:
    """What a cell measured: two cells under one id must agree on every field to be the same cell."""
    labels = cell.get("labels") or {}
    out: dict[str, Any] = {k: cell.get(k) for k in ("key", "system", "dataset", "column")}
    out.update({f"labels.{k}": labels.get(k) for k in IDENTITY_LABELS if k in labels})
    fp = labels.get("fingerprint") or {}
    for part in ("identity", "subject"):
        out.update({f"{part}.{k}": v for k, v in sorted((fp.get(part) or {}).items())})
    return out


def identity_diff(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    ia, ib = identity(a), identity(b)
    return [f"{k}: {ia.get(k)!r} vs {ib.get(k)!r}" for k in sorted(set(ia) | set(ib)) if ia.get(k) != ib.get(k)]


# -- choosing the cells ---------------------------------------------------------------------
def _choose(sources: list[Source], allow_repeats: bool, out: Merged) -> list[tuple[Source, str, dict[str, Any]]]:
    """The cells to keep, each with its target file stem."""
    by_uid: dict[str, list[tuple[Source, str, dict[str, Any]]]] = {}
    for src in sources:
        for stem, cell in src.cells:
            by_uid.setdefault(str(cell.get("uid") or cell["key"]), []).append((src, stem, cell))
    kept: list[tuple[Source, str, dict[str, Any]]] = []
    for uid, entries in by_uid.items():
        first_src, _, first = entries[0]
        for src, _, cell in entries[1:]:
            diff = identity_diff(first, cell)
            if diff:
                raise MergeError(f"cell {uid}: {first_src.folder} and {src.folder} measured different things under "
                                 "this cell id:\n  " + "\n  ".join(diff))
        per_host: dict[str, tuple[Source, str, dict[str, Any]]] = {}
        for src, stem, cell in entries:
            host = _host(cell, src)
            if host not in per_host:
                per_host[host] = (src, stem, cell)
                continue
            other_src, _, other = per_host[host]
            if list(other.get("runs") or []) == list(cell.get("runs") or []):
                out.duplicates.append(f"{uid} ({host}): the same runs in {other_src.folder} and {src.folder}, "
                                      "kept once")
                continue
            if not allow_repeats:
                raise MergeError(f"cell {uid} was measured twice on host {host!r}: in {other_src.folder} and in "
                                 f"{src.folder} (runs {', '.join(other.get('runs') or [])} vs "
                                 f"{', '.join(cell.get('runs') or [])}); a table entry is one measurement: merge "
                                 "one of them, or give --allow-repeats to keep the first folder's")
            out.dropped.append(f"{uid} ({host}) of {src.folder}: measured again; {other_src.folder}'s kept "
                               "(--allow-repeats)")
        several = len(per_host) > 1
        for host, (src, stem, cell) in per_host.items():
            target = stem if not several or stem.endswith(_tag(host)) else stem + _tag(host)
            if target != stem:
                out.renamed[f"{src.folder}/cells/{stem}.json"] = f"cells/{target}.json"
            kept.append((src, target, cell))
    return sorted(kept, key=lambda e: e[1])


# -- copying -----------------------------------------------------------------------------
def _runs_rel(path: str) -> tuple[str, ...] | None:
    """``runs/<cell folder>/...`` of an artifact path, wherever the folder lies now."""
    parts = Path(path).parts
    if "runs" not in parts:
        return None
    i = len(parts) - 1 - parts[::-1].index("runs")
    return parts[i + 1:] if len(parts) > i + 1 else None


def _copy_runs(sources: list[Source], kept: list[tuple[Source, str, dict[str, Any]]], into: Path,
               out: Merged) -> dict[tuple[int, str], str]:
    """Every run folder (``runs/<name>``) of the kept cells and those without a cell, into ``into/runs``;
    returns (source index, name) -> the name in ``into``. A name another folder took gets ``@host``."""
    wanted: dict[int, set[str]] = {s.index: set() for s in sources}
    dropped_names: dict[int, set[str]] = {s.index: set() for s in sources}
    kept_ids = {id(c) for _, _, c in kept}
    for src in sources:
        for _, cell in src.cells:
            names = {rel[0] for r in cell.get("run_results") or []
                     for p in (r.get("artifacts") or {}).values() if isinstance(p, str) and (rel := _runs_rel(p))}
            (wanted if id(cell) in kept_ids else dropped_names)[src.index].update(names)
    taken: set[str] = set()
    names: dict[tuple[int, str], str] = {}
    for src in sources:
        runs = src.folder / "runs"
        present = sorted(p.name for p in runs.iterdir() if p.is_dir()) if runs.is_dir() else []
        for name in present:
            if name in dropped_names[src.index] and name not in wanted[src.index]:
                continue  # the runs of a cell not kept (--allow-repeats)
            target = name
            if target in taken:
                target = name + _tag(src.host)
                n = 2
                while target in taken:
                    target, n = f"{name}{_tag(src.host)}~{n}", n + 1
                out.renamed[f"{runs / name}"] = f"runs/{target}"
            taken.add(target)
            names[(src.index, name)] = target
            shutil.copytree(runs / name, into / "runs" / target, symlinks=True)
    return names


def _repoint(cell: dict[str, Any], src: Source, names: dict[tuple[int, str], str], into: Path,
             folders: dict[str, str]) -> dict[str, Any]:
    """The cell with every artifact path pointing at the copy in ``into``; ``folders`` collects
    old cell folder -> new one (the JUnit's ``slam.artifacts``)."""
    cell = copy.deepcopy(cell)
    cell.setdefault("labels", {}).setdefault("host", src.host)  # every merged cell says where it ran
    for run in cell.get("run_results") or []:
        arts = run.get("artifacts") or {}
        for name, path in list(arts.items()):
            rel = _runs_rel(path) if isinstance(path, str) else None
            if rel is None or (src.index, rel[0]) not in names:
                continue
            new = into.joinpath("runs", names[(src.index, rel[0])], *rel[1:])
            arts[name] = str(new)
            if name == "summary":
                folders[str(Path(path).parent.parent)] = str(new.parent.parent)
    return cell


def _copy_skips(sources: list[Source], into: Path) -> None:
    seen: dict[str, bytes] = {}
    for src in sources:
        for path in sorted((src.folder / "skips").glob("*.json")):
            data = path.read_bytes()
            name = path.name
            if name in seen and seen[name] != data:
                name = f"{path.stem}{_tag(src.host)}.json"
            if seen.get(name) == data:
                continue
            seen[name] = data
            (into / "skips").mkdir(parents=True, exist_ok=True)
            (into / "skips" / name).write_bytes(data)


def _choose_budgets(sources: list[Source], allow_repeats: bool, out: Merged) -> list[tuple[str, dict[str, Any]]]:
    """The least-budget searches to keep (``budgets/<search>.json``, surface/budget_search.py), each with its
    target file stem, as the cells are chosen: one search on several hosts is kept once per host, each file
    then named ``<search>@host``; the very same record twice (a folder given twice) once; one search run again
    on one host (its probes, cells measured twice, are refused unless ``--allow-repeats``) the first folder's."""
    by_uid: dict[str, dict[str, tuple[Source, dict[str, Any]]]] = {}
    for src in sources:
        for path in sorted((src.folder / budget.FOLDER).glob("*.json")):
            record = read_json(path)
            if "search" not in record:
                continue
            uid = record.setdefault("uid", path.stem)
            host = record.setdefault("host", src.host)  # every merged search says where it ran, as a cell
            hosts = by_uid.setdefault(uid, {})
            if host not in hosts:
                hosts[host] = (src, record)
                continue
            other_src, other = hosts[host]
            if other == record:
                out.duplicates.append(f"budget {uid} ({host}): the same search in {other_src.folder} and "
                                      f"{src.folder}, kept once")
            elif not allow_repeats:
                raise MergeError(f"least-budget search {uid} ran twice on host {host!r}: in {other_src.folder} and "
                                 f"in {src.folder}; merge one of them, or give --allow-repeats to keep the first "
                                 "folder's")
            else:
                out.dropped.append(f"budget {uid} ({host}) of {src.folder}: searched again; {other_src.folder}'s "
                                   "kept (--allow-repeats)")
    return [(uid + (_tag(host) if len(hosts) > 1 else ""), record)
            for uid, hosts in sorted(by_uid.items()) for host, (_, record) in sorted(hosts.items())]


# -- the findings' context ---------------------------------------------------------------
def merged_context(sources: list[Source], into: Path) -> Context:
    """The hosts' contexts as one: a system is missing only where it is missing on every host, a GPU is there
    if any host has one, the skips are every folder's (from ``into/skips``, as a session reads its own)."""
    contexts = []
    for src in sources:
        data = (src.shard or {}).get("findings_context")
        if data is None:
            data = read_json(src.folder / "findings.json").get("context")
        if isinstance(data, dict):
            contexts.append(Context.from_dict(data))
    ctx = Context()
    if contexts:
        cores = [c.host_cores for c in contexts if c.host_cores]
        ctx.host_cores = max(cores) if cores else None
        gpus = [c.gpu for c in contexts if c.gpu is not None]
        ctx.gpu = any(gpus) if gpus else None
        ctx.gpu_reason = "" if ctx.gpu else next((c.gpu_reason for c in contexts if c.gpu_reason), "")
        common = set.intersection(*(set(c.missing) for c in contexts))
        ctx.missing = {k: v for k, v in contexts[0].missing.items() if k in common}  # the first host's order
        ctx.gpu_systems = tuple(dict.fromkeys(s for c in contexts for s in c.gpu_systems))
    skips: dict[str, list[str]] = {}
    for path in sorted((into / "skips").glob("*.json")):
        data = read_json(path)
        if not data:
            continue
        reason = str(data.get("reason", ""))
        skips.setdefault(data.get("experiment", ""), []).append(
            reason if reason.startswith(str(data.get("system"))) else f"{data.get('system')}: {data.get('reason')}")
    ctx.skips = skips
    return ctx


# -- JUnit ------------------------------------------------------------------------------
def _suites(path: Path) -> list[ET.Element]:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise MergeError(f"{path}: not a JUnit XML file ({exc})") from None
    return [root] if root.tag == "testsuite" else root.findall("testsuite")


def _when(suite: ET.Element) -> tuple[float, str]:
    try:
        return datetime.fromisoformat(suite.get("timestamp", "")).timestamp(), suite.get("timestamp", "")
    except ValueError:
        return float("inf"), suite.get("timestamp", "")


def _seconds(text: str | None) -> Decimal:
    try:
        return Decimal(text or "0")
    except InvalidOperation:
        return Decimal(0)


def merge_junit(files: list[Path], target: Path, outcomes: list[Any], order: list[str],
                folders: dict[str, str], family: str | None = None, finding_error: str | None = None) -> Path:
    """One JUnit file from ``files``: one testsuite with every testcase (each exactly once; the shards'
    findings testcases replaced by ``outcomes``'), the suites' properties (each name and value once;
    from several hosts, each host fact once with one value per host, ``slam.host=a,b``,
    ``slam.host_cores=4,8``), counts and time recomputed from the testcases it holds, the earliest start
    and every host name.

    Outside a session there is no public API that writes a testcase as junitxml does, so the findings'
    are written by junitxml's own ``LogXML`` (the same XML as a session's, byte for byte)."""
    from _pytest.junitxml import LogXML, mangle_test_address

    from pytest_slamsqueeze.reporting.findings import failure_reports, junit_reports

    suites = []
    for k, path in enumerate(files):
        suites += [(_when(s), s.get("hostname", ""), k, s) for s in _suites(path)]
    suites.sort(key=lambda e: e[:3])
    position: dict[tuple[str, str], int] = {}
    for i, nodeid in enumerate(order):
        names = mangle_test_address(nodeid)  # how junitxml names a testcase: classname, name
        position.setdefault((".".join(names[:-1]), names[-1]), i)
    by_id = {nodeid: i for i, nodeid in enumerate(order)}

    def repoint(value: str | None) -> str | None:
        return folders.get(value, value) if value is not None else None

    plain: list[tuple[str, str]] = []
    piped: list[tuple[str, str]] = []
    facts: dict[str, dict[str, str]] = {}  # host label -> its facts, from its first suite
    cases: list[tuple[tuple[Any, ...], ET.Element]] = []
    seen_cases: set[str] = set()
    for _, _, _, suite in suites:
        props = suite.find("properties")
        mine: dict[str, str] = {}
        for p in props.findall("property") if props is not None else []:
            name, value = p.get("name", ""), repoint(p.get("value"))
            if name.startswith("slamsqueeze/findings::"):
                continue
            entry = (name, value or "")
            if "|" in name:
                piped.append(entry)
                continue
            if name.startswith(HOST_FACT):
                mine.setdefault(*entry)
            if entry not in plain:
                plain.append(entry)
        if mine:
            facts.setdefault(mine.get("slam.host", ""), mine)
        for case in suite.findall("testcase"):
            cls, name = case.get("classname", ""), case.get("name", "")
            if cls == FINDINGS_CLASS or cls.startswith(FINDINGS_CLASS + "."):
                continue
            for p in case.iter("property"):
                if p.get("value") in folders:
                    p.set("value", folders[p.get("value")])
            text = ET.tostring(case, encoding="unicode")
            if text in seen_cases:  # one file given twice
                continue
            seen_cases.add(text)
            cases.append(((position.get((cls, name), len(order)), cls, name), case))
    cases.sort(key=lambda e: e[0])
    seen_piped: set[tuple[str, str]] = set()
    piped_unique = [e for e in piped if not (e in seen_piped or seen_piped.add(e))]
    piped_unique.sort(key=lambda e: (by_id.get(e[0].split("|")[0], len(order)), e[0].split("|")[0]))
    if family is None:  # junitxml's xunit1 names each testcase's file and line, xunit2 does not
        family = "xunit1" if any(c.get("file") is not None for _, c in cases) else "xunit2"
    xml = LogXML(str(target), None, family=family)
    suite_props, reports = junit_reports(outcomes, family == "xunit2")
    if finding_error:
        reports += failure_reports("slamsqueeze/findings::error", finding_error)
    for report in reports:
        xml.pytest_runtest_logreport(report)
    finding_cases = [r.to_xml() for r in xml.node_reporters_ordered]
    every = [c for _, c in cases] + finding_cases
    first = suites[0][3] if suites else ET.Element("testsuite", name="pytest")
    suite = ET.Element(
        "testsuite", name=first.get("name", "pytest"),
        errors=str(sum(c.find("error") is not None for c in every)),
        failures=str(sum(c.find("failure") is not None for c in every)),
        skipped=str(sum(c.find("skipped") is not None for c in every)),
        tests=str(len(every)),
        time=f"{sum((_seconds(c.get('time')) for c in every), Decimal(0)):.3f}",
        timestamp=suites[0][0][1] if suites else "",
        hostname=",".join(sorted({h for _, h, _, _ in suites if h})),
    )
    if len(facts) > 1:  # several hosts: each fact once, one value per host, in slam.host's order
        hosts = sorted(facts)
        names = list(dict.fromkeys(n for h in hosts for n in facts[h]))
        plain = ([(n, ",".join(facts[h].get(n, "") for h in hosts)) for n in names]
                 + [e for e in plain if not e[0].startswith(HOST_FACT)])
    props_node = ET.SubElement(suite, "properties")
    for name, value in plain + piped_unique + suite_props:
        ET.SubElement(props_node, "property", name=name, value=value)
    if not len(props_node):
        suite.remove(props_node)
    suite.extend(every)
    root = ET.Element("testsuites")
    root.set("name", "pytest tests")
    root.append(suite)
    target.write_text('<?xml version="1.0" encoding="utf-8"?>' + ET.tostring(root, encoding="unicode"),
                      encoding="utf-8")
    return target


# -- the merge --------------------------------------------------------------------------
def merge(folders: list[Path], into: Path, junit_files: list[Path] | None = None, allow_repeats: bool = False,
          spread: str | None = None, plots_drawn: str = "failed", save: list[str] | None = None,
          baselines: Path | None = None, junit_family: str | None = None, findings_mode: str | None = None) -> Merged:
    from pytest_slamsqueeze.evaluation import baseline
    from pytest_slamsqueeze.reporting import findings, report

    resolved = [Path(f).resolve() for f in folders]
    if not resolved:
        raise MergeError("no results folder given")
    for i, f in enumerate(resolved):
        if f in resolved[:i]:
            raise MergeError(f"{f} is given twice")
    into = Path(into).resolve()
    if into in resolved or any(f in into.parents for f in resolved):
        raise MergeError(f"--into {into} lies inside a folder being merged")
    if into.exists() and (not into.is_dir() or any(into.iterdir())):
        raise MergeError(f"--into {into} exists and is not empty (merge into a new folder)")
    sources = [_load(f, i) for i, f in enumerate(resolved)]
    given = [Path(j).resolve() for j in junit_files or []]
    found = [s.folder / JUNIT_FILE for s in sources if (s.folder / JUNIT_FILE).is_file()]
    inputs = given + [f for f in found if f not in given]
    for path in inputs:  # a file that is not JUnit refuses before anything is written
        _suites(path)
    out = Merged(into=into)
    _check_shards(sources, out)
    kept = _choose(sources, allow_repeats, out)
    searches = _choose_budgets(sources, allow_repeats, out)
    into.mkdir(parents=True, exist_ok=True)
    (into / "cells").mkdir(exist_ok=True)
    names = _copy_runs(sources, kept, into, out)
    folder_map: dict[str, str] = {}
    for src, stem, cell in kept:
        cell = _repoint(cell, src, names, into, folder_map)
        (into / "cells" / f"{stem}.json").write_text(json.dumps(cell, indent=2, sort_keys=True))
        out.cells.append(stem)
    _copy_skips(sources, into)
    for stem, record in searches:  # before the reports: the frontier and the page read them
        (into / budget.FOLDER).mkdir(exist_ok=True)
        (into / budget.FOLDER / f"{stem}.json").write_text(json.dumps(record, indent=2, sort_keys=True))
    spreads = {(s.shard or {}).get("spread") for s in sources} - {None}
    out.spread = spread or (spreads.pop() if len(spreads) == 1 else "pm")
    out.written = report.write_all(into, out.spread, plots_drawn)
    out.context = merged_context(sources, into)
    modes = {(s.shard or {}).get("findings") for s in sources} - {None}
    out.findings = findings_mode or (modes.pop() if len(modes) == 1 else "report")
    if out.findings != "off":
        try:
            out.outcomes = findings.write(into, out.context)
        except FindingCheckError as exc:
            out.outcomes, out.finding_error = exc.outcomes, str(exc)
    names_saved = list(dict.fromkeys(list(save or []) + [str(s.shard["save"]) for s in sources
                                                          if s.shard and s.shard.get("save")]))
    cells = report.load_cells(into)
    for name in names_saved:
        saved, skipped = baseline.save(cells, baselines or into / "baselines", name)
        out.baselines += saved
        out.warnings += [f"baseline {name!r}: not saved: {line}" for line in skipped]
        out.baselines += [budget.save(baselines or into / "baselines", name, record) for _, record in searches]
    if inputs:
        order: list[str] = []
        for src in sources:
            order += [n for n in (src.shard or {}).get("collected") or [] if n not in order]
        out.junit = merge_junit(inputs, into / JUNIT_FILE, out.outcomes if out.findings == "junit" else [], order,
                                folder_map, junit_family, out.finding_error)
    (into / "merge.json").write_text(json.dumps({
        "inputs": [{"folder": str(s.folder), "host": s.host, "cells": len(s.cells),
                    "shard": f"{s.shard['shard']}/{s.shard['of']}" if s.shard and "shard" in s.shard else None}
                   for s in sources],
        "junit": [str(p) for p in inputs], "cells": out.cells, "renamed": out.renamed,
        "duplicates": out.duplicates, "dropped": out.dropped, "warnings": out.warnings, "findings": out.findings,
    }, indent=2, sort_keys=True))
    from pytest_slamsqueeze.reporting import html

    out.written.append(html.write_html(into, out.spread))  # last: its header reads merge.json
    return out


def _check_shards(sources: list[Source], out: Merged) -> None:
    """Shards of one split: say which are missing or given twice (a warning: the merge still holds the rest)."""
    groups: dict[int, list[Source]] = {}
    for s in sources:
        if s.shard and "shard" in s.shard and "of" in s.shard:
            groups.setdefault(int(s.shard["of"]), []).append(s)
    for n, group in sorted(groups.items()):
        ks = [int(s.shard["shard"]) for s in group if s.shard]
        missing = sorted(set(range(1, n + 1)) - set(ks))
        if missing:
            out.warnings.append(f"shards of {n}: {', '.join(f'{k}/{n}' for k in missing)} not given, so their cells "
                                "are not in the merge")
        twice = sorted({k for k in ks if ks.count(k) > 1})
        if twice:
            out.warnings.append(f"shards of {n}: {', '.join(f'{k}/{n}' for k in twice)} given more than once")
        collected = {json.dumps(s.shard.get("collected")) for s in group if s.shard}
        if len(collected) > 1:
            out.warnings.append(f"shards of {n}: the shards considered different items (different command lines "
                                "or test files), so they need not partition one session")


def merge_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="slamsqueeze merge",
                                 description="Make one results folder (table, JUnit, findings, plots, baseline) from "
                                             "several: shards, hosts or sessions.")
    ap.add_argument("results", nargs="+", type=Path, help="results folders (a session's or a shard's)")
    ap.add_argument("--into", required=True, type=Path, help="the merged results folder (new or empty)")
    ap.add_argument("--junit", nargs="+", action="extend", type=Path, default=[], metavar="FILE",
                    help="JUnit files to merge besides each folder's junit.xml")
    ap.add_argument("--junit-family", choices=("xunit1", "xunit2"), default=None,
                    help="the findings testcases' family (default: the files' own)")
    ap.add_argument("--findings", choices=("report", "junit", "off"), default=None,
                    help="the paper's findings: report (findings.md/.json), junit (also JUnit testcases; one not "
                         "reproduced makes the merge exit 1) or off (default: the shards' --squeeze-findings, else "
                         "report)")
    ap.add_argument("--allow-repeats", action="store_true",
                    help="a cell measured twice on one host: keep the first folder's instead of refusing")
    ap.add_argument("--spread", choices=SPREADS, default=None, help="spread in the tables (default: the shards')")
    ap.add_argument("--plots", choices=PLOTS, default="failed", help="per-run plots, as --squeeze-plots")
    ap.add_argument("--save", action="append", default=[], metavar="NAME",
                    help="also store the merged cells as baseline NAME (a shard's --squeeze-save NAME is kept anyway)")
    ap.add_argument("--baselines", type=Path, default=None, help="where the baseline goes (default: DIR/baselines)")
    args = ap.parse_args(argv)
    from pytest_slamsqueeze.reporting import findings, report

    try:
        out = merge(args.results, args.into, args.junit, args.allow_repeats, args.spread, args.plots, args.save,
                    args.baselines, args.junit_family, args.findings)
    except MergeError as exc:
        print(f"slamsqueeze merge: refused: {exc}", file=sys.stderr)
        return 2
    cells = report.load_cells(out.into)
    for table in report.tables(cells):
        print(report.render_text(table, out.spread) + "\n")
    if out.findings != "off":
        print(findings.render_text(out.outcomes, out.context) + "\n")
    for line in out.duplicates + out.dropped + out.warnings:
        print(f"note: {line}")
    if out.finding_error:
        print(f"slamsqueeze merge: findings: {out.finding_error}", file=sys.stderr)
    print(f"merged {len(args.results)} folder(s), {len(out.cells)} cell(s) into {out.into}"
          + (f"; JUnit {out.junit}" if out.junit else "; no JUnit file given or found")
          + (f"; baseline: {len(out.baselines)} cell file(s)" if out.baselines else "")
          + f"; open {out.into / 'report.html'}")
    if out.findings_failed:
        print("slamsqueeze merge: findings not reproduced are failed testcases in the merged JUnit (--findings junit)",
              file=sys.stderr)
    return 1 if out.finding_error or out.findings_failed else 0
