"""Fuzzing the parsers with hypothesis: never a traceback from deep inside, always a message naming
the file and line (or the field, or the option) that is wrong."""

from __future__ import annotations

import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest

import capability

hypothesis = capability.importorskip("hypothesis", "hypothesis", "hypothesis (test dependency) is not installed")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from pytest_slamsqueeze.core.trajectory import TrajectoryFormatError, read_euroc_csv, read_kitti, read_tum  # noqa: E402

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers().map(str),
                   st.sampled_from(["", "x", "1e", "--1", "nan", "inf", "0x10", "1,5", "١"]))
LINE = st.lists(NUMBER, min_size=0, max_size=14).flatmap(
    lambda parts: st.sampled_from([" ", ",", "\t"]).map(lambda sep: sep.join(parts)))
TEXT = st.one_of(st.lists(LINE, max_size=8).map("\n".join), st.text(max_size=200))


@contextmanager
def _folder(prefix: str) -> Iterator[Path]:
    """A folder per example, removed after it (hypothesis runs hundreds: tmp_path would keep them all)."""
    with tempfile.TemporaryDirectory(prefix=prefix) as name:
        yield Path(name)


@FUZZ
@given(TEXT, st.sampled_from(["tum", "euroc", "kitti"]))
def test_trajectory_files_fail_naming_file_and_line(text, fmt):
    reader = {"tum": read_tum, "euroc": read_euroc_csv, "kitti": read_kitti}[fmt]
    with _folder("fuzz-") as folder:
        path = folder / f"traj.{fmt}"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            reader(path)
        except TrajectoryFormatError as exc:
            assert str(path) in str(exc), exc


SCENARIO = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-5, 1000), st.floats(allow_nan=False, width=32),
              st.sampled_from(["30%", "half", "stop", "pause", "", "cpu", "1e3", "150"])),
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.sampled_from(["name", "phases", "caps", "cpu", "memory_mb",
                                                             "until_frame", "duration_s", "workloads", "kind",
                                                             "workers", "on_exit", "disk_read_mbps", "x"]),
                                            inner, max_size=5)),
    max_leaves=12)


@FUZZ
@given(st.one_of(SCENARIO.map(lambda d: __import__("yaml").safe_dump(d)), st.text(max_size=200)))
def test_scenario_files_fail_naming_file_line_and_field(text):
    from pytest_slamsqueeze.constraints.scenario import ScenarioError, loads

    try:
        loads(text, source="fuzz.yaml")
    except ScenarioError as exc:
        assert "fuzz.yaml" in str(exc), exc


@FUZZ
@given(st.lists(st.one_of(LINE, st.text(max_size=40)), max_size=6))
def test_tum_index_fails_naming_the_list_and_line(lines):
    from pytest_slamsqueeze.datasets import DatasetError, open_dataset

    with _folder("fuzz-tum-") as root:
        (root / "rgb").mkdir()
        (root / "depth").mkdir()
        (root / "rgb.txt").write_text("\n".join(lines), errors="surrogatepass")
        (root / "depth.txt").write_text("1.0 depth/1.png\n")
        try:
            open_dataset("tum", root).frames
        except DatasetError as exc:
            assert str(root) in str(exc) or "rgb.txt" in str(exc), exc


@FUZZ
@given(st.sampled_from(["repeats", "rate", "capacity", "policy", "warmup", "timeout", "tolerance", "save",
                        "stall-timeout", "quiet-cores", "slow-host", "telemetry-interval", "first-frame"]),
       st.text(max_size=30))
def test_option_strings_fail_naming_the_option(name, raw):
    from pytest_slamsqueeze.surface.options import OPTIONS, OptionError, _convert

    option = next(o for o in OPTIONS if o.name == name)
    try:
        _convert(option, raw, option.cli)
    except OptionError as exc:
        assert option.cli in str(exc), exc
