"""Scenarios: a run divided into phases, each with its caps and workloads.

Inline constraints in a test (``@pytest.mark.squeeze(cpu=0.5)``) and YAML
scenario files build the same ``Scenario``, so the orchestrator has one model
to apply. A phase ends after ``duration_s``, at frame ``until_frame`` of the
selection, or at a share of it (``until_frame: "30%"``); shares become indices
once the selection is known (``resolve``).

Scenario files
--------------
A file is read with ``load(path)`` (``loads(text, source)`` for text), e.g. the
paper's E6::

    name: e6-recovery          # optional; default: the file's stem
    experiment: E6             # optional; groups the results
    deadline: true             # optional (default true): frames arrive at the camera rate
    phases:
      - name: clean            # every phase has a unique name (it labels the results)
        until_frame: 30%       # ends at 30 % of the selected frames
      - name: squeeze
        until_frame: 50%       # or a frame index of the selection (150), or duration_s: 12.5
        caps: {cpu: 0.5}       # cpu (cores), memory_mb, disk_read_mbps, disk_write_mbps,
                               # gpu_memory_mb, gpu_sm_pct (<= 100): see core.capkinds
      - name: released         # the last phase has no end: it lasts until the run does
        workloads:
          - {kind: stress-cpu, workers: 4}

A phase ends *at* its frame: ``until_frame: 100`` runs frames 0..99 in that
phase and frame 100 in the next. Every phase but the last names exactly one
end; frame ends (indices, and shares, each among their own kind) must
increase, so every phase gets frames. At a transition the next phase's caps
replace the previous ones (caps it omits are removed) and workloads it omits
are stopped, or frozen if the phase they ran in says ``on_exit: pause``; a
later phase that lists the same workload with the same settings resumes it.

Workloads (``kind`` and that kind's fields; ``name`` is optional and unique in
its phase, except for the co-tenant, where it picks the model):

- ``stress-cpu``: ``workers`` (>= 1), ``method`` (stress-ng CPU method, default double), ``timeout_s``
- ``stress-stream``: ``workers``, ``l3_size`` (e.g. ``32M``), ``timeout_s``
- ``stress-vm``: ``workers``, ``bytes`` (``512M`` or a whole per cent of memory, ``50%``), ``timeout_s``
- ``squeezegpu``: ``duty_cycle`` (0..1), ``matmul_n`` (default 4096), ``vram_mb`` (>= 0), ``device``
  (cuda | cuda:N | cpu), ``period_s``, ``dtype``, ``backend``, ``threads``, ``timeout_s``
- ``cotenant``: ``model`` (flow | sam3, default flow), ``prompt``, ``checkpoint``

The fields, their defaults and the values they take are the workload schema's
(``constraints.workloads.schema``), which the workload classes use too.

The whole file is checked before anything starts. A problem is reported as
``FILE:LINE: FIELD: expected ..., got ...``, e.g.
``e6.yaml:7: phases[1].caps.cpu: expected a number > 0 (cores), got 'half'``.
Shares that become frame indices are checked against the selection by
``Scenario.resolve``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from pytest_slamsqueeze.constraints.workloads import schema as workload_schema
from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.core.capkinds import KEYS as CAP_KEYS
from pytest_slamsqueeze.core.spec import Phase

ON_EXIT = ("stop", "pause")
TOP_KEYS = ("name", "experiment", "deadline", "phases")
PHASE_KEYS = ("name", "until_frame", "duration_s", "caps", "workloads", "on_exit")


class ScenarioError(ValueError):
    """A scenario that cannot run; the message names the file, line and field where known."""


ScenarioPhase = Phase  # a scenario's phases are the run spec's, shares unresolved


@dataclass
class Scenario:
    name: str
    phases: list[Phase]
    deadline: bool = True
    source: str | None = None  # the YAML file, when there is one
    experiment: str | None = None
    end_lines: dict[int, int] = field(default_factory=dict, compare=False, repr=False)  # phase -> line of its end

    @property
    def slug(self) -> str:
        """The id part: the scenario file's stem, else caps/workloads (``cpu0.5``, ``no-deadline``)."""
        if self.source:
            return Path(self.source).stem
        first = self.phases[0] if self.phases else Phase()
        if len(self.phases) > 1:
            return self.name
        return label_for(first.caps, first.workloads, self.deadline)

    @property
    def caps(self) -> dict[str, float]:
        """The first phase's caps (the whole run's, for one-phase scenarios)."""
        return dict(self.phases[0].caps) if self.phases else {}

    def resolve(self, n_frames: int) -> list[Phase]:
        """Phases for the run spec, with shares of the selection turned into frame indices.

        Only here is the selection's size known, so only here can a share be
        found to leave a phase without frames, or an index to lie past the end.
        """
        out = []
        last_end, last_name = 0, ""
        for i, p in enumerate(self.phases):
            until = p.until_frame
            if p.until_share is not None:
                until = int(math.floor(p.until_share * n_frames + 1e-9))
            if until is not None:
                got = f"frame {until}" + (f" ({p.until_share * 100:g}% of {n_frames})" if p.until_share is not None else "")
                if not 0 < until < n_frames:
                    self._fail_end(i, p, f"expected a frame inside the selection of {n_frames} frames "
                                         f"(1 to {n_frames - 1}), got {got}")
                if until <= last_end:
                    self._fail_end(i, p, f"expected a frame after {last_end} (where phase {last_name!r} ends), "
                                         f"got {got}")
                last_end, last_name = until, p.name
            out.append(dataclasses.replace(p, caps=dict(p.caps), workloads=[dict(w) for w in p.workloads],
                                           until_frame=until, until_share=None))
        return out

    def _fail_end(self, index: int, phase: Phase, message: str) -> NoReturn:
        if self.source:
            where = self.source + (f":{self.end_lines[index]}" if index in self.end_lines else "")
        else:
            where = f"scenario {self.name!r}"
        raise ScenarioError(f"{where}: phases[{index}].until_frame: {message}")


