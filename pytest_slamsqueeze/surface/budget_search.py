"""The least-budget search inside a session: ``@pytest.mark.squeeze(search={...})`` and ``slam_budget``.

``evaluation/budget.py`` decides (probes, bisection, why it is sound); this
module runs it: each probe is a cell of the test's matrix point with the
searched cap added (experiment ``<experiment>-search``, one cell per look,
so every run is in the results like E2's search probes; a device's point,
``--squeeze-device`` or ``squeeze(device=...)``, keeps standing for the device),
the answer goes to ``budgets/<search>.json`` in the results folder (read back
by ``reporting/frontier.py``; ``slamsqueeze merge`` carries it) and, with
``--squeeze-save``, beside the baseline's cells. With ``--squeeze-compare``
and ``grow=`` the search is also a gate: the least budget must not have grown
by more than ``grow`` (``budget.growth``).
``slam_meets`` gates a plain cell on thresholds with the same comparison.

The marker's ``search`` dict::

    search={"cpu": {"lo": 0.1, "hi": 2, "step": 0.05},   # or True (defaults), or a number (the step)
            "memory_mb": True,                           # several caps: one search each, the others as set
            "thresholds": {"loss": 10, "ate": 0.05},     # any gate metric, and "success" (a share of runs)
            "repeats": 3, "max_repeats": 9,              # a look's runs, and a probe's limit
            "alpha": 0.05,                               # the search's family-wise error rate
            "grow": 0.1}                                 # or {"cpu": 0.1}: the gate against --squeeze-compare

The CPU range's top defaults to this host's cores (the cores of the worker's
cpuset under ``--squeeze-cpusets``); memory's and the GPU's to ``budget.AXES``.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any, Mapping

import pytest

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.evaluation import budget, gate
from pytest_slamsqueeze.evaluation import verdict as vd
from pytest_slamsqueeze.evaluation.results import Cell
from pytest_slamsqueeze.surface import remote
from pytest_slamsqueeze.surface.matrix import MatrixPoint

if TYPE_CHECKING:
    from pytest_slamsqueeze.surface.session import SqueezeSession

KEYS = {"thresholds", "repeats", "max_repeats", "alpha", "grow", *budget.AXES}
FOLDER = budget.FOLDER  # in the results folder, and in a baseline's host folder
SEARCH_SUFFIX = "-search"  # the probes' experiment: the baseline's coverage check and the reuse skip it


def parse(spec: Any, repeats: int = 3, cores: float | None = None) -> list[budget.Plan]:
    """The marker's ``search`` dict as one plan per searched cap (``budget.BudgetError`` names a bad key)."""
    if not isinstance(spec, Mapping):
        raise budget.BudgetError(f"search must be a dict, got {spec!r}")
    unknown = sorted(set(spec) - KEYS)
    if unknown:
        raise budget.BudgetError(f"search: unknown key(s) {unknown} (known: {', '.join(sorted(KEYS))})")
    axes = [k for k in budget.AXES if k in spec and spec[k] not in (None, False)]
    if not axes:
        raise budget.BudgetError(f"search: name the cap to search ({', '.join(budget.AXES)})")
    if "thresholds" not in spec:
        raise budget.BudgetError("search: no thresholds (e.g. 'thresholds': {'loss': 10})")
    thresholds = tuple(budget.parse_thresholds(spec["thresholds"]))
    n = _int(spec, "repeats", repeats)
    plans = []
    for key in axes:
        unit, step, lo, hi = budget.AXES[key]
        given = spec[key]
        if given is True:
            given = {}
        elif isinstance(given, (int, float)):
            given = {"step": given}
        if not isinstance(given, Mapping) or set(given) - {"lo", "hi", "step"}:
            raise budget.BudgetError(f"search {key}: expected True, a step, or a dict of lo, hi, step; got {given!r}")
        step = given.get("step", step)
        top = given.get("hi", hi if hi is not None else cores)
        axis = budget.Axis(key, given.get("lo", lo if lo is not None else step), top, step)
        plans.append(budget.Plan(axis, thresholds, n, _int(spec, "max_repeats", max(3 * n, n)),
                                 float(spec.get("alpha", 0.05))))
    grow = spec.get("grow")
    if grow is not None:
        _allowed(grow, axes[0])  # checked now; used at the end of the search
    return plans


def _int(spec: Mapping[str, Any], key: str, default: int) -> int:
    value = spec.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool):
        raise budget.BudgetError(f"search {key} must be a whole number, got {value!r}")
    return value


def _allowed(grow: Any, axis: str) -> float | None:
    """How much the least budget of ``axis`` may grow (``grow``: a number, or a dict by cap)."""
    value = grow.get(axis) if isinstance(grow, Mapping) else grow
    if value is None:
        return None
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
        raise budget.BudgetError(f"search grow: expected a number >= 0 (or a dict by cap), got {grow!r}")
    return float(value)


def host_cores(session: SqueezeSession) -> float:
    from pytest_slamsqueeze.constraints.caps import available_cores

    return float(len(session.executors.worker_cpus() or []) or available_cores())


