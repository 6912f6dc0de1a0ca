"""Command-line, environment and ini options, resolved once with one precedence.

Precedence is marker > command line > environment > ini > default, as in
pytest-timeout. Every value is checked here, at configure time, so a bad
option fails the session before collection with a message naming the option,
instead of failing every test later.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import pytest

from pytest_slamsqueeze.core.spec import POLICIES
from pytest_slamsqueeze.datasets import KINDS as DATASET_KINDS, DatasetError, parse_dataset_arg
from pytest_slamsqueeze.evaluation import gate
from pytest_slamsqueeze.reporting import PLOTS

EMBEDDED = "embedded"


@dataclass(frozen=True)
class Option:
    name: str  # --squeeze-NAME, ini squeeze_NAME, env SLAMSQUEEZE_NAME
    help: str
    default: Any = None
    type: Callable[[str], Any] = str
    flag: bool = False
    multiple: bool = False

    @property
    def cli(self) -> str:
        return "--squeeze-" + self.name

    @property
    def dest(self) -> str:
        return "squeeze_" + self.name.replace("-", "_")

    @property
    def env(self) -> str:
        return "SLAMSQUEEZE_" + self.name.replace("-", "_").upper()


def _positive_int(s: str) -> int:
    v = int(s)
    if v < 1:
        raise ValueError("must be an integer >= 1")
    return v


def _nonneg_int(s: str) -> int:
    v = int(s)
    if v < 0:
        raise ValueError("must be an integer >= 0")
    return v


def _positive_float(s: str) -> float:
    v = float(s)
    if not (math.isfinite(v) and v > 0):
        raise ValueError("must be a number > 0")
    return v


def _nonneg_float(s: str) -> float:
    v = float(s)
    if not (math.isfinite(v) and v >= 0):
        raise ValueError("must be a number >= 0")
    return v


def _baseline_name(s: str) -> str:
    """A baseline's name becomes a file name: letters, digits, '.', '_', '-', not starting with '.'."""
    if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,99}", s):
        raise ValueError("a baseline name is 1-100 letters, digits, '.', '_' or '-' (not starting with '.')")
    return s


def _one_of(choices: Iterable[str]) -> Callable[[str], str]:
    """The check of an option that takes one of ``choices``; its message lists them."""
    def check(s: str) -> str:
        if s not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}")
        return s

    return check


_policy = _one_of(POLICIES)
RUNTIMES = ("local", "podman")
runtime = _one_of(RUNTIMES)
_plots = _one_of(PLOTS)


def _shard(s: str) -> tuple[int, int]:
    from pytest_slamsqueeze.surface.shard import parse

    return parse(s)


def _bool(s: str) -> bool:
    low = str(s).strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off", ""):
        return False
    raise ValueError("must be true or false")


SENSORS = ("mono", "stereo", "rgbd", "mono-inertial", "stereo-inertial", "rgbd-inertial")


def _sensors(s: str) -> list[str]:
    out = [x.strip() for x in s.split(",") if x.strip()]
    bad = [x for x in out if x not in SENSORS + ("paper",)]
    if bad or not out:
        raise ValueError(f"{', '.join(bad) or 'nothing'}: expected some of {', '.join(SENSORS)} or 'paper'")
    return out


def _spread(s: str) -> str:
    if s not in ("none", "pm", "range"):
        raise ValueError("must be pm (mean±sd), range (min–max) or none")
    return s


def _tolerances(s: str) -> dict[str, float]:
    """``loss=5,ate=0.01,ate%=20,ate<0.05``: see evaluation/gate.py."""
    return gate.parse_tolerance(s)


def _alpha(s: str) -> float:
    v = float(s)
    if not 0.0 < v < 0.5:
        raise ValueError("must lie between 0 and 0.5 (0.05: one session in twenty may see a false regression)")
    return v


