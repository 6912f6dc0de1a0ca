"""The workload schema: each kind's fields, defaults and accepted values, defined once (pydantic v2).

The scenario check (files and markers, before anything starts) and the
workload classes (when a workload is created) both validate a spec here, so a
spec one accepts the other runs: sizes and shares are what stress-ng takes
(``50%``, not ``50.5%``), and every field a class reads (``timeout_s``,
``period_s``, ``dtype``, ``backend``, ``threads``) is one a scenario may set.

The one difference is deliberate and said here: a scenario must name the load
it puts beside the system (``workers`` of a stressor, ``duty_cycle`` of
SqueezeGPU, ``SCENARIO_REQUIRES``), while a class built directly takes the
default. What depends on the host (stress-ng's own method list, a GPU, SAM 3's
weights) is checked by the classes, not here.
"""

import math
import re
from dataclasses import dataclass
from typing import Annotated, Any, Callable

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, WrapValidator, model_validator
from pydantic_core import PydanticCustomError

from pytest_slamsqueeze.constraints.workloads.base import (BACKENDS, DEFAULT_L3_SIZE, DEFAULT_TIMEOUT_S,
                                                           DEFAULT_VM_BYTES, DTYPES, MODELS, PERIOD_S)


_SIZE = re.compile(r"^[1-9][0-9]*[bkmgBKMG]?$")  # what stress-ng takes as a size
_PERCENT = re.compile(r"^([1-9][0-9]?|100)%$")  # and as a share of memory (whole per cent)
_METHOD = re.compile(r"^[a-z0-9_]+$")
_DEVICE = re.compile(r"^(cpu|cuda(:[0-9]+)?)$")