def check_marker(marker: Any) -> None:
    """At collection: a bad ``search`` fails before anything runs (matrix.build turns it into a marker error)."""
    if marker is not None and "search" in marker.kwargs:
        from pytest_slamsqueeze.constraints.caps import available_cores

        parse(marker.kwargs["search"], cores=float(available_cores()))


# -- running a search -------------------------------------------------------------------------------
def search_uid(point: MatrixPoint, axis: str) -> str:
    return f"{point.experiment or 'budget'}--{point.id}--{axis}"


def _probe_point(point: MatrixPoint, axis: budget.Axis, value: float, runs: int, look: int) -> MatrixPoint:
    from pytest_slamsqueeze.constraints.scenario import inline

    caps = {**point.scenario.caps, axis.key: value}
    label = f"{point.scenario.name}: {value:g} {axis.unit}" + (f" (look {look})" if look > 1 else "")
    phase = point.scenario.phases[0]
    scenario = inline(caps, phase.workloads, deadline=point.scenario.deadline, name=label)
    scenario.device = _probe_device(point.scenario.device, axis.key, value)
    overrides = {**dict(point.overrides), "repeats": runs}
    return MatrixPoint(system=point.system, sensor=point.sensor, dataset=point.dataset, scenario=scenario,
                       column=int(round(value / axis.step)) * 10 + look,
                       experiment=f"{point.experiment or 'budget'}{SEARCH_SUFFIX}",
                       overrides=tuple(overrides.items()), dataset_tag=point.dataset_tag)


def _probe_device(device: dict[str, Any] | None, key: str, value: float) -> dict[str, Any] | None:
    """The device a probe of a device's cell stands for (``constraints.devices``): the point's record, with the
    searched cap in what it applied here (a search lowers only a cap the device leaves alone, whose units are
    the host's: MB, a GPU share) and the id part of a calibrated device (its slug) naming the cap, so each
    probe is a cell of its own."""
    if not device:
        return None
    from pytest_slamsqueeze.constraints import devices
    from pytest_slamsqueeze.constraints.scenario import label_for

    out = {**device, "applied": {**(device.get("applied") or device.get("caps") or {}), key: value}}
    if "column" in out:
        out["column"] = {**(out["column"] or {}), key: value}
    if out.get("slug"):
        out["slug"] = f"{out['slug']}-{label_for({key: value}, [], True)}"
    if "cores" in out and "speed" in out:  # a whole record (devices.Device.record), not a marker's name alone
        out["note"] = devices.describe(out)
    return out


def run(session: SqueezeSession, point: MatrixPoint, node: Any, spec: Mapping[str, Any]) -> dict[str, budget.BudgetResult]:
    """Every search of ``spec`` on ``point`` (one per cap), written, saved and gated; by cap."""
    if len(point.scenario.phases) != 1:
        pytest.fail(f"{point.id}: a budget search lowers one cap of a one-phase setting; "
                    f"{point.scenario.name!r} has {len(point.scenario.phases)} phases", pytrace=False)
    try:
        plans = parse(spec, int(session.setting(point, "repeats")), host_cores(session))
    except budget.BudgetError as exc:
        pytest.fail(f"{point.id}: {exc}", pytrace=False)
    out: dict[str, budget.BudgetResult] = {}
    for plan in plans:
        if plan.axis.key in point.scenario.caps:
            pytest.fail(f"{point.id}: the setting already caps {plan.axis.key}; a search sets it", pytrace=False)
        uid = search_uid(point, plan.axis.key)
        fingerprints: list[dict[str, Any]] = []

        def measure(value: float, runs: int, look: int, plan: budget.Plan = plan, uid: str = uid
                    ) -> tuple[list[dict[str, Any]], str | None]:
            probe = _probe_point(point, plan.axis, value, runs, look)
            reason = session.skip_reason(probe)
            if reason:
                pytest.skip(reason)
            cell = session.run_cell(probe, node.nodeid, labels={"budget_search": uid, "budget_axis": plan.axis.key,
                                                                "budget_value": value, "budget_look": look})
            fingerprints.append(cell.labels.get("fingerprint") or {})
            return [r.to_dict() for r in cell.runs if r.valid], cell.uid

        result = budget.search(plan, measure)
        record = {"uid": uid, "system": point.system_name, "sensor": point.resolved_sensor,
                  "dataset": session.dataset(*point.dataset).name, "setting": point.scenario.name,
                  "experiment": point.experiment, "nodeid": node.nodeid, "host": remote.host_label(),
                  "identity": _identity(fingerprints), "search": result.to_dict()}
        (session.results_dir / FOLDER).mkdir(parents=True, exist_ok=True)
        write_json_atomic(session.results_dir / FOLDER / f"{uid}.json", record)
        session.messages.append(f"budget {point.id}: {result.line()}")
        for name, value in properties(result).items():
            node.user_properties.append((name, value))
        _gate(session, node, record, result, spec)
        if session.settings["save"]:
            budget.save(session.baseline_dir, session.settings["save"], record)
        out[plan.axis.key] = result
    return out


