"""The deadline iterator, Python and C++.

Hand-worked cases pin the semantics (each is worked out in its comment); the
differential test then holds the two implementations to identical output on
random cases, so a change to either that the other lacks fails here.
"""

from __future__ import annotations

import io
import math
import os
import random
import shutil
import subprocess
import sysconfig
import time
from pathlib import Path

import pytest

import capability
from pytest_slamsqueeze.run.deadline import (
    POLICIES,
    DeadlineIterator,
    Delivery,
    VirtualClock,
    simulate,
)
from pytest_slamsqueeze.run.deadline_sim import format_sim_output, run_sim, sim_main

NATIVE = Path(__file__).resolve().parents[1] / "native"
CXXFLAGS = ["-O2", "-std=c++17", "-Wall", "-Wextra", "-Wpedantic", "-ffp-contract=off"]  # as native/Makefile


def virtual(n: int, rate: float, capacity: int = 2, policy: str = "drop_oldest", warmup: int = 0,
            start: float = 0.0, **kw) -> tuple[DeadlineIterator, VirtualClock]:
    clock = VirtualClock(start)
    it = DeadlineIterator(n, rate, capacity, policy, warmup, clock=clock, sleep=clock.sleep,
                          sleep_until=clock.sleep_until, **kw)
    return it, clock


def run(it: DeadlineIterator, clock: VirtualClock, work: list[float]) -> list[Delivery]:
    out = []
    for k, d in enumerate(it):
        out.append(d)
        clock.advance(work[k] if k < len(work) else 0.0)
    return out


# ------------------------------------------------------------ hand-worked cases

def test_drop_oldest_hand_worked():
    # 10 Hz, capacity 2, 6 frames arriving at 0, .1, .2, .3, .4, .5.
    # t=0     request: clock starts; frame 0 arrives, is handed over. Work 0.35.
    # t=0.35  request: 1 (.1) and 2 (.2) fill the buffer; 3 (.3) finds it full
    #         and pushes out the oldest, 1 (drop time .3). Hand over 2.
    # t=0.35  hand over 3.  t=0.35: buffer empty, 4 is awaited: hand-off 0.4.
    # t=0.4   buffer empty, 5 awaited: hand-off 0.5.  t=0.5: end of stream.
    it, clock = virtual(6, 10.0, 2, "drop_oldest")
    got = run(it, clock, [0.35])
    assert [d.index for d in got] == [0, 2, 3, 4, 5]
    assert it.dropped == [(1, 1 / 10, 3 / 10)]
    assert [d.request for d in got] == [0.0, 0.35, 0.35, 0.35, 0.4]
    assert [d.handoff for d in got] == [0.0, 0.35, 0.35, 0.4, 0.5]
    assert [d.arrival for d in got] == [0.0, 2 / 10, 3 / 10, 4 / 10, 5 / 10]
    assert [e.next_request for e in it.log] == [0.35, 0.35, 0.35, 0.4, 0.5]
    assert [(e.index, e.arrival, e.handoff, e.request) for e in it.log] == [
        (d.index, d.arrival, d.handoff, d.request) for d in got]
    assert it.start_time == 0.0
    assert it.frame_loss == pytest.approx(1 / 6)
    assert simulate(10.0, 2, "drop_oldest", 0, 6, [0.35]) == ([0, 2, 3, 4, 5], [1])


def test_drop_newest_hand_worked():
    # The same run with drop_newest: at t=0.35 the buffer holds 1 and 2 and
    # the arriving 3 is the one discarded (at .3); 1 and 2 are handed over at
    # 0.35, then 4 and 5 are awaited as before.
    it, clock = virtual(6, 10.0, 2, "drop_newest")
    got = run(it, clock, [0.35])
    assert [d.index for d in got] == [0, 1, 2, 4, 5]
    assert it.dropped == [(3, 3 / 10, 3 / 10)]
    assert [d.handoff for d in got] == [0.0, 0.35, 0.35, 0.4, 0.5]


