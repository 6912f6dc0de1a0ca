"""Device profiles (constraints/devices.py) and this host's calibration (run/calibration.py).

The profiles' ini lines and their errors, the cap arithmetic (cores x speed, a column's caps in device units,
the device as a ceiling), a real calibration (7-Zip's single-thread benchmark, one short run), and real sessions
of the trivial Python system in which a device cell stands next to the plain cell with the caps it stands for.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import capability
from pytest_slamsqueeze.constraints import devices
from pytest_slamsqueeze.constraints.devices import Device, DeviceError, DeviceProfile
from pytest_slamsqueeze.constraints.scenario import loads
from pytest_slamsqueeze.run import calibration

TESTS = Path(__file__).resolve().parent
SOURCE = "/proj/pytest.ini: squeeze_devices"


def test_every_built_in_profile_says_where_its_figure_is_from_and_the_e5_ones_are_the_papers_budgets():
    known = devices.registry()
    assert {"jetson-orin-nano", "raspberry-pi-5", "laptop-4c", "e5-desktop", "e5-embedded"} <= set(known)
    for profile in known.values():
        assert profile.source and profile.assumes and profile.frames in devices.FRAMES
        assert (profile.rating is None) != (profile.speed is None)
    assert known["raspberry-pi-5"].rating == 3306 and "results/8-NK.txt" in known["raspberry-pi-5"].source
    desktop = devices.resolve(known["e5-desktop"])  # a fixed speed: no calibration
    embedded = devices.resolve(known["e5-embedded"])
    assert desktop.caps() == {"cpu": 8.0, "memory_mb": 16384.0, "gpu_memory_mb": 8192.0}
    assert embedded.caps() == {"cpu": 6.0, "memory_mb": 4096.0, "gpu_memory_mb": 4096.0}
    assert desktop.calibration is None and desktop.record()["speed_from"] == "profile"


def test_the_cpu_cap_is_cores_times_speed_and_a_columns_caps_are_in_device_units():
    board = DeviceProfile("board", cores=4, memory_mb=8192, rating=2000, source="test")
    device = Device(board, speed=0.52)
    assert device.cpu == 2.08
    assert devices.caps_on(device, {}) == {"cpu": 2.08, "memory_mb": 8192.0}
    assert devices.caps_on(device, {"cpu": 1})["cpu"] == 0.52  # one device core
    assert devices.caps_on(device, {"cpu": 6})["cpu"] == 2.08  # no more than the device has
    assert devices.caps_on(device, {"memory_mb": 16384})["memory_mb"] == 8192.0  # the device is a ceiling
    assert devices.caps_on(device, {"memory_mb": 2048})["memory_mb"] == 2048.0
    assert devices.caps_on(device, {"disk_read_mbps": 20})["disk_read_mbps"] == 20.0  # not the device's business
    assert devices.caps_on(Device(board, speed=0.001), {"cpu": 1})["cpu"] == 0.01  # the quota's step
    # a scenario's every phase, E6-like: the squeeze phase is half a device core, the others the whole device
    e6 = loads("phases:\n  - {name: clean, until_frame: 30%}\n  - {name: squeeze, until_frame: 50%, caps: {cpu: 0.5}}"
               "\n  - {name: released}\n", "e6.yaml")
    on = devices.apply(e6, device)
    assert [p.caps["cpu"] for p in on.phases] == [2.08, 0.26, 2.08]
    assert [p.until_share for p in on.phases] == [0.3, 0.5, None]
    assert on.device["name"] == "board" and on.device["caps"]["cpu"] == 2.08
    assert on.device["column"] == {} and on.device["applied"]["cpu"] == 2.08  # the first phase: the whole device
    one = devices.apply(loads("phases:\n  - {name: run, caps: {cpu: 1}}\n", "one.yaml"), device)
    assert one.device["applied"] == {"cpu": 0.52, "memory_mb": 8192.0}
    assert "board: 1 cores (the device's 4) x 0.52 " in one.device["note"] and "= CPU cap 0.52 host cores" in \
        one.device["note"]
    assert e6.phases[1].caps == {"cpu": 0.5}  # the original is left as it was


def test_the_speed_is_the_devices_rating_over_this_hosts(tmp_path, monkeypatch):
    board = DeviceProfile("board", cores=6, rating=2153, source="sbc-bench results/4vy7.txt")
    cal = calibration.Calibration(rating=4306.0, ratings=[4300.0, 4306.0, 4400.0], version="26.02",
                                  measured_at="2026-12-21T21:00:00Z")
    device = devices.resolve(board, cal)
    assert device.speed == 0.5 and device.cpu == 3.0
    record = device.record()
    assert record["calibration"]["rating"] == 4306.0 and record["speed_from"] == "calibration"
    assert "2153 on the device / 4306 here (median of 3, 7-Zip 26.02, 2026-12-21)" in record["note"]
    assert "= CPU cap 3 host cores" in record["note"]

    # where 7-Zip cannot run, the device is unavailable (its cells skip, saying why); a fixed speed still resolves
    from pytest_slamsqueeze.surface.device_points import Resolver

    monkeypatch.setattr(calibration, "PROGRAMS", ("no-such-7z",))
    resolver = Resolver({"board": board, **devices.BUILTIN}, tmp_path)
    down = resolver("board")
    assert down.unavailable == ("device board: this host's calibration failed: no 7-Zip program (no-such-7z) on "
                                f"PATH: {calibration.INSTALL_HINT}")
    assert "board: 6 cores x 1 (not calibrated: device board" in down.record()["note"]
    assert resolver("e5-desktop").unavailable is None and list((tmp_path / "calibration").glob("*.json")) == []


def test_ini_lines_become_profiles_and_a_bad_field_is_named():
    known = devices.registry([
        'my-board: cores=4 memory_mb=4096 rating=2100 source="sbc-bench results/4vy7.txt" frames=camera',
        "pi5-4gb: like=raspberry-pi-5 memory_mb=4096",
        "guess: cores=2 speed=0.4 source='a datasheet, no measurement' estimate=true",
    ], SOURCE)
    mine = known["my-board"]
    assert (mine.cores, mine.memory_mb, mine.rating, mine.frames) == (4, 4096, 2100, "camera")
    assert mine.source == "sbc-bench results/4vy7.txt" and mine.origin == SOURCE
    assert known["pi5-4gb"].rating == 3306 and known["pi5-4gb"].memory_mb == 4096 and known["pi5-4gb"].cores == 4
    assert known["guess"].estimate and not known["guess"].calibrated
    bad = {
        "b: cores=four rating=1 source=x": "device 'b': field 'cores': expected a number > 0, got 'four'",
        "b: cores=2 colour=red": "device 'b': field 'colour': unknown",
        "b: memory_mb=2048 speed=1 source=x": "device 'b': field 'cores': missing",
        "b: cores=2 rating=1000": "device 'b': field 'source': missing",
        "b: cores=2 rating=1000 speed=0.5 source=x": "fields 'rating' and 'speed': expected exactly one",
        "b: cores=2 speed=1 source=x frames=video": "field 'frames': expected one of replay, camera, got 'video'",
        "b: cores=2 speed=1 source=x gpu_sm_pct=150": "field 'gpu_sm_pct': expected a number > 0 and at most 100",
        "b: cores=2 speed=1 source=x gpu_memory_mb=0.5": "field 'gpu_memory_mb': expected a number > 0 (whole MB)",
        "b: like=nokia-3310": "field 'like': no profile 'nokia-3310'",
        "Big Board: cores=2": "expected 'NAME: field=value ...'",
    }
    for line, message in bad.items():
        with pytest.raises(DeviceError) as caught:
            devices.registry([line], SOURCE)
        assert str(caught.value).startswith(SOURCE) and message in str(caught.value), (line, str(caught.value))


def _session(folder: Path, *args: str, ini: str = "") -> subprocess.CompletedProcess:
    (folder / "pytest.ini").write_text("[pytest]\n" + ini)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(folder)]))
    env.pop("PYTEST_ADDOPTS", None)
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "-rfs", "--squeeze-cache",
           str(folder / "cache"), "--squeeze-quiet-cores", "100", "--squeeze-quiet-steal", "100",
           "--squeeze-slow-host", "0", "--squeeze-plots", "none", "--squeeze-findings", "off", *args]
    return subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True, timeout=300)


def test_a_bad_profile_in_the_ini_file_fails_the_session_naming_the_file_the_profile_and_the_field(tmp_path):
    (tmp_path / "test_x.py").write_text("def test_x():\n    pass\n")
    done = _session(tmp_path, "test_x.py", ini="squeeze_devices =\n    my-board: cores=4 memory_mb=lots speed=1 source=x\n")
    assert done.returncode == 4, done.stdout + done.stderr
    assert f"{tmp_path / 'pytest.ini'}: squeeze_devices: device 'my-board': field 'memory_mb': expected a number " \
           f"> 0 (MB), got 'lots'" in done.stderr, done.stderr
    unknown = _session(tmp_path, "test_x.py", "--squeeze-device", "nokia-3310")
    assert unknown.returncode == 4 and "no device profile 'nokia-3310'; known: e5-desktop, e5-embedded" in unknown.stderr


def _seven_zip() -> str:
    program = calibration.find_program()
    if program is None:
        capability.skip("7zip", f"no 7-Zip program on PATH: {calibration.INSTALL_HINT}")
    return program


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> calibration.Calibration:
    """One real calibration run (a session's own is the median of three), shared by the tests that need one."""
    _seven_zip()
    return calibration.calibrate(tmp_path_factory.mktemp("calibration"), tries=1)


def test_a_real_calibration_runs_7zips_single_thread_benchmark_and_is_cached_per_host(calibrated):
    first = calibrated
    assert first.rating > 100 and first.ratings == [first.rating] and not first.cached
    assert first.command[1:] == ["b", "-mmt1", "-md22"] and first.version and first.measured_at
    (usage,) = first.usage_pct
    assert 0 < usage <= 105 and first.wall_ratings[0] <= first.rating * 1.05  # R/U: the rating per CPU time got
    stored = json.loads(Path(first.path).read_text())
    cache = Path(first.path).parent.parent
    assert Path(first.path).name == f"{calibration.host_key()}-md22.json" and stored["rating"] == first.rating
    again = calibration.calibrate(cache)  # a session's: three runs, unless this host's is cached
    assert again.cached and again.rating == first.rating and again.measured_at == first.measured_at


CELLS = '''
import pytest

@pytest.mark.slam(system="trivial_system:TrivialPrepared")
@pytest.mark.squeeze(cpu=1, experiment="DEV")
def test_plain(slam_run):
    pass

@pytest.mark.slam(system="trivial_system:TrivialPrepared")
@pytest.mark.squeeze(device="half-host", experiment="DEV")
def test_device(slam_run):
    pass
'''


def test_a_device_cell_stands_next_to_the_plain_cell_with_the_caps_it_stands_for(tmp_path, calibrated):
    """``half-host``: 2 cores rated at half this host's calibrated rating, so the whole device is one host core:
    the plain 1-core cell's cap. With ``--squeeze-device`` the plain cell's 1 core is one device core: 0.5."""
    from pytest_slamsqueeze.datasets.synthetic import render

    from pytest_slamsqueeze.constraints import cgroups as cg

    try:
        cg.detect()
    except cg.CgroupUnavailable as exc:
        capability.skip("cgroups", str(exc))
    cal = calibrated
    cache = tmp_path / "cache" / "calibration"
    cache.mkdir(parents=True)
    shutil.copy(cal.path, cache / Path(cal.path).name)  # this host's calibration, where a session finds it
    render(tmp_path / "seq", frames=10, width=64, height=48, rate_hz=20.0, seed=3)
    (tmp_path / "test_cells.py").write_text(textwrap.dedent(CELLS))
    ini = (f"squeeze_devices =\n    half-host: cores=2 rating={cal.rating / 2:.6f} "
           'source="this test: half of this host\'s own rating" memory_mb=512\n'
           "    half-host-cam: like=half-host frames=camera\n")
    common = ("test_cells.py", "--squeeze-dataset", f"synthetic:{tmp_path / 'seq'}", "--squeeze-repeats", "1")
    done = _session(tmp_path, *common, "--squeeze-results", str(tmp_path / "plain"), ini=ini)
    assert done.returncode == 0, done.stdout + done.stderr
    cells = {c["key"]: c for c in map(json.loads, (p.read_text() for p in (tmp_path / "plain" / "cells").glob("*.json")))}
    plain = cells["trivial-stereo-synthetic-cpu1"]
    device = cells["trivial-stereo-synthetic-half-host-deadline"]
    assert plain["labels"]["caps"] == {"cpu": 1.0} and "device" not in plain["labels"]
    assert device["labels"]["caps"] == {"cpu": 1.0, "memory_mb": 512.0}
    record = device["labels"]["device"]
    assert record["speed"] == 0.5 and record["calibration"]["rating"] == cal.rating and record["calibration"]["cached"]
    assert device["labels"]["frames"] == plain["labels"]["frames"] == "replay"
    for cell in (plain, device):
        assert cell["run_results"][0]["outcome"] == "succeeded"
        assert cell["run_results"][0]["caps"]["cpu"] == 1.0  # the run's own caps
    assert f"device of half-host: half-host: 2 cores x 0.5 (7-Zip 1-thread rating {cal.rating / 2:g} on the device" \
           in done.stdout
    table = (tmp_path / "plain" / "tables" / "DEV-synthetic_seq.csv").read_text()
    assert table.splitlines()[0].endswith(",system_ms,load_ms,frames,device") and ",half-host\n" in table
    # the whole session on the device: the plain cell's 1 core is one device core, half a host core; a camera
    # profile's frames are decoded before the clock
    on = _session(tmp_path, *common, "-k", "plain", "--squeeze-device", "half-host-cam", "--squeeze-results",
                  str(tmp_path / "on"), ini=ini)
    assert on.returncode == 0, on.stdout + on.stderr
    (moved,) = [json.loads(p.read_text()) for p in (tmp_path / "on" / "cells").glob("*.json")]
    assert moved["key"] == "trivial-stereo-synthetic-half-host-cam-cpu1"
    assert moved["labels"]["caps"] == {"cpu": 0.5, "memory_mb": 512.0} and moved["column"] == "cpu1"
    assert moved["labels"]["frames"] == "camera" and moved["labels"]["device"]["frames"] == "camera"
    times = moved["run_results"][0]["frame_time"]
    assert times["frames_from"] == "camera" and times["preloaded_mb"] > 0
    assert "frames camera: every frame was decoded before the clock started" in on.stdout
