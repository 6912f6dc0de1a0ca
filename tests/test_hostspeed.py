"""The host-speed probe: a host that runs slower than it did earlier in the session marks the run.

The quiet-host check sees others' CPU time and steal, not a host whose core
got slower (a busy hyperthread sibling, a lower clock). A slower core does the
probe's fixed work in more time, which is what more work on the same core
shows too: the tests make the host "slower" by lengthening the probe's loop.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from pytest_slamsqueeze.run import hostspeed
from pytest_slamsqueeze.run.hostspeed import HostSpeed

sys.path.insert(0, str(Path(__file__).parent))
from fakes import fake_tum  # noqa: E402
from test_faults import FRAMES, execute, spec_for  # noqa: E402


def test_the_probe_times_its_work():
    short, long = hostspeed.probe_ms(5_000), hostspeed.probe_ms(50_000)
    assert 0 < short < long, (short, long)


def test_a_run_is_judged_against_the_sessions_fastest_probe():
    speed = HostSpeed(max_ratio=1.5)
    speed.best_ms = 2.0
    record, warning = speed.judge(2.2, 2.4)
    assert warning is None and record == {"probe_ms": [2.2, 2.4], "best_ms": 2.0, "ratio": 1.15}
    record, warning = speed.judge(3.5, 3.7)
    assert record["ratio"] == 1.8 and warning.startswith("host not quiet: a fixed CPU probe took 1.80x the session's")
    assert "(3.60 against 2.00 ms; threshold 1.5x)" in warning
    assert HostSpeed(max_ratio=0).judge(30.0, 30.0)[1] is None  # 0: off, the figures are still recorded
    first = HostSpeed()
    assert first.judge(4.0, 5.0)[0]["best_ms"] == 4.0  # the first run: its own faster probe is the reference


def test_a_host_slower_than_earlier_in_the_session_marks_the_run_and_says_so(session, tmp_path, monkeypatch):
    tum = fake_tum(tmp_path / "rgbd_dataset_freiburg1_fake", frames=FRAMES)
    speed = HostSpeed(max_ratio=1.5)
    fast = execute(session, spec_for(tmp_path / "fast", tum), tum, speed=speed)
    assert fast.outcome == "succeeded" and fast.telemetry["host_speed"]["best_ms"] == pytest.approx(speed.best_ms, abs=1e-3)
    best = speed.best_ms
    monkeypatch.setattr(hostspeed, "ITERATIONS", hostspeed.ITERATIONS * 4)  # a core at a quarter of its speed
    slow = execute(session, spec_for(tmp_path / "slow", tum), tum, speed=speed)
    record = slow.telemetry["host_speed"]
    assert slow.outcome == "succeeded" and speed.best_ms == best and record["ratio"] > 1.5, record
    assert [w for w in slow.warnings if w.startswith("host not quiet: a fixed CPU probe took")], slow.warnings
    summary = (tmp_path / "slow" / "summary.json").read_text()
    assert '"host_speed"' in summary and "a fixed CPU probe took" in summary