def test_warmup_hand_worked():
    # 10 Hz, capacity 2, warmup 2, 6 frames; work 1.0, 0.5, 0.25, then 0.
    # t=0 and t=1.0: warmup frames 0 and 1, handed over at once (no arrival).
    # t=1.5: first request after warmup, the clock starts; frame i arrives at
    #        1.5 + (i-2)/10: 2 at 1.5 (handed over now), 3 at 1.6, 4 at 1.7, 5 at 1.8.
    # t=1.75: 3 and 4 are buffered, 3 handed over; then 4; then 5 awaited (1.8).
    it, clock = virtual(6, 10.0, 2, "drop_oldest", warmup=2)
    got = run(it, clock, [1.0, 0.5, 0.25])
    assert [d.index for d in got] == [0, 1, 2, 3, 4, 5]
    assert it.dropped == []
    assert it.start_time == 1.5
    assert [d.arrival for d in got[:2]] == [None, None]
    assert [d.handoff for d in got] == [0.0, 1.0, 1.5, 1.75, 1.75, 1.5 + 3 / 10]
    assert it.arrival(0) is None and it.arrival(4) == 1.5 + 2 / 10
    # Without warmup the same work loses 1, 2, 3: at t=1.0 frames 1..5 have all
    # arrived into a 2-frame buffer, leaving 4 and 5.
    assert simulate(10.0, 2, "drop_oldest", 0, 6, [1.0, 0.5, 0.25]) == ([0, 4, 5], [1, 2, 3])


def test_warmup_frames_are_never_dropped_even_when_the_selection_is_all_warmup():
    # Warmup 5 over 3 frames: each is handed over on request, whatever the
    # stalls between them, and no camera clock ever starts.
    it, clock = virtual(3, 10.0, 1, "drop_newest", warmup=5)
    got = run(it, clock, [9.0, 9.0])
    assert [(d.index, d.arrival, d.handoff) for d in got] == [(0, None, 0.0), (1, None, 9.0), (2, None, 18.0)]
    assert it.dropped == [] and it.start_time is None


@pytest.mark.parametrize("policy, delivered, dropped", [
    # 4 Hz (exactly representable times), capacity 1, 5 frames at 0, .25, .5, .75, 1.0;
    # work 0.5 per frame. At t=0.5 frame 1 (.25) is buffered and frame 2
    # arrives exactly at the request: a tie counts as arrived, so it meets the
    # full buffer. drop_oldest keeps 2 (drops 1), drop_newest keeps 1 (drops 2).
    # At t=1.0 the same happens with 3 and 4; the request at 1.5 ends the stream.
    ("drop_oldest", [0, 2, 4], [1, 3]),
    ("drop_newest", [0, 1, 3], [2, 4]),
])
def test_ties_with_capacity_one(policy, delivered, dropped):
    it, clock = virtual(5, 4.0, 1, policy)
    got = run(it, clock, [0.5, 0.5, 0.5])
    assert [d.index for d in got] == delivered
    assert [j for j, _, _ in it.dropped] == dropped
    assert [t for _, _, t in it.dropped] == [0.5, 1.0]  # the overflowing arrival, on the tie
    assert [d.handoff for d in got] == [0.0, 0.5, 1.0]  # never waited


def test_tie_hands_over_without_waiting():
    # Work of exactly one period (0.25 s at 4 Hz): each request lands on its
    # frame's arrival, so every frame is handed over at the request, none lost.
    it, clock = virtual(4, 4.0, 1)
    got = run(it, clock, [0.25] * 4)
    assert [d.index for d in got] == [0, 1, 2, 3]
    assert all(d.arrival == d.request == d.handoff for d in got)
    assert it.dropped == []


