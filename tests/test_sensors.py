"""Rows as the paper has them: ``sensor="paper"``, ``--squeeze-sensors`` and explicit marker modes."""

from __future__ import annotations

import pytest

from pytest_slamsqueeze.run.adapter import SystemAdapter, paper_sensors
from pytest_slamsqueeze.surface import options
from pytest_slamsqueeze.surface.matrix import sensors_for

pytest_plugins = ["pytester"]


def test_paper_rows_of_orbslam3_are_stereo_and_stereo_inertial():
    assert sensors_for("orbslam3", ["paper"], None, "synthetic") == ["stereo", "stereo-inertial"]
    assert sensors_for("orbslam3", ["paper"], None, "euroc") == ["stereo", "stereo-inertial"]
    assert sensors_for("orbslam3", ["paper"], None, "tum") == [None]  # the kind's default: RGB-D


def test_a_system_without_paper_rows_runs_stereo_inertial_when_it_has_it():
    class Vio(SystemAdapter):
        sensors = ("stereo", "stereo-inertial")

    class Mono(SystemAdapter):
        sensors = ("mono",)

    assert paper_sensors(Vio) == ("stereo-inertial",)
    assert paper_sensors(Mono) == ("mono",)


def test_option_replaces_paper_and_default_modes_but_not_explicit_ones():
    assert sensors_for("orbslam3", ["paper"], ["stereo"], "synthetic") == ["stereo"]
    assert sensors_for("orbslam3", [None], ["mono", "stereo"], "synthetic") == ["mono", "stereo"]
    assert sensors_for("orbslam3", ["rgbd"], ["stereo"], "tum") == ["rgbd"]
    assert sensors_for("orbslam3", [None], None, "synthetic") == [None]
    assert sensors_for("no_such:Thing", ["paper"], None, "synthetic") == [None]  # skips later, saying why


def test_sensors_option_is_checked():
    assert options._sensors("stereo, stereo-inertial") == ["stereo", "stereo-inertial"]
    with pytest.raises(ValueError, match="sideways"):
        options._sensors("stereo,sideways")


def test_suites_collect_both_orbslam3_rows(pytester):
    from pathlib import Path

    suite = Path(__file__).resolve().parents[1] / "suites" / "e1_cpu.py"
    result = pytester.runpytest_subprocess(str(suite), "--collect-only", "-q")
    result.stdout.fnmatch_lines(["*test_e1[[]orbslam3-stereo-synthetic-cpu0.5[]]",
                                 "*test_e1[[]orbslam3-stereo-inertial-synthetic-cpu0.5[]]"])
    only = pytester.runpytest_subprocess(str(suite), "--collect-only", "-q", "--squeeze-sensors", "stereo-inertial")
    assert "orbslam3-stereo-synthetic" not in only.stdout.str()


def test_paper_profile_fills_what_nobody_set(pytester):
    pytester.makepyfile(test_p='''
        def test_p(squeeze_session):
            s = squeeze_session.settings
            print("SETTINGS", s["frames"], s["capacity"], s["policy"], s["warmup"], s["repeats"],
                  s.sources["repeats"], s.sources["frames"])
    ''')
    result = pytester.runpytest_subprocess("-s", "--squeeze-profile", "paper", "--squeeze-repeats", "1")
    result.stdout.fnmatch_lines(["*profile paper;*",
                                 "*SETTINGS 500 2 drop_oldest 0 1 --squeeze-repeats --squeeze-profile paper"])
    bad = pytester.runpytest_subprocess("--squeeze-profile", "fast")
    bad.stderr.fnmatch_lines(["*--squeeze-profile*must be one of paper*"])