def _identity(fingerprints: list[dict[str, Any]]) -> dict[str, Any]:
    """What the probes measured on, less the searched cap (which differs from probe to probe)."""
    first = dict((fingerprints[0] if fingerprints else {}).get("identity") or {})
    first.pop("caps", None)
    first.pop("phases", None)
    return first


def properties(result: budget.BudgetResult) -> dict[str, str]:
    """JUnit properties: the answer, its bracket, what it cost, the probes (value: decision, runs)."""
    axis = result.axis
    return {f"slam.budget.{axis}": "" if result.budget is None else f"{result.budget:g}",
            f"slam.budget.{axis}.status": result.status,
            f"slam.budget.{axis}.bracket": f"({result.below if result.below is not None else ''}, "
                                          f"{result.budget if result.budget is not None else ''}]",
            f"slam.budget.{axis}.resolved": str(result.resolved).lower(),
            f"slam.budget.{axis}.runs": str(result.runs),
            f"slam.budget.{axis}.probes": json.dumps({f"{p.value:g}": [p.decision, p.runs] for p in result.probes}),
            f"slam.budget.{axis}.line": result.line()}


def _gate(session: SqueezeSession, node: Any, record: dict[str, Any], result: budget.BudgetResult,
          spec: Mapping[str, Any]) -> None:
    """With ``--squeeze-compare`` and ``grow``: the least budget against the stored one, as a comparison the
    test fails on (the plugin fails a test on any regressed comparison it made)."""
    name = session.settings["compare"]
    allowed = _allowed(spec.get("grow"), result.axis) if spec.get("grow") is not None else None
    if not name or allowed is None:
        return
    cmp = gate.Comparison(record["uid"], mode="budget", sides=(f"the baseline {name!r}", "now"))
    stored = budget.load(session.baseline_dir, name, record["host"], record["uid"])
    if stored is None:
        cmp.lines.append("  not in the baseline: nothing to compare")
    else:
        from pytest_slamsqueeze.evaluation import baseline

        then = stored.get("search") or {}
        for field, old, new in baseline.fingerprint_diff({"identity": stored.get("identity")},
                                                          {"identity": record["identity"]}, "identity"):
            cmp.mismatches.append(field)
            cmp.lines.append(f"  identity {field}: baseline {old!r}, now {new!r}")
        if then.get("thresholds") != result.thresholds:
            cmp.mismatches.append("thresholds")
            cmp.lines.append(f"  identity thresholds: baseline {then.get('thresholds')}, now {result.thresholds}")
        if not cmp.refused:
            saved = [h.get("budget") for h in stored.get("history") or []] + [then.get("budget")]
            v = budget.growth(result, then, allowed, saved)
            cmp.verdicts.append(v)
            cmp.lines.append(f"  {v.metric}: stored {then.get('line', then.get('budget'))}")
            cmp.lines.append(f"  {v.metric}: {v.line()}")
    for line in [f"least-budget gate {record['uid']}: {cmp.summary}"] + cmp.lines:
        session.messages.append(line)
    node.user_properties.append((f"slam.budget.{result.axis}.compare", cmp.summary))
    if cmp.refused:
        pytest.fail(cmp.refusal(), pytrace=False)
    comparisons = getattr(node, "_slamsqueeze_comparisons", None)
    if comparisons is None:
        comparisons = node._slamsqueeze_comparisons = []
    comparisons.append(cmp)


# -- a cell that must meet thresholds ---------------------------------------------------------------
def assert_meets(session: SqueezeSession, cell: Cell | None, thresholds: Mapping[str, Any], node: Any) -> None:
    """``@pytest.mark.slam_meets(loss=10)``: the cell meets each threshold, judged as a search's probe.

    A threshold the repeats put beyond its bound fails the test; one they cannot decide fails it only
    under ``--squeeze-compare-fail=inconclusive``, as the gate's inconclusive verdicts do. The level is
    the session's ``--squeeze-alpha`` over its planned cells and the thresholds (Bonferroni)."""
    __tracebackhide__ = True
    if cell is None:
        raise pytest.UsageError(f"{node.nodeid}: slam_meets judges the test's cell: ask for the slam_run fixture")
    try:
        wanted = budget.parse_thresholds(dict(thresholds))
    except budget.BudgetError as exc:
        raise pytest.UsageError(f"{node.nodeid}: slam_meets: {exc}") from None
    level = vd.bonferroni(float(session.settings["alpha"]), max(1, session.planned_cells) * len(wanted))
    decision, verdicts = budget.judge([gate.run_record(r.to_dict()) for r in cell.runs], wanted, level)
    node.user_properties.append(("slam.meets", decision))
    node.user_properties.append(("slam.meets.why", budget.why(verdicts)))
    strict = session.settings["compare-fail"] == "inconclusive"
    if decision == budget.FAIL or (decision == budget.UNDECIDED and strict):
        lines = [f"{cell.key}: {'does not meet' if decision == budget.FAIL else 'cannot be shown to meet'} "
                 f"{' and '.join(t.text() for t in wanted)} ({len(cell.runs)} runs, level {level:.3g} each)"]
        lines += [f"  {v.metric:<10} {v.line()}" for v in verdicts]
        raise AssertionError("\n".join(lines))