def test_empty_buffer_waits_for_the_next_arrival():
    # A system needing no time at 4 Hz, clock reading 100 at the first
    # request: each later request finds the buffer empty and waits; the
    # hand-off is the arrival and the virtual clock has slept exactly there.
    it, clock = virtual(3, 4.0, 2, start=100.0)
    got = run(it, clock, [])
    assert [(d.request, d.handoff) for d in got] == [(100.0, 100.0), (100.0, 100.25), (100.25, 100.5)]
    assert clock.now == 100.5 and it.start_time == 100.0


def test_relative_sleep_alone_still_reaches_the_arrival():
    # Without sleep_until the iterator loops on sleep(dt) until the clock
    # reads at least the arrival, however the clock rounds.
    clock = VirtualClock(0.1)
    it = DeadlineIterator(8, 3.0, clock=clock, sleep=clock.sleep)
    got = list(it)
    assert [d.index for d in got] == list(range(8))
    assert all(d.handoff >= d.arrival for d in got)
    assert [d.handoff for d in got] == pytest.approx([0.1 + i / 3 for i in range(8)], abs=1e-12)


def test_end_of_stream():
    # After the last frame, requests return None (and keep doing so); the
    # first of them is the last frame's next_request.
    it, clock = virtual(2, 10.0)
    assert it.next().index == 0
    clock.advance(0.05)
    assert it.next().index == 1  # awaited: hand-off 0.1
    clock.advance(0.3)
    assert it.next() is None and it.done
    clock.advance(1.0)
    assert it.next() is None
    assert [e.next_request for e in it.log] == [0.05, 0.4]
    assert list(it) == []
    empty, _ = virtual(0, 10.0)
    assert empty.next() is None and empty.log == [] and empty.frame_loss == 0.0


def test_every_frame_is_delivered_or_dropped_exactly_once():
    it, clock = virtual(200, 30.0, 3, "drop_oldest", warmup=4)
    rng = random.Random(7)
    for _ in it:
        clock.advance(rng.choice([0.0, 0.02, 0.1, 0.3]))
    delivered = [e.index for e in it.log]
    dropped = [j for j, _, _ in it.dropped]
    assert sorted(delivered + dropped) == list(range(200))
    assert delivered == sorted(delivered) and dropped == sorted(dropped)
    assert dropped and all(j >= 4 for j in dropped)
    assert all(e.next_request >= e.handoff >= e.request for e in it.log)
    assert all(t >= a for _, a, t in it.dropped)


def test_callbacks_stream_events_in_order():
    events: list[tuple] = []
    it, clock = virtual(6, 10.0, 2, "drop_oldest",
                        on_drop=lambda i, a, t: events.append(("drop", i, a, t)),
                        on_deliver=lambda d: events.append(("deliver", d.index, d.handoff)))
    run(it, clock, [0.35])
    assert events == [("deliver", 0, 0.0), ("drop", 1, 0.1, 0.3), ("deliver", 2, 0.35),
                      ("deliver", 3, 0.35), ("deliver", 4, 0.4), ("deliver", 5, 0.5)]


@pytest.mark.parametrize("kwargs, message", [
    (dict(rate_hz=0.0), "rate_hz"),
    (dict(rate_hz=-5.0), "rate_hz"),
    (dict(rate_hz=math.inf), "rate_hz"),
    (dict(rate_hz=math.nan), "rate_hz"),
    (dict(rate_hz="fast"), "rate_hz"),
    (dict(capacity=0), "capacity"),
    (dict(capacity=1.5), "capacity"),
    (dict(capacity=True), "capacity"),
    (dict(policy="drop_random"), "policy"),
    (dict(warmup=-1), "warmup"),
    (dict(n_frames=-1), "n_frames"),
    (dict(n_frames=3.0), "n_frames"),
])
def test_invalid_arguments(kwargs, message):
    args = dict(n_frames=10, rate_hz=20.0) | kwargs
    with pytest.raises(ValueError, match=message):
        DeadlineIterator(**args)