def _fmt_number(v: float) -> str:
    return f"{v:g}"


def label_for(caps: dict[str, float], workloads: list[dict[str, Any]], deadline: bool) -> str:
    """Readable id part, e.g. ``cpu0.5``, ``mem200``, ``stress-cpu8``, ``no-deadline``."""
    parts = [f"{capkinds.KINDS[k].label}{_fmt_number(v)}" for k, v in caps.items()]
    for w in workloads:
        size = w.get("workers", w.get("duty_cycle", w.get("model", "")))
        parts.append(f"{w['kind']}{size}")
    if not deadline:
        parts.insert(0, "no-deadline")
    return "-".join(parts) or "deadline"


# -- value checks, shared by inline constraints and files ---------------------------


@dataclass(frozen=True)
class _Field:
    """What one field accepts, said the way the error message says it."""

    expected: str
    ok: Callable[[Any], bool]
    required: bool = False


def _is_number(v: Any) -> bool:
    """Booleans are ints in Python but never a number of cores in a scenario."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_text(v: Any) -> bool:
    return isinstance(v, str) and v.strip() != ""


_SIZE = re.compile(r"^\d+[KMGkmg]?$")
_SHARE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*%\s*$")


def _share(v: Any) -> float | None:
    """``"30%"`` as 0.3; None for anything that is not written as a percentage."""
    m = _SHARE.match(v) if isinstance(v, str) else None
    return float(m.group(1)) / 100 if m else None


def _cap_field(key: str) -> _Field:
    kind = capkinds.KINDS[key]
    return _Field(kind.expected, lambda v: kind.problem(v) is None)


_NAME = _Field("a non-empty name", _is_text)
def _got(v: Any) -> str:
    if v is None:
        return "nothing"
    if isinstance(v, Mapping):
        return "a mapping"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, str):
        try:
            float(v)
        except ValueError:
            return repr(v)
        return f"{v!r} (text, not a number)"
    return repr(v)


def _one_of(names: Iterable[str]) -> str:
    return f"expected one of {', '.join(names)}"


def _hint(wrong: Any, names: Iterable[str]) -> str:
    """`` (did you mean 'caps'?)`` for a near miss, since most bad keys are typos."""
    close = difflib.get_close_matches(wrong, list(names), n=1) if isinstance(wrong, str) else []
    return f" (did you mean {close[0]!r}?)" if close else ""


@dataclass(frozen=True)
class _Problem:
    """The first thing wrong with a spec; ``key`` None means the spec as a whole."""

    key: str | None
    message: str
    at_key: bool = False  # point at the key itself (unknown keys), not at its value


def _workload_problem(spec: Mapping[str, Any]) -> _Problem | None:
    """The workload schema's first problem with ``spec``, said as a scenario error."""
    p = workload_schema.problem(dict(spec), scenario=True)
    if p is None:
        return None
    kind = spec.get("kind")
    if p.what == "kind":
        if p.key is None:
            return _Problem(None, f"missing 'kind'; expected {p.expected}")
        return _Problem("kind", f"expected {p.expected}, got {_got(p.value)}{_hint(p.value, workload_schema.KINDS)}")
    if p.what == "unknown":
        names = workload_schema.fields(kind)
        return _Problem(p.key, f"unknown field for {kind}; {_one_of(names)}{_hint(p.key, names)}", at_key=True)
    if p.what == "missing":
        return _Problem(None, f"missing {p.key!r} for {kind}; expected {p.expected}")
    return _Problem(p.key, f"expected {p.expected}, got {_got(p.value)}")