def _compare_fail(s: str) -> str:
    if s not in ("regressed", "inconclusive"):
        raise ValueError("must be regressed or inconclusive")
    return s


# What the paper used (its Setup section): 500 frames at the dataset's nominal rate (EuRoC 20 Hz, TUM 30 Hz,
# KITTI 10 Hz; the embedded synthetic sequence is EuRoC-style 20 Hz stereo + IMU), a 2-frame buffer,
# drop-oldest, no warm-up, 3 repeats. The caps, workloads, budgets and E6's 30 % / 20 % / 50 % split are
# the suites' own (suites/e1_cpu.py ... e6_recovery.py), which are the paper's.
PROFILES: dict[str, dict[str, Any]] = {
    "paper": {"frames": 500, "rate": None, "capacity": 2, "policy": "drop_oldest", "warmup": 0, "repeats": 3},
}


_profile = _one_of(PROFILES)
FINDINGS = ("report", "junit", "off")
findings_mode = _one_of(FINDINGS)


OPTIONS = [
    Option("profile", "settings preset: 'paper' = 500 frames at the nominal rate, buffer 2, drop_oldest, "
           "warmup 0, 3 repeats; options given explicitly still win", default=None, type=_profile),
    Option("dataset", f"dataset as KIND:PATH (KIND: {', '.join(DATASET_KINDS)}; 'synthetic:embedded' renders "
           "the default sequence); repeat for several", default=[f"synthetic:{EMBEDDED}"], multiple=True),
    Option("data-root", "folder that relative dataset paths are resolved against", default=None),
    Option("systems", "comma-separated SLAM systems to run (default: every installed one)", default=None),
    Option("sensors", "comma-separated sensor modes for tests whose slam marker names none or 'paper' "
           "(default: the kind's default; 'paper': each system's paper rows)", default=None, type=_sensors),
    Option("repeats", "runs per cell (the paper uses 3)", default=3, type=_positive_int),
    Option("frames", "frames of the sequence to select (default: all)", default=None, type=_positive_int),
    Option("first-frame", "index of the first selected frame", default=0, type=_nonneg_int),
    Option("rate", "camera rate in Hz (default: the dataset's nominal rate)", default=None, type=_positive_float),
    Option("capacity", "deadline iterator buffer capacity in frames", default=2, type=_positive_int),
    Option("policy", "deadline iterator drop policy: drop_oldest or drop_newest", default="drop_oldest", type=_policy),
    Option("warmup", "frames delivered on request and never dropped before the clock starts", default=0,
           type=_nonneg_int),
    Option("t-max-diff", "max timestamp difference for associating poses with ground truth (s); TUM uses 0.02",
           default=0.01, type=_positive_float),
    Option("results", "session results folder (default: .slamsqueeze/<date-time>)", default=None),
    Option("cache", "cache for rendered sequences and vocabularies (default: ~/.cache/slamsqueeze)", default=None),
    Option("telemetry-interval", "telemetry sampling interval in seconds", default=0.1, type=_positive_float),
    Option("timeout", "seconds before a run is killed and failed", default=900.0, type=_positive_float),
    Option("preload", "read every selected frame into memory before the clock starts", default=False,
           type=_bool, flag=True),
    Option("hami-lib", "path of HAMi-core's libvgpu.so for GPU memory/compute caps", default=None),
    Option("save", "store this session's cells as a baseline under NAME", default=None, type=_baseline_name),
    Option("compare", "compare each cell with the stored baseline NAME and fail regressions", default=None),
    Option("baselines", "folder of stored baselines (default: .slamsqueeze/baselines under the rootdir)",
           default=None),
    Option("tolerance", "the practical size of a change for --squeeze-compare, per metric (loss, ate, spe, rpe, "
           "poses, coverage, memory, cpu, cpu_peak, cpu_frame, handoff, startup): absolute ate=0.01, relative ate%=20, "
           "ceiling ate<0.05 / floor coverage>90; a regression must be beyond it and beyond the repeats' noise",
           default=gate.DEFAULT_TOLERANCE, type=_tolerances),
    Option("variant", "interleaved A/B: NAME[:python=PATH,system=module:Class,option.K=JSON,env.K=V], given "
           "twice (the reference A, then the candidate B); each cell runs both alternately and B is gated "
           "against A", default=[], multiple=True),
    Option("alpha", "family-wise error rate of a session's comparisons: the chance that the same code compared "
           "with itself reports any regression", default=0.05, type=_alpha),
    Option("compare-fail", "which verdicts fail a test: regressed, or inconclusive too (the repeats could not "
           "tell; the line says how many would)", default="regressed", type=_compare_fail),
    Option("spread", "spread over repeats in the tables, shown wherever a cell has more than one run: pm "
           "(mean±sd), range (min–max) or none", default="pm",
           type=_spread),
    Option("plots", "per-run timeline and trajectory plots at the session's end: all, failed (only runs that "
           "failed, were invalid or carry a warning; about 1 s of CPU per run saved) or none (no plots); "
           "`slamsqueeze report DIR` draws them later", default="failed", type=_plots),
    Option("runtime", "where the runner runs: local (a process in the run's cgroup) or podman (a container in "
           "it; images from `slamsqueeze containers build`)", default="local", type=runtime),
    Option("cpusets", "with pytest-xdist: give each worker its own cores instead of serialising runs",
           default=False, type=_bool, flag=True),
    Option("stall-timeout", "seconds without any frame progress after the system started before a run fails "
           "as stalled (0: off)", default=120.0, type=_nonneg_float),
    Option("final-save-timeout", "seconds the system's final save (finish(), after the last frame) may take before "
           "a run fails with 'final save exceeded' (0: off); the stall timeout does not apply to it",
           default=300.0, type=_nonneg_float),
    Option("quiet-cores", "CPU (cores) used on the host outside the run's groups above which a run is marked "
           "'host not quiet' (! in the tables, slam.warnings)", default=0.25, type=_nonneg_float),
    Option("quiet-steal", "CPU steal (% of the host's CPU time taken by the hypervisor) above which a run is "
           "marked 'host not quiet'", default=5.0, type=_nonneg_float),
    Option("slow-host", "a run whose CPU probe (a fixed loop timed before, during and after it) takes more than "
           "this many times the session's median run, and stands out from the session's spread, is marked 'host "
           "not quiet' too: the host ran slower than it can; against a stored baseline, a cell whose runs' probe differs by "
           "more than 10 % from the save's decides nothing (0: both off)", default=1.5, type=_nonneg_float),
    Option("isolate", "pin the harness, the system and the workloads to disjoint cores (needs 2 cores, 3 with "
           "workloads; says so when the host has fewer)", default=False, type=_bool, flag=True),
    Option("shard", "run shard K of N: a deterministic share of the session's cells, balanced by expected run "
           "time (repeats x frames / rate; every repeat and both A/B sides of a cell in one shard; plain tests in "
           "shard 1); `slamsqueeze merge` joins the shards' results folders", default=None, type=_shard),
    Option("findings", "the paper's findings at the session's end: report (findings.md/.json and the terminal), junit "
           "(also one JUnit testcase per finding: a finding not reproduced is a failed testcase and fails the session) "
           "or off (not judged)", default="report", type=findings_mode),
    Option("cap-startup", "apply the CPU cap from the runner's spawn, so the system's start-up runs under it too "
           "(default: from the system's ready, before its first frame)", default=False, type=_bool, flag=True),
    Option("device", "a device profile every cell stands for: its cores x per-core speed (this host calibrated "
           "against the device's published single-thread 7-Zip rating) as the CPU cap, its memory and GPU caps as "
           "ceilings, a column's caps read in device units; built in: jetson-orin-nano, raspberry-pi-5, laptop-4c, "
           "e5-desktop, e5-embedded (constraints/devices.py says what a quota cannot model)", default=None),
    Option("devices", "your own device profiles, one a line: 'NAME: cores=4 memory_mb=4096 rating=2100 "
           "source=\"...\" frames=camera' or 'NAME: like=raspberry-pi-5 memory_mb=4096'", default=[], multiple=True),
]