def number(v: Any) -> bool:
    """Booleans are ints in Python but never a number of workers or seconds."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def integer(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def text(v: Any) -> bool:
    return isinstance(v, str) and v.strip() != ""


def _size(v: Any) -> bool:
    return (integer(v) and v >= 1) or (isinstance(v, str) and bool(_SIZE.match(v.strip())))


def _one_of(choices: tuple[str, ...]) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, str) and v in choices


def accepts(expected: str, ok: Callable[[Any], bool], as_float: bool = False) -> Any:
    """A field type that takes what ``ok`` accepts; its error says ``expected`` (and the class's form)."""
    def check(value: Any, handler: Any) -> Any:
        if not ok(value):
            raise PydanticCustomError("expected", "expected {expected}", {"expected": expected})
        return handler(float(value) if as_float else value)

    return Annotated[Any, WrapValidator(check), Field(description=expected)]


Name = accepts("a non-empty name", text)
Text = accepts("a text prompt", text)
Path = accepts("the path of the model's weights", text)
Workers = accepts("an integer >= 1 (stress-ng workers)", lambda v: integer(v) and v >= 1)
Seconds = accepts("a number of seconds > 0", lambda v: number(v) and v > 0, as_float=True)
Method = accepts("a stress-ng CPU method, e.g. 'double'", lambda v: isinstance(v, str) and bool(_METHOD.match(v)))
Size = accepts("a size like '32M' (bytes, optionally with K, M or G)", _size)
SizeOrShare = accepts("a size like '512M' or a whole per cent of memory like '50%'",
                      lambda v: _size(v) or (isinstance(v, str) and bool(_PERCENT.match(v.strip()))))
Duty = accepts("a number from 0 to 1 (busy share of each period)", lambda v: number(v) and 0 <= v <= 1, as_float=True)
MatrixSize = accepts("an integer >= 1 (matrix size)", lambda v: integer(v) and v >= 1)
VramMb = accepts("an integer >= 0 (MB)", lambda v: integer(v) and v >= 0)
Device = accepts("'cuda' or 'cpu' (or 'cuda:N' for GPU N)", lambda v: isinstance(v, str) and bool(_DEVICE.match(v)))
Dtype = accepts(f"one of {', '.join(DTYPES)}", _one_of(DTYPES))
Backend = accepts(f"one of {', '.join(BACKENDS)}", _one_of(BACKENDS))
Threads = accepts("an integer >= 1 (CPU threads)", lambda v: integer(v) and v >= 1)
Model = accepts("'flow' or 'sam3' (the co-tenant to run)", _one_of(MODELS))


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: str
    name: Name = None

    @model_validator(mode="after")
    def _scenario_names_its_load(self, info: ValidationInfo) -> Any:
        """Validated with ``context={"scenario": True}``, the fields of ``SCENARIO_REQUIRES`` must be set."""
        if info.context and info.context.get("scenario"):
            for key in SCENARIO_REQUIRES.get(self.kind, ()):
                if key not in self.model_fields_set:
                    raise PydanticCustomError("required_in_scenario", "missing '{key}' for {kind}; expected {expected}",
                                              {"key": key, "kind": self.kind, "expected": fields(self.kind)[key]})
        return self


class _Stress(_Spec):
    workers: Workers = 1
    timeout_s: Seconds = DEFAULT_TIMEOUT_S


class StressCpu(_Stress):
    method: Method = "double"


class StressStream(_Stress):
    l3_size: Size = DEFAULT_L3_SIZE


class StressVm(_Stress):
    bytes: SizeOrShare = DEFAULT_VM_BYTES


class SqueezeGpu(_Spec):
    duty_cycle: Duty = 0.5
    matmul_n: MatrixSize = 4096
    vram_mb: VramMb = 0
    device: Device = "cuda"
    period_s: Seconds = PERIOD_S
    dtype: Dtype = "float32"
    backend: Backend = "auto"
    threads: Threads = None
    timeout_s: Seconds = DEFAULT_TIMEOUT_S


class CoTenant(_Spec):
    model: Model = "flow"
    prompt: Text = "chair"
    checkpoint: Path = None


SPECS: dict[str, type[_Spec]] = {"stress-cpu": StressCpu, "stress-stream": StressStream, "stress-vm": StressVm,
                                 "squeezegpu": SqueezeGpu, "cotenant": CoTenant}
KINDS = tuple(SPECS)
#: fields a scenario (file or marker) must set, though a class built directly has a default
SCENARIO_REQUIRES = {"stress-cpu": ("workers",), "stress-stream": ("workers",), "stress-vm": ("workers",),
                     "squeezegpu": ("duty_cycle",)}


def fields(kind: str) -> dict[str, str]:
    """The fields of ``kind`` besides ``kind`` itself, and what each accepts."""
    return {k: (f.description or "") for k, f in SPECS[kind].model_fields.items() if k != "kind"}


@dataclass(frozen=True)
class Problem:
    """The first thing wrong with a spec; ``key`` None means the spec as a whole."""

    what: str  # "kind" (missing or unknown), "unknown" (field), "missing" (field), "value"
    key: str | None
    expected: str
    value: Any = None


def problem(spec: dict[str, Any], scenario: bool = False) -> Problem | None:
    """What is wrong with ``spec`` (in the order of its keys), or None; ``scenario`` adds its required fields."""
    if "kind" not in spec:
        return Problem("kind", None, f"one of {', '.join(KINDS)}")
    kind = spec["kind"]
    if not isinstance(kind, str) or kind not in SPECS:
        return Problem("kind", "kind", f"one of {', '.join(KINDS)}", kind)
    try:
        SPECS[kind].model_validate(spec, context={"scenario": scenario})
    except ValidationError as exc:
        order = list(spec)
        e = min(exc.errors(), key=lambda e: order.index(e["loc"][0]) if e["loc"] and e["loc"][0] in order else -1)
        if e["type"] == "required_in_scenario":
            return Problem("missing", e["ctx"]["key"], e["ctx"]["expected"])
        key = str(e["loc"][0])
        if e["type"] == "extra_forbidden":
            return Problem("unknown", key, ", ".join(["kind", *fields(kind)]), spec[key])
        return Problem("value", key, e["ctx"]["expected"] if e["type"] == "expected" else e["msg"], spec[key])
    return None


def parse(spec: dict[str, Any], where: str, error: type[Exception]) -> Any:
    """The spec as its kind's model, with every default filled in; ``error`` names the field otherwise."""
    p = problem(spec)
    if p is None:
        return SPECS[spec["kind"]].model_validate(spec)
    if p.what == "kind":
        raise error(f"{where}: 'kind' must be {p.expected}, found {p.value!r}")
    if p.what == "unknown":
        raise error(f"{where}: unknown key '{p.key}' (known: {p.expected})")
    raise error(f"{where}: '{p.key}' must be {p.expected}, found {p.value!r}")