def test_simulate_rejects_bad_processing_times():
    with pytest.raises(ValueError, match=r"processing_times\[1\]"):
        simulate(10.0, 2, "drop_oldest", 0, 5, [0.1, -0.1])
    with pytest.raises(ValueError, match=r"processing_times\[0\]"):
        simulate(10.0, 2, "drop_oldest", 0, 5, [math.inf])


# ------------------------------------------------------------------ real clock

def test_real_clock_slow_consumer_loses_frames():
    # 200 Hz for 60 frames (0.3 s of camera); the consumer sleeps 12 ms per
    # frame, so it can take at most ~0.3/0.012 + capacity + 1 = 28 frames and
    # must drop at least 32 -- a loaded machine only makes it slower.
    it = DeadlineIterator(60, 200.0, capacity=2, policy="drop_oldest")
    for _ in it:
        time.sleep(0.012)
    assert len(it.dropped) >= 20
    assert len(it.log) + len(it.dropped) == 60
    for e in it.log:
        assert e.arrival is not None and e.handoff >= e.arrival and e.handoff >= e.request
        assert e.next_request is not None and e.next_request >= e.handoff + 0.011  # (float slack)
    assert it.start_time is not None and it.log[0].handoff >= it.start_time


def test_real_clock_fast_consumer_waits_for_the_camera():
    # A consumer that needs no time cannot outrun the camera: 20 frames at
    # 200 Hz take at least 19 periods, and each is handed over no earlier than
    # it arrives.
    t0 = time.monotonic()
    got = list(DeadlineIterator(20, 200.0))
    assert time.monotonic() - t0 >= 19 / 200
    assert all(d.handoff >= d.arrival for d in got)


# ---------------------------------------------------------------- deadline-sim

def test_sim_main_in_process(capsys):
    out = io.StringIO()
    assert sim_main([], stdin=io.BytesIO(b"10 2 drop_oldest 0 6\n0.35\n"), stdout=out) == 0
    assert out.getvalue() == "delivered 0 2 3 4 5\ndropped 1\n"
    out = io.StringIO()
    assert sim_main([], stdin=io.BytesIO(b"4 1 drop_newest 0 0\n"), stdout=out) == 0
    assert out.getvalue() == "delivered\ndropped\n"
    assert sim_main(["--bogus"], stdin=io.BytesIO(b"")) == 2
    assert "unknown argument" in capsys.readouterr().err


def test_sim_missing_processing_times_count_as_zero():
    # "10 1 drop_oldest 0 4" with no times: the system never works, so it
    # waits for every frame and loses none.
    assert run_sim(b"10 1 drop_oldest 0 4\n") == "delivered 0 1 2 3\ndropped\n"
    assert run_sim(b"10 1 drop_oldest 0 4\n0\n0\n0\n0\n0\n0\n") == "delivered 0 1 2 3\ndropped\n"


MALFORMED = [
    (b"", 1, "missing header"),
    (b"\n\n", 1, "missing header"),
    (b"20 2 drop_oldest 0\n", 1, "expected 'RATE CAPACITY POLICY WARMUP FRAMES'"),
    (b"0 2 drop_oldest 0 5\n", 1, "RATE"),
    (b"inf 2 drop_oldest 0 5\n", 1, "RATE"),
    (b"1e999 2 drop_oldest 0 5\n", 1, "RATE"),
    (b"2_0 2 drop_oldest 0 5\n", 1, "RATE"),
    (b"20 0 drop_oldest 0 5\n", 1, "CAPACITY"),
    (b"20 1.5 drop_oldest 0 5\n", 1, "CAPACITY"),
    (b"20 2 drop_random 0 5\n", 1, "POLICY"),
    (b"20 2 drop_oldest -1 5\n", 1, "WARMUP"),
    (b"20 2 drop_oldest 0 99999999999999999999\n", 1, "FRAMES"),
    (b"20 2 drop_oldest 0 5\n0.1\n\nabc\n", 4, "processing time"),
    (b"20 2 drop_oldest 0 5\n0.1\n-0.5\n", 3, "processing time"),
    (b"20 2 drop_oldest 0 5\nnan\n", 2, "processing time"),
    (b"20 2 drop_oldest 0 5\n0.1 0.2\n", 2, "expected one processing time"),
]