def _workload_names(workloads: Sequence[Mapping[str, Any]]) -> list[str]:
    """The names the orchestrator gives a phase's workloads (``name``, else ``kind-N``)."""
    counts: dict[str, int] = {}
    names = []
    for w in workloads:
        counts[w["kind"]] = counts.get(w["kind"], 0) + 1
        names.append(w.get("name") or f"{w['kind']}-{counts[w['kind']]}")
    return names


def _duplicate_name(workloads: Sequence[Mapping[str, Any]]) -> int | None:
    """The index of the first workload whose name an earlier one in the phase already has."""
    seen: set[str] = set()
    for i, name in enumerate(_workload_names(workloads)):
        if name in seen:
            return i
        seen.add(name)
    return None


_DUPLICATE_WORKLOAD = "expected a name no other workload of this phase has (the orchestrator tracks them by name)"


def check_cap(key: str, value: Any, where: str = "") -> float:
    """A marker's cap as a float; the messages are the ones marker errors have always had."""
    prefix = f"{where}: " if where else ""
    if key not in CAP_KEYS:
        raise ScenarioError(f"{prefix}unknown cap {key!r}; expected one of {', '.join(CAP_KEYS)}")
    try:
        return capkinds.KINDS[key].check(value, f"cap {key}")
    except capkinds.CapValueError as exc:
        raise ScenarioError(f"{prefix}{exc}") from None


def check_workloads(workloads: list[dict[str, Any]], where: str = "") -> list[dict[str, Any]]:
    """Copies of ``workloads`` after the checks a scenario file gets, so a marker's typo fails alike."""
    prefix = f"{where}: " if where else ""
    out = [dict(w) for w in workloads]
    for i, w in enumerate(out):
        problem = _workload_problem(w)
        if problem is not None:
            path = f"workloads[{i}]" + (f".{problem.key}" if problem.key else "")
            raise ScenarioError(f"{prefix}{path}: {problem.message}")
    dup = _duplicate_name(out)
    if dup is not None:
        raise ScenarioError(f"{prefix}workloads[{dup}].name: {_DUPLICATE_WORKLOAD}, got {_workload_names(out)[dup]!r}")
    return out


def inline(caps: dict[str, Any] | None = None, workloads: list[dict[str, Any]] | None = None,
           deadline: bool = True, name: str | None = None, experiment: str | None = None) -> Scenario:
    """A one-phase scenario from a test's marker or parameters."""
    checked = {k: check_cap(k, v) for k, v in (caps or {}).items() if v is not None}
    wl = check_workloads(list(workloads or []))
    return Scenario(name=name or label_for(checked, wl, deadline), deadline=deadline,
                    phases=[Phase(name="run", caps=checked, workloads=wl)], experiment=experiment)