def add_options(parser: pytest.Parser) -> None:
    group = parser.getgroup("slamsqueeze", "SLAM runs under resource constraints (pytest-slamsqueeze)")
    for o in OPTIONS:
        default_text = o.default if not isinstance(o.default, list) else ", ".join(o.default)
        # argparse expands %-formats in help texts: a literal "ate%=20" broke ``pytest --help``
        help_text = f"{o.help} [env {o.env}; ini {o.dest}; default: {default_text}]".replace("%", "%%")
        if o.flag:
            group.addoption(o.cli, action="store_const", const="true", dest=o.dest, default=None, help=help_text)
        elif o.multiple:
            group.addoption(o.cli, action="append", dest=o.dest, default=None, metavar="VALUE", help=help_text)
        else:
            group.addoption(o.cli, action="store", dest=o.dest, default=None, metavar="VALUE", help=help_text)
        parser.addini(o.dest, help=o.help, type="linelist" if o.multiple else "string", default=None)


class OptionError(pytest.UsageError):
    pass


@dataclass
class Settings:
    values: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]


def _convert(o: Option, raw: Any, source: str) -> Any:
    items = raw if isinstance(raw, list) else [raw]
    try:
        converted = [o.type(str(x)) for x in items]
    except (ValueError, TypeError) as exc:
        raise OptionError(f"{o.cli} ({source}): invalid value {raw!r}: {exc}") from None
    return converted if o.multiple else converted[0]