def _run_cli(args: list[str], data: bytes) -> subprocess.CompletedProcess:
    return subprocess.run(args, input=data, capture_output=True, timeout=60)


def _slamsqueeze() -> list[str]:
    script = Path(sysconfig.get_path("scripts")) / "slamsqueeze"
    found = str(script) if script.exists() else shutil.which("slamsqueeze")
    if not found:
        pytest.fail("the slamsqueeze console script is not installed (pip install -e .)")
    return [found]


@pytest.mark.parametrize("data, line, what", MALFORMED)
def test_sim_malformed_input_names_the_line(data, line, what, native_build, capsys):
    out = io.StringIO()
    assert sim_main([], stdin=io.BytesIO(data), stdout=out) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"deadline-sim: line {line}: ") and what in err and out.getvalue() == ""
    cpp = _run_cli([str(native_build / "deadline_sim")], data)
    assert cpp.returncode == 2 and cpp.stdout == b""
    assert cpp.stderr.decode() == err  # the twins agree on errors too


def test_slamsqueeze_deadline_sim_command(native_build):
    # The installed console script, end to end, against the C++ binary.
    cases = [
        b"10 2 drop_oldest 0 6\n0.35\n",
        b"10 2 drop_newest 0 6\n0.35\n",
        b"10 2 drop_oldest 2 6\n1.0\n0.5\n0.25\n",
        b"20 2 drop_oldest 0 500\n" + b"0.07\n" * 500,
        b"4 1 drop_newest 0 0\n",
    ]
    expected = ["delivered 0 2 3 4 5\ndropped 1\n", "delivered 0 1 2 4 5\ndropped 3\n",
                "delivered 0 1 2 3 4 5\ndropped\n", None, "delivered\ndropped\n"]
    for data, want in zip(cases, expected):
        py = _run_cli([*_slamsqueeze(), "deadline-sim"], data)
        cpp = _run_cli([str(native_build / "deadline_sim")], data)
        assert py.returncode == 0 and cpp.returncode == 0, (py.stderr, cpp.stderr)
        assert py.stdout.decode() == cpp.stdout.decode()
        lines = py.stdout.decode().splitlines()
        assert len(lines) == 2 and lines[0].split()[0] == "delivered" and lines[1].split()[0] == "dropped"
        if want is not None:
            assert py.stdout.decode() == want
    # 20 Hz camera, 70 ms per frame: roughly 1 frame in 1.4 lost.
    big = _run_cli([*_slamsqueeze(), "deadline-sim"], cases[3]).stdout.decode().splitlines()
    assert 100 < len(big[1].split()) - 1 < 200


# ------------------------------------------------------------------------ C++

def _find_cxx() -> str | None:
    for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@pytest.fixture(scope="session")
def native_build(tmp_path_factory) -> Path:
    """The C++ programs, built with the system compiler into a temp dir (never the repo)."""
    cxx = _find_cxx()
    if cxx is None:
        capability.skip("cxx", "no C++ compiler found (set CXX, or install g++) to build native/")
    build = tmp_path_factory.mktemp("native_build")
    if shutil.which("make"):
        cmd = [["make", "-s", "-C", str(NATIVE), f"BUILD={build}", f"CXX={cxx}", "-j2", "deadline"]]
    else:  # the Makefile's rule, by hand
        cmd = [[cxx, *CXXFLAGS, "-o", str(build / p), str(NATIVE / f"{p}.cpp")]
               for p in ("deadline_sim", "bench_deadline", "test_deadline")]
    for c in cmd:
        r = subprocess.run(c, capture_output=True, text=True, timeout=300, env=os.environ | {"CXXFLAGS": "-O2"})
        assert r.returncode == 0, f"building native/ failed:\n{r.stdout}\n{r.stderr}"
    return build