# -- files -------------------------------------------------------------------------


def load(path: str | Path) -> Scenario:
    """The scenario in a YAML file, checked in full before anything is started."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read the scenario file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        at = len(data[: exc.start].decode("utf-8", "replace"))
        path = _show(_path_at(data.decode("utf-8", "replace"), at))
        raise ScenarioError(f"{p}:{line}: {path}: expected UTF-8 text, got byte {data[exc.start]:#04x}") from None
    return loads(text, str(p))


def loads(text: str, source: str = "<scenario>") -> Scenario:
    """The scenario in ``text``; ``source`` names it in errors and gives the default name."""
    return _Reader(source).scenario(_compose(text, source), default_name=Path(source).stem)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _show(path: str) -> str:
    return path or "(top level)"


def _compose(text: str, source: str) -> Node | None:
    """The document's node tree; PyYAML's own errors are restated with the field they fall in."""
    try:
        return yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 1
        # a second document starts after the first has ended: no field is open there
        path = _path_at(text, mark.index) if mark and "another document" not in (exc.problem or "") else ""
        raise ScenarioError(f"{source}:{line}: {_show(path)}: {_syntax_message(exc)}") from None
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        blanked = text[: exc.position] + " " + text[exc.position + 1:]
        raise ScenarioError(f"{source}:{line}: {_show(_path_at(blanked, exc.position))}: expected printable "
                            f"text, got the control character {chr(exc.character)!r}") from None


def _syntax_message(exc: yaml.MarkedYAMLError) -> str:
    problem, context = exc.problem or "", exc.context or ""
    if "'\\t'" in problem:
        return "expected spaces for indentation, got a tab (YAML does not allow tabs there)"
    if "another document" in problem:
        return "expected one YAML document, got a second one ('---')"
    where = ""
    if context and exc.context_mark is not None and exc.problem_mark is not None \
            and exc.context_mark.line != exc.problem_mark.line:
        where = f" ({context}, opened at line {exc.context_mark.line + 1})"
    elif context:
        where = f" ({context})"
    return f"expected valid YAML: {problem}{where}"


class _Frame:
    """Where the event walk is inside one mapping or sequence."""

    def __init__(self, is_map: bool) -> None:
        self.is_map = is_map
        self.key: str | None = None
        self.awaiting_key = True
        self.index = -1


def _path_at(text: str, index: int) -> str:
    """The field path at character ``index``, from the parser's events before it.

    A syntax error has no node to ask, but the events up to the error still say
    which field the reader was in, and that is what a user needs to find it.
    """
    frames: list[_Frame] = []

    def begin() -> None:
        if frames and not frames[-1].is_map:
            frames[-1].index += 1

    def end(scalar: str | None) -> None:
        if frames and frames[-1].is_map:
            top = frames[-1]
            if top.awaiting_key:
                top.key, top.awaiting_key = (scalar if scalar is not None else "?"), False
            else:
                top.awaiting_key = True

    try:
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            if ev.start_mark.index >= index:
                break
            if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                begin()
                frames.append(_Frame(isinstance(ev, yaml.MappingStartEvent)))
            elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                frames.pop()
                end(None)
            elif isinstance(ev, (yaml.ScalarEvent, yaml.AliasEvent)):
                begin()
                if ev.end_mark.index >= index:  # the problem is in (or right after) this value
                    break
                end(ev.value if isinstance(ev, yaml.ScalarEvent) else None)
    except yaml.YAMLError:
        pass
    path = ""
    for f in frames:
        if f.is_map and not f.awaiting_key and f.key is not None:
            path = _join(path, f.key)
        elif not f.is_map and f.index >= 0:
            path += f"[{f.index}]"
    return path


class _Reader:
    """One file's node tree turned into a Scenario, each problem reported at its node."""

    def __init__(self, source: str) -> None:
        self.source = source
        self._constructor = yaml.constructor.SafeConstructor()

    def fail(self, node: Node, path: str, message: str) -> NoReturn:
        raise ScenarioError(f"{self.source}:{node.start_mark.line + 1}: {_show(path)}: {message}")

    def value(self, node: Node, path: str) -> Any:
        try:
            return self._constructor.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc)
            self.fail(node, path, f"expected a plain value, got one YAML cannot read safely ({problem})")

    def expect(self, node: Node, path: str, expected: str) -> NoReturn:
        if isinstance(node, MappingNode):
            got = "a mapping"
        elif isinstance(node, SequenceNode):
            got = "a list" if node.value else "an empty list"
        else:
            got = _got(self.value(node, path))
        self.fail(node, path, f"expected {expected}, got {got}")

    def mapping(self, node: Node, path: str, known: Iterable[str] | None,
                expected: str) -> dict[str, tuple[Node, Node]]:
        """Keys to (key node, value node), refusing duplicates PyYAML would silently drop."""
        if not isinstance(node, MappingNode):
            self.expect(node, path, expected)
        out: dict[str, tuple[Node, Node]] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, ScalarNode):
                self.expect(key_node, path, "a field name")
            key = str(key_node.value)
            if key in out:
                first = out[key][0].start_mark.line + 1
                self.fail(key_node, _join(path, key), f"expected each key once, got it again (first at line {first})")
            if known is not None and key not in known:
                self.fail(key_node, _join(path, key), f"unknown key; {_one_of(known)}{_hint(key, known)}")
            out[key] = (key_node, value_node)
        return out

    def checked(self, node: Node, path: str, f: _Field) -> Any:
        value = self.value(node, path)
        if not f.ok(value):
            self.fail(node, path, f"expected {f.expected}, got {_got(value)}")
        return value

    def scenario(self, root: Node | None, default_name: str) -> Scenario:
        if root is None:
            raise ScenarioError(f"{self.source}:1: (top level): expected a scenario (a mapping with 'phases'), "
                                f"got an empty file")
        top = self.mapping(root, "", TOP_KEYS, "a scenario (a mapping with 'phases')")
        name = self.checked(top["name"][1], "name", _NAME) if "name" in top else default_name
        experiment = self.checked(top["experiment"][1], "experiment", _NAME) if "experiment" in top else None
        deadline = True
        if "deadline" in top:
            deadline = self.checked(top["deadline"][1], "deadline",
                                    _Field("true or false", lambda v: isinstance(v, bool)))
        if "phases" not in top:
            self.fail(root, "phases", "expected a list of phases, got none")
        node = top["phases"][1]
        if not isinstance(node, SequenceNode) or not node.value:
            self.expect(node, "phases", "a non-empty list of phases")
        phases = [self.phase(n, f"phases[{i}]", last=i == len(node.value) - 1) for i, n in enumerate(node.value)]
        self.check_order(node.value, phases)
        ends = {i: self.mapping(n, "", None, "")["until_frame"][1].start_mark.line + 1
                for i, n in enumerate(node.value) if "until_frame" in self.mapping(n, "", None, "")}
        return Scenario(name=name, phases=phases, deadline=deadline, source=self.source, experiment=experiment,
                        end_lines=ends)

    def phase(self, node: Node, path: str, last: bool) -> Phase:
        fields = self.mapping(node, path, PHASE_KEYS, "a phase (a mapping with 'name' and its end)")
        if "name" not in fields:
            self.fail(node, path, "expected a 'name' for the phase (it labels the phase in the results)")
        phase = Phase(name=self.checked(fields["name"][1], _join(path, "name"), _NAME))
        ends = [k for k in ("until_frame", "duration_s") if k in fields]
        if last and ends:
            self.fail(fields[ends[0]][0], _join(path, ends[0]),
                      "expected no end on the last phase (it lasts until the run does); add a phase after it")
        if not last and not ends:
            self.fail(node, path, "expected an end: until_frame (a frame index, or a share like '30%') "
                                  "or duration_s (seconds); only the last phase has none")
        if len(ends) == 2:
            self.fail(fields["duration_s"][0], _join(path, "duration_s"),
                      "expected one end, got both until_frame and duration_s")
        if "until_frame" in fields:
            self.until_frame(fields["until_frame"][1], _join(path, "until_frame"), phase)
        if "duration_s" in fields:
            phase.duration_s = float(self.checked(fields["duration_s"][1], _join(path, "duration_s"),
                                                  _Field("a number > 0 (seconds)", lambda v: _is_number(v) and v > 0)))
        if "caps" in fields:
            phase.caps = self.caps(fields["caps"][1], _join(path, "caps"))
        if "workloads" in fields:
            phase.workloads = self.workloads(fields["workloads"][1], _join(path, "workloads"))
        if "on_exit" in fields:
            if last:
                self.fail(fields["on_exit"][0], _join(path, "on_exit"),
                          "expected on_exit only before another phase (the run's end stops every workload)")
            phase.on_exit = self.checked(fields["on_exit"][1], _join(path, "on_exit"),
                                         _Field("stop or pause", lambda v: v in ON_EXIT))
        return phase

    def until_frame(self, node: Node, path: str, phase: Phase) -> None:
        value = self.value(node, path)
        share = _share(value)
        if _is_int(value) and value >= 1:
            phase.until_frame = value
        elif share is not None and 0 < share < 1:
            phase.until_share = share
        elif share is not None:
            self.fail(node, path, f"expected a share between 0% and 100% (both excluded), got {_got(value)}")
        else:
            self.fail(node, path, f"expected a frame index (an integer >= 1) or a share of the selection "
                                  f"like '30%', got {_got(value)}")

    def caps(self, node: Node, path: str) -> dict[str, float]:
        fields = self.mapping(node, path, CAP_KEYS, "a mapping of caps, e.g. {cpu: 0.5}")
        return {k: float(self.checked(v, _join(path, k), _cap_field(k))) for k, (_, v) in fields.items()}

    def workloads(self, node: Node, path: str) -> list[dict[str, Any]]:
        if not isinstance(node, SequenceNode):
            self.expect(node, path, "a list of workloads, e.g. [{kind: stress-cpu, workers: 4}]")
        out = []
        for i, item in enumerate(node.value):
            where = f"{path}[{i}]"
            fields = self.mapping(item, where, None, "a workload (a mapping with 'kind')")
            spec = {k: self.value(v, _join(where, k)) for k, (_, v) in fields.items()}
            problem = _workload_problem(spec)
            if problem is not None:
                if problem.key is None:
                    self.fail(item, where, problem.message)
                key_node, value_node = fields[problem.key]
                self.fail(key_node if problem.at_key else value_node, _join(where, problem.key), problem.message)
            out.append(spec)
        dup = _duplicate_name(out)
        if dup is not None:
            item = node.value[dup]
            fields = self.mapping(item, "", None, "")
            at = fields["name"][1] if "name" in fields else item
            self.fail(at, f"{path}[{dup}].name", f"{_DUPLICATE_WORKLOAD}, got {_workload_names(out)[dup]!r}")
        return out

    def check_order(self, nodes: list[Node], phases: list[Phase]) -> None:
        """Unique names, and frame ends that grow: the checks that need more than one phase."""
        seen: dict[str, int] = {}
        last_index: tuple[int, str] | None = None
        last_share: tuple[float, str] | None = None
        for i, (node, p) in enumerate(zip(nodes, phases)):
            fields = self.mapping(node, "", None, "")
            if p.name in seen:
                self.fail(fields["name"][1], f"phases[{i}].name",
                          f"expected a name no other phase has, got {p.name!r} (also phases[{seen[p.name]}])")
            seen[p.name] = i
            at, path = (fields["until_frame"][1] if "until_frame" in fields else node), f"phases[{i}].until_frame"
            if p.until_frame is not None:
                if last_index is not None and p.until_frame <= last_index[0]:
                    self.fail(at, path, f"expected a frame after {last_index[0]} (where phase {last_index[1]!r} "
                                        f"ends), got {p.until_frame}")
                last_index = (p.until_frame, p.name)
            if p.until_share is not None:
                if last_share is not None and p.until_share <= last_share[0]:
                    self.fail(at, path, f"expected a share above {last_share[0] * 100:g}% (where phase "
                                        f"{last_share[1]!r} ends), got '{p.until_share * 100:g}%'")
                last_share = (p.until_share, p.name)
