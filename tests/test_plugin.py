"""The pytest surface, through pytest itself: options, precedence, markers, matrix ids, skips."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]
sys.path.insert(0, str(Path(__file__).parent))
from fakes import fake_tum  # noqa: E402


@pytest.fixture
def tum_arg(tmp_path_factory, data_dir):
    """The shared TUM recording where it exists; else a tiny fake TUM folder (these tests only collect)."""
    shared = data_dir / "tum" / "rgbd_dataset_freiburg1_rpy"
    root = shared if shared.is_dir() else fake_tum(tmp_path_factory.mktemp("tum") / "rgbd_dataset_freiburg1_fake")
    return f"tum:{root}"


def _write(pytester, body: str, name: str = "test_it.py"):
    return pytester.makepyfile(**{name[:-3]: textwrap.dedent(body)})


def test_help_lists_every_option_with_its_literal_text(pytester):
    """``pytest --help`` shows each --squeeze- option; a help text's own "%" (``ate%=20``) stays literal
    (argparse expands %-formats: a bare one made --help crash)."""
    from pytest_slamsqueeze.surface.options import OPTIONS

    result = pytester.runpytest_subprocess("--help")
    assert result.ret == 0, result.stderr.str()
    text = result.stdout.str()
    assert all(o.cli in text for o in OPTIONS), [o.cli for o in OPTIONS if o.cli not in text]
    assert "relative ate%=20" in " ".join(text.split())


@pytest.mark.parametrize(
    "args, env, needle",
    [
        (["--squeeze-rate", "0"], {}, "--squeeze-rate"),
        (["--squeeze-rate", "fast"], {}, "--squeeze-rate"),
        (["--squeeze-repeats", "0"], {}, "--squeeze-repeats"),
        (["--squeeze-capacity", "-1"], {}, "--squeeze-capacity"),
        (["--squeeze-policy", "drop_middle"], {}, "--squeeze-policy"),
        (["--squeeze-systems", "nosuchslam"], {}, "--squeeze-systems"),
        (["--squeeze-dataset", "tum:/no/such/folder"], {}, "does not exist"),
        (["--squeeze-dataset", "lidar:/tmp"], {}, "--squeeze-dataset"),
        ([], {"SLAMSQUEEZE_REPEATS": "three"}, "env SLAMSQUEEZE_REPEATS"),
        (["--squeeze-tolerance", "ate=-1"], {}, "--squeeze-tolerance"),
        (["--squeeze-stall-timeout", "-1"], {}, "--squeeze-stall-timeout"),
        (["--squeeze-save", "../main"], {}, "--squeeze-save"),
        (["--squeeze-quiet-cores", "many"], {}, "--squeeze-quiet-cores"),
    ],
)
def test_bad_options_stop_the_session_naming_the_option(pytester, monkeypatch, args, env, needle):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    _write(pytester, "def test_nothing():\n    pass\n")
    result = pytester.runpytest_subprocess(*args)
    assert result.ret != 0
    assert needle in result.stderr.str() + result.stdout.str()


def test_bad_markers_fail_collection_naming_what_is_wrong(pytester, tum_arg):
    _write(pytester, """
        import pytest

        @pytest.mark.squeeze(cpu=-1)
        def test_negative(slam_run):
            pass
    """, name="test_negative.py")
    _write(pytester, """
        import pytest

        @pytest.mark.slam(system="nosuchslam")
        def test_unknown(slam_run):
            pass
    """, name="test_unknown.py")
    _write(pytester, """
        import pytest

        @pytest.mark.squeeze(cpus=2)
        def test_typo(slam_run):
            pass
    """, name="test_typo.py")
    _write(pytester, """
        import pytest

        @pytest.mark.squeeze(repeats=0)
        def test_zero(slam_run):
            pass
    """, name="test_overrides.py")
    _write(pytester, """
        import pytest

        @pytest.mark.squeeze(policy="drop_middle")
        def test_policy(slam_run):
            pass
    """, name="test_policy.py")
    result = pytester.runpytest_subprocess("--squeeze-dataset", tum_arg, "--collect-only")
    out = result.stdout.str()
    assert result.ret != 0
    assert "test_overrides.py::test_zero: squeeze marker: repeats=0: must be an integer >= 1" in out
    assert "test_policy.py::test_policy: squeeze marker: policy='drop_middle'" in out
    assert "test_negative.py::test_negative: cap cpu must be a number > 0 (cores), got -1" in out
    assert "unknown SLAM system 'nosuchslam'" in out
    assert "unknown keyword(s) ['cpus']" in out
    assert "Traceback" not in out


def test_matrix_ids_read_like_cells(pytester, tum_arg):
    _write(pytester, """
        import pytest

        @pytest.mark.slam(system="orbslam3")
        @pytest.mark.squeeze(cpu=[1, 0.5], deadline=[True, False])
        def test_cells(slam_run):
            pass
    """)
    result = pytester.runpytest_subprocess("--squeeze-dataset", tum_arg, "--collect-only", "-q")
    ids = {line.split("[", 1)[1].rstrip("]") for line in result.stdout.lines if "::test_cells[" in line}
    assert ids == {"orbslam3-rgbd-tum-cpu1", "orbslam3-rgbd-tum-cpu0.5",
                   "orbslam3-rgbd-tum-no-deadline-cpu1", "orbslam3-rgbd-tum-no-deadline-cpu0.5"}


def test_precedence_marker_over_cli_over_env_over_ini(pytester, monkeypatch, tum_arg):
    pytester.makeini("[pytest]\nsqueeze_repeats = 5\nsqueeze_capacity = 7\nsqueeze_warmup = 3\n")
    monkeypatch.setenv("SLAMSQUEEZE_REPEATS", "4")
    monkeypatch.setenv("SLAMSQUEEZE_CAPACITY", "6")
    _write(pytester, """
        import pytest

        @pytest.mark.slam(system="orbslam3")
        @pytest.mark.squeeze(cpu=1, repeats=2)
        def test_resolved(squeeze_session, squeeze_point):
            s = squeeze_session
            assert s.setting(squeeze_point, "repeats") == 2     # marker beats the command line
            assert s.setting(squeeze_point, "capacity") == 6    # environment beats ini
            assert s.setting(squeeze_point, "warmup") == 3      # ini beats the default
            assert s.settings.sources["repeats"] == "--squeeze-repeats"
    """)
    result = pytester.runpytest_subprocess("--squeeze-dataset", tum_arg, "--squeeze-repeats", "3")
    result.assert_outcomes(passed=1)


def test_missing_system_and_unsupported_sensor_skip_with_the_reason(pytester, tum_arg):
    _write(pytester, """
        from pytest_slamsqueeze.run.adapter import SystemAdapter

        class Absent(SystemAdapter):
            name = "absent"
            sensors = ("rgbd",)

            @classmethod
            def missing(cls):
                return "absent-slam is not installed (pip install absent-slam)"
    """, name="absent_system.py")
    _write(pytester, """
        import pytest

        @pytest.mark.slam(system="absent_system:Absent")
        def test_absent(slam_run):
            pass

        @pytest.mark.slam(system="orbslam3", sensor="stereo")
        def test_no_stereo_in_tum(slam_run):
            pass
    """)
    result = pytester.runpytest_subprocess("--squeeze-dataset", tum_arg, "-rs", "-p", "no:cacheprovider")
    result.assert_outcomes(skipped=2)
    out = result.stdout.str()
    assert "absent-slam is not installed" in out
    assert "has no stereo images" in out


def test_first_frame_past_the_end_fails_before_the_run(pytester, tum_arg, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    _write(pytester, """
        import pytest

        @pytest.mark.slam(system="crashing_system:FaultSystem")
        @pytest.mark.squeeze(repeats=1)
        def test_far(slam_run):
            pass
    """)
    result = pytester.runpytest_subprocess("--squeeze-dataset", tum_arg, "--squeeze-first-frame", "100000",
                                           "-p", "no:cacheprovider")
    result.assert_outcomes(errors=1)  # the slam_run fixture fails: nothing ran
    out = result.stdout.str()
    assert "--squeeze-first-frame / first_frame: " in out and "first frame 100000 is outside 0.." in out
    assert "Traceback" not in out and not list(Path(pytester.path).glob(".slamsqueeze/*/runs/*"))
