"""What a scenario file may say, as pydantic v2 models, and pydantic's errors said as today's messages.

The models hold every rule of a scenario file: its keys, each field's values
(caps from the cap registry, workloads from the workload schema), and the
rules that need more than one field (one end per phase but the last, ends
that grow, unique names). ``first_problem`` turns the first of pydantic's
errors into the field path and the message a user reads, ``expected ...,
got ...`` with a hint for near-miss names, and says which node of the file
it points at (the key or its value) so the reader can add the line.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Optional, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, TypeAdapter, ValidationError, create_model, \
    field_validator, model_validator
from pydantic_core import PydanticCustomError

from pytest_slamsqueeze.constraints.scenario_yaml import Loc, path_of
from pytest_slamsqueeze.constraints.workloads import schema as workload_schema
from pytest_slamsqueeze.constraints.workloads.schema import Name, accepts
from pytest_slamsqueeze.core import capkinds

_SHARE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*%\s*$")
DUPLICATE_WORKLOAD = "expected a name no other workload of this phase has (the orchestrator tracks them by name)"


def share(v: Any) -> float | None:
    """``"30%"`` as 0.3; None for anything that is not written as a percentage."""
    m = _SHARE.match(v) if isinstance(v, str) else None
    return float(m.group(1)) / 100 if m else None


def _end(value: Any) -> Any:
    s = share(value)
    if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
        return value
    if s is not None and 0 < s < 1:
        return value
    expected = ("a share between 0% and 100% (both excluded)" if s is not None else
                "a frame index (an integer >= 1) or a share of the selection like '30%'")
    raise PydanticCustomError("expected", "expected {expected}", {"expected": expected})


def at(loc: Loc, message: str, key: bool = False) -> PydanticCustomError:
    """An error at ``loc`` below the validator's own place (its key with ``key``), with the whole message."""
    return PydanticCustomError("at", "{message}", {"loc": loc, "message": message, "key": key})


def workload_names(workloads: Sequence[Mapping[str, Any]]) -> list[str]:
    """The names the orchestrator gives a phase's workloads (``name``, else ``kind-N``)."""
    counts: dict[str, int] = {}
    names = []
    for w in workloads:
        counts[w["kind"]] = counts.get(w["kind"], 0) + 1
        names.append(w.get("name") or f"{w['kind']}-{counts[w['kind']]}")
    return names


def unique_names(items: Any) -> Any:
    """``items`` if no two workloads of a phase have one name (when they are workloads at all)."""
    ok = isinstance(items, list) and all(isinstance(w, dict) and isinstance(w.get("kind"), str) for w in items)
    seen: set[str] = set()
    for i, name in enumerate(workload_names(items) if ok else ()):
        if name in seen:
            raise at((i, "name"), f"{DUPLICATE_WORKLOAD}, got {name!r}")
        seen.add(name)
    return items


def _kind_tag(v: Any) -> str | None:
    kind = v.get("kind") if isinstance(v, dict) else None
    return None if kind is None else str(kind)


Caps = create_model("Caps", __config__=ConfigDict(extra="forbid"), **{
    key: (accepts(kind.expected, lambda v, kind=kind: kind.problem(v) is None, as_float=True), None)
    for key, kind in capkinds.KINDS.items()})
Workload = Annotated[Union[tuple(Annotated[m, Tag(k)] for k, m in workload_schema.SPECS.items())],
                     Discriminator(_kind_tag)]
Workloads = list[Workload]
Duration = accepts("a number > 0 (seconds)", lambda v: workload_schema.number(v) and v > 0, as_float=True)
OnExit = accepts("stop or pause", lambda v: isinstance(v, str) and v in ("stop", "pause"))
Flag = accepts("true or false", lambda v: isinstance(v, bool))


class PhaseModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: Name
    until_frame: Annotated[Any, Field(description="end")] = None
    duration_s: Duration = None
    caps: Optional[Caps] = None  # type: ignore[valid-type]
    workloads: Workloads = []
    on_exit: OnExit = "stop"

    @field_validator("until_frame")
    @classmethod
    def check_end(cls, v: Any) -> Any:
        return _end(v)

    @field_validator("workloads", mode="before")
    @classmethod
    def check_names(cls, items: Any) -> Any:
        return unique_names(items)


class ScenarioModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: Name = None
    experiment: Name = None
    deadline: Flag = True
    phases: Annotated[list[PhaseModel], Field(min_length=1)]

    @model_validator(mode="after")
    def _ends_and_names(self) -> "ScenarioModel":
        last_index: tuple[int, str] | None = None
        last_share: tuple[float, str] | None = None
        names: dict[str, int] = {}
        for i, p in enumerate(self.phases):
            ends = [k for k in ("until_frame", "duration_s") if k in p.model_fields_set]
            if i == len(self.phases) - 1 and ends:
                raise at(("phases", i, ends[0]), "expected no end on the last phase (it lasts until the run does); "
                                                 "add a phase after it", key=True)
            if i < len(self.phases) - 1 and not ends:
                raise at(("phases", i), "expected an end: until_frame (a frame index, or a share like '30%') "
                                        "or duration_s (seconds); only the last phase has none")
            if len(ends) == 2:
                raise at(("phases", i, "duration_s"), "expected one end, got both until_frame and duration_s", key=True)
            if "on_exit" in p.model_fields_set and i == len(self.phases) - 1:
                raise at(("phases", i, "on_exit"), "expected on_exit only before another phase (the run's end "
                                                   "stops every workload)", key=True)
            if p.name in names:
                raise at(("phases", i, "name"), f"expected a name no other phase has, got {p.name!r} "
                                                f"(also phases[{names[p.name]}])")
            names[p.name] = i
            where = ("phases", i, "until_frame")
            s = share(p.until_frame)
            if s is None and p.until_frame is not None:
                if last_index is not None and p.until_frame <= last_index[0]:
                    raise at(where, f"expected a frame after {last_index[0]} (where phase {last_index[1]!r} ends), "
                                    f"got {p.until_frame}")
                last_index = (p.until_frame, p.name)
            if s is not None:
                if last_share is not None and s <= last_share[0]:
                    raise at(where, f"expected a share above {last_share[0] * 100:g}% (where phase {last_share[1]!r} "
                                    f"ends), got '{s * 100:g}%'")
                last_share = (s, p.name)
        return self


WORKLOADS = TypeAdapter(Workloads)

# what a container at each place is, for "expected <this>, got ..." ("#" is any index)
CONTAINERS: dict[tuple[str, ...], str] = {
    (): "a scenario (a mapping with 'phases')",
    ("phases",): "a non-empty list of phases",
    ("phases", "#"): "a phase (a mapping with 'name' and its end)",
    ("phases", "#", "caps"): "a mapping of caps, e.g. {cpu: 0.5}",
    ("phases", "#", "workloads"): "a list of workloads, e.g. [{kind: stress-cpu, workers: 4}]",
    ("phases", "#", "workloads", "#"): "a workload (a mapping with 'kind')",
}
KEYS: dict[tuple[str, ...], tuple[str, ...]] = {
    (): tuple(ScenarioModel.model_fields),
    ("phases", "#"): tuple(PhaseModel.model_fields),
    ("phases", "#", "caps"): capkinds.KEYS,
}


def got(v: Any) -> str:
    if v is None:
        return "nothing"
    if isinstance(v, Mapping):
        return "a mapping"
    if isinstance(v, list):
        return "a list" if v else "an empty list"
    if isinstance(v, str):
        try:
            float(v)
        except ValueError:
            return repr(v)
        return f"{v!r} (text, not a number)"
    return repr(v)


def one_of(names: Iterable[str]) -> str:
    return f"expected one of {', '.join(names)}"