def test_cpp_self_test(native_build):
    r = subprocess.run([str(native_build / "test_deadline")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("ok: ")


def _random_case(rng: random.Random) -> tuple[str, tuple]:
    """One random sim input: rates, work and stalls chosen so ties and drops both occur."""
    kind = rng.random()
    if kind < 0.3:
        rate = float(rng.choice([1, 2, 4, 5, 8, 10, 16, 20, 25, 32, 40, 50, 64, 100]))
    elif kind < 0.5:
        rate = float(rng.randint(1, 100))
    else:
        rate = rng.uniform(1.0, 100.0)
    capacity, policy = rng.randint(1, 5), rng.choice(POLICIES)
    warmup, frames = rng.randint(0, 5), rng.randint(0, 300)
    period = 1.0 / rate
    p_zero, p_exact, p_stall = rng.random(), rng.random(), rng.random() * 0.1
    times = []
    for _ in range(rng.randint(0, frames + 5)):
        r = rng.random() * (1.0 + p_zero + p_exact + p_stall)
        if r < p_zero:
            times.append(0.0)
        elif r < p_zero + p_exact:
            k = rng.randint(1, 4)
            times.append(k / rate if rng.random() < 0.5 else k * period)  # exact multiples: ties
        elif r < p_zero + p_exact + p_stall:
            times.append(rng.uniform(5.0, 40.0) * period)  # a stall: many drops at once
        else:
            times.append(rng.uniform(0.0, 3.0) * period)
    header = f"{rate!r} {capacity} {policy} {warmup} {frames}"
    text = "\n".join([header, *map(repr, times)]) + "\n"
    return text, (rate, capacity, policy, warmup, frames, times)


def test_python_and_cpp_agree_on_random_cases(native_build):
    seed = int(os.environ.get("SLAMSQUEEZE_DEADLINE_SEED", "20240601"))
    rng = random.Random(seed)
    cases = [_random_case(rng) for _ in range(1200)]
    batch = "".join(text for text, _ in cases).encode()

    cpp = subprocess.run([str(native_build / "deadline_sim"), "--batch"], input=batch,
                         capture_output=True, timeout=120)
    assert cpp.returncode == 0, cpp.stderr.decode()
    cpp_out = cpp.stdout.decode().splitlines(keepends=True)
    assert len(cpp_out) == 2 * len(cases)

    py_cli = subprocess.run([*_slamsqueeze(), "deadline-sim", "--batch"], input=batch,
                            capture_output=True, timeout=120)
    assert py_cli.returncode == 0, py_cli.stderr.decode()
    assert py_cli.stdout == cpp.stdout

    mismatches, drops, ties = [], {p: 0 for p in POLICIES}, 0
    for k, (text, (rate, capacity, policy, warmup, frames, times)) in enumerate(cases):
        it, clock = virtual(frames, rate, capacity, policy, warmup)
        delivered = []
        for j, d in enumerate(it):
            delivered.append(d.index)
            ties += d.index > warmup and d.arrival == d.request  # not the clock-start frame
            clock.advance(times[j] if j < len(times) else 0.0)
        py = format_sim_output(delivered, [i for i, _, _ in it.dropped])
        assert sorted(delivered + [i for i, _, _ in it.dropped]) == list(range(frames))
        drops[policy] += len(it.dropped)
        if py != cpp_out[2 * k] + cpp_out[2 * k + 1]:
            mismatches.append(f"case {k} (seed {seed}):\n{text[:200]}")
    assert not mismatches, f"{len(mismatches)} cases differ; first:\n{mismatches[0]}"
    # The cases must exercise what they are meant to: drops under both
    # policies and requests landing exactly on an arrival.
    assert min(drops.values()) > 1000 and ties > 100, (drops, ties)
