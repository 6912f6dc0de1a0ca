"""SLAMSQUEEZE_REQUIRE: a skip for a capability the machine installed is a failure; every other skip stays one.

Each test runs a small session with a copy of tests/conftest.py (its hooks, as
``pytest tests`` has them) and SLAMSQUEEZE_REQUIRE set as CI or a user sets it.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

import capability

pytest_plugins = ["pytester"]
TESTS = Path(__file__).resolve().parent

TAGGED = """
import pytest
import capability

@pytest.fixture
def built():
    capability.skip("okvis2", "OKVIS2 is not built: run slamsqueeze build okvis2")

def test_in_the_body():
    capability.skip("okvis2", "OKVIS2 is not built: run slamsqueeze build okvis2")

def test_in_a_fixture(built):
    pass

@pytest.mark.skipif(True, reason=capability.reason("stress-ng", "stress-ng is not installed"))
def test_by_a_mark():
    pass

def test_runs():
    pass
"""

MODULE_LEVEL = """
import capability

capability.importorskip("xdist", "no_such_module_slamsqueeze", "pytest-xdist is not installed")

def test_never_collected():
    pass
"""

UNTAGGED = """
import pytest

pytest.importorskip("no_such_module_slamsqueeze")

def test_never_collected():
    pass
"""

UNTAGGED_IN_TESTS = """
import pytest

def test_no_gpu():
    pytest.skip("no GPU on this host")

@pytest.mark.skipif(True, reason="the shared recordings are not here")
def test_no_recordings():
    pass

def test_saturated():
    pytest.skip("needs nothing: the host is saturated by other processes")  # looks like a tag, names none
"""


@pytest.fixture
def session(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch):
    """``run(require, **files)``: a session of ``files`` under tests/conftest.py with SLAMSQUEEZE_REQUIRE=require."""
    monkeypatch.syspath_prepend(str(TESTS))
    pytester.makeconftest((TESTS / "conftest.py").read_text())

    def run(require: str | None, **files: str) -> pytest.RunResult:
        if require is None:
            monkeypatch.delenv(capability.ENV, raising=False)
        else:
            monkeypatch.setenv(capability.ENV, require)
        pytester.makepyfile(**{name: textwrap.dedent(body) for name, body in files.items()})
        return pytester.runpytest("-p", "no:slamsqueeze", "-p", "no:cacheprovider", "-rs",
                                  "-W", "ignore::pytest.PytestAssertRewriteWarning")

    return run


def summary(result: pytest.RunResult) -> set[str]:
    """The lines of the session's "skips by capability" section, one per capability."""
    lines = result.outlines[next(i for i, line in enumerate(result.outlines) if "skips by capability" in line) + 1:]
    return set(lines[:len(capability.CAPABILITIES)])


def test_a_tagged_skip_fails_where_its_capability_is_required(session) -> None:
    result = session("okvis2,stress-ng", test_tagged=TAGGED)
    # the body's skip fails the test; the fixture's and the mark's are errors in setup
    result.assert_outcomes(passed=1, failed=1, errors=2)
    result.stdout.fnmatch_lines([
        "*SLAMSQUEEZE_REQUIRE names okvis2, but: OKVIS2 is not built: run slamsqueeze build okvis2*",
        "*SLAMSQUEEZE_REQUIRE names stress-ng, but: stress-ng is not installed*",
    ])
    assert summary(result) >= {"okvis2: 0 skipped, 2 failed for it (required)",
                               "stress-ng: 0 skipped, 1 failed for it (required)", "evo: 0 skipped"}
    assert result.ret == pytest.ExitCode.TESTS_FAILED


def test_a_tagged_skip_stays_a_skip_where_its_capability_is_not_required(session) -> None:
    result = session("cgroups", test_tagged=TAGGED)  # okvis2 and stress-ng are not named
    result.assert_outcomes(passed=1, skipped=3)
    result.stdout.fnmatch_lines(["*SKIPPED*needs okvis2: OKVIS2 is not built*"])
    assert summary(result) >= {"okvis2: 2 skipped", "stress-ng: 1 skipped", "cgroups: 0 skipped (required)"}
    assert "SLAMSQUEEZE_REQUIRE names" not in result.stdout.str()
    assert result.ret == pytest.ExitCode.OK


def test_nothing_is_required_without_the_variable(session) -> None:
    result = session(None, test_tagged=TAGGED)
    result.assert_outcomes(passed=1, skipped=3)
    result.stdout.fnmatch_lines([f"*skips by capability ({capability.ENV}=nothing)*"])


def test_a_module_level_importorskip_of_a_required_capability_fails_collection(session) -> None:
    result = session("xdist", test_module=MODULE_LEVEL)
    result.assert_outcomes(errors=1)
    result.stdout.fnmatch_lines(["*ERROR collecting test_module.py*",
                                 "*SLAMSQUEEZE_REQUIRE names xdist, but: pytest-xdist is not installed*"])
    assert result.ret == pytest.ExitCode.INTERRUPTED  # a collection error stops the session


def test_a_module_level_importorskip_not_required_skips_the_module(session) -> None:
    result = session("okvis2", test_module=MODULE_LEVEL)
    result.assert_outcomes(skipped=1)
    assert "xdist: 1 module skipped" in summary(result)
    assert result.ret == pytest.ExitCode.NO_TESTS_COLLECTED


def test_untagged_skips_stay_skips_even_where_all_is_required(session) -> None:
    result = session("all", test_module=UNTAGGED, test_env=UNTAGGED_IN_TESTS)
    result.assert_outcomes(skipped=4)
    assert "SLAMSQUEEZE_REQUIRE names" not in result.stdout.str()
    assert "okvis2: 0 skipped (required)" in summary(result)


def test_an_unknown_name_is_a_usage_error(session) -> None:
    result = session("okvis2,okvis3", test_tagged=TAGGED)
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines([f"*{capability.ENV} names unknown capability okvis3; known: cgroups, stress-ng*"])


def test_required_names_and_tags() -> None:
    assert capability.required("all") == frozenset(capability.CAPABILITIES)
    assert capability.required(" okvis2 , podman,") == {"okvis2", "podman"}
    assert capability.required("") == frozenset()
    with pytest.raises(pytest.UsageError, match="unknown capabilities gpu, okvis3"):
        capability.required("okvis3,gpu,cgroups")
    assert capability.reason("evo", "no evo") == "needs evo: no evo"
    assert capability.tagged("Skipped: needs evo: no evo") == ("evo", "no evo")
    assert capability.tagged("needs nothing: the host is saturated") is None
    with pytest.raises(ValueError, match="unknown capability 'okvis3'"):
        capability.reason("okvis3", "a typo in a test is caught where it is written")