def hint(wrong: Any, names: Iterable[str]) -> str:
    """`` (did you mean 'caps'?)`` for a near miss, since most bad keys are typos."""
    close = difflib.get_close_matches(wrong, list(names), n=1) if isinstance(wrong, str) else []
    return f" (did you mean {close[0]!r}?)" if close else ""


@dataclass(frozen=True)
class Problem:
    loc: Loc  # where in the data (list indices as ints)
    message: str
    key: bool = False  # point at the key of ``loc`` (unknown, repeated, misplaced keys), not at its value
    missing: bool = False  # ``loc`` is not in the data: point at the mapping that lacks it

    @property
    def path(self) -> str:
        return path_of(self.loc)


def _value(data: Any, loc: Loc) -> Any:
    for part in loc:
        data = data[part]
    return data


def _clean(loc: Loc) -> Loc:
    """Without the union tags pydantic puts after a workload's index."""
    out: list[Union[int, str]] = []
    for part in loc:
        if isinstance(part, str) and part in workload_schema.SPECS and out and isinstance(out[-1], int):
            continue
        out.append(part)
    return tuple(out)


def _problem(e: Mapping[str, Any], data: Any, base: Loc) -> Problem:
    loc = base + _clean(tuple(e["loc"]))
    shape = tuple("#" if isinstance(p, int) else p for p in loc)
    kind, ctx = e["type"], e.get("ctx") or {}
    if kind == "at":
        return Problem(loc + tuple(ctx["loc"]), ctx["message"], ctx["key"])
    if kind == "expected":
        return Problem(loc, f"expected {ctx['expected']}, got {got(e['input'])}")
    if kind == "missing":
        if shape == ("phases",):
            return Problem(loc, "expected a list of phases, got none", missing=True)
        return Problem(loc[:-1], f"expected a {loc[-1]!r} for the phase (it labels the phase in the results)")
    if kind == "extra_forbidden":
        if shape[:-1] in KEYS:
            names = KEYS[shape[:-1]]
            return Problem(loc, f"unknown key; {one_of(names)}{hint(loc[-1], names)}", key=True)
        w = _value(data, loc[:-1])
        names = tuple(workload_schema.fields(w["kind"]))
        return Problem(loc, f"unknown field for {w['kind']}; {one_of(names)}{hint(loc[-1], names)}", key=True)
    if kind == "required_in_scenario":
        return Problem(loc, e["msg"])
    if kind in ("union_tag_not_found", "union_tag_invalid") and isinstance(e["input"], dict):
        kinds = workload_schema.KINDS
        if "kind" not in e["input"]:
            return Problem(loc, f"missing 'kind'; {one_of(kinds)}")
        wrong = e["input"]["kind"]
        return Problem(loc + ("kind",), f"{one_of(kinds)}, got {got(wrong)}{hint(wrong, kinds)}")
    return Problem(loc, f"expected {CONTAINERS.get(shape, 'a valid value')}, got {got(e['input'])}")


def first_problem(exc: ValidationError, data: Any, order: Any = None, base: Loc = ()) -> Problem:
    """The problem to report of all pydantic found: the first in the file (``order`` ranks a Problem)."""
    problems = [_problem(e, data, base) for e in exc.errors()]
    return min(problems, key=order) if order is not None else problems[0]


def validate(data: Any) -> ScenarioModel:
    return ScenarioModel.model_validate(data, context={"scenario": True})


def check_workloads(workloads: list[dict[str, Any]]) -> Problem | None:
    """The first problem of a marker's workloads, as a file's would be said (paths from ``workloads``)."""
    try:
        WORKLOADS.validate_python(workloads, context={"scenario": True})
        unique_names(workloads)
    except ValidationError as exc:
        return first_problem(exc, {"workloads": workloads}, base=("workloads",))
    except PydanticCustomError as exc:
        ctx = exc.context or {}
        return Problem(("workloads",) + tuple(ctx["loc"]), ctx["message"])
    return None