def resolve(config: pytest.Config) -> Settings:
    """Command line > environment > ini > default, each value validated."""
    settings = Settings()
    for o in OPTIONS:
        raw, source = config.getoption(o.dest), o.cli
        if raw is None and os.environ.get(o.env) not in (None, ""):
            env = os.environ[o.env]
            raw = [s.strip() for s in env.split(";") if s.strip()] if o.multiple else env  # several: a;b
            source = f"env {o.env}"
        if raw is None or raw == []:
            ini = config.getini(o.dest)
            if ini not in (None, "", []):
                raw, source = ini, f"ini {o.dest}"
        if raw is None or raw == []:  # a default written as text is parsed like a given value (the tolerance)
            default = o.type(o.default) if isinstance(o.default, str) and o.type is not str else o.default
            settings.values[o.name], settings.sources[o.name] = default, "default"
            continue
        settings.values[o.name], settings.sources[o.name] = _convert(o, raw, source), source
    for name, value in PROFILES.get(settings["profile"], {}).items():
        if settings.sources[name] == "default":  # a profile only fills what nobody set
            settings.values[name], settings.sources[name] = value, f"--squeeze-profile {settings['profile']}"
    _check_datasets(settings)
    return settings


def parse_dataset(text: str, data_root: str | None, source: str = "--squeeze-dataset") -> tuple[str, str]:
    try:
        kind, p = parse_dataset_arg(text)
    except DatasetError:
        raise OptionError(f"{source}: {text!r} is not KIND:PATH with KIND one of {', '.join(DATASET_KINDS)}") from None
    if kind == "synthetic" and text.partition(":")[2] == EMBEDDED:
        return kind, EMBEDDED
    if not p.is_absolute() and data_root:
        p = Path(data_root).expanduser() / p
    if not p.exists():
        raise OptionError(f"{source}: dataset root {str(p)!r} does not exist")
    return kind, str(p.resolve())


def _check_datasets(settings: Settings) -> None:
    source = settings.sources["dataset"]
    settings.values["dataset"] = [parse_dataset(d, settings["data-root"], source) for d in settings["dataset"]]
