"""The deadline iterator: camera frames at a fixed rate through a finite buffer.

A SLAM system that is slower than its camera loses frames between the camera
and itself. Offline benchmarks hide that loss because they hand over every
frame; this iterator reproduces it (SLAMSqueezeBench, "Real-Time Deadlines").

Frame arrivals are computed from the clock whenever the system asks for a
frame, never by a background thread: a throttled or descheduled process still
sees the camera's schedule, and an injected virtual clock makes every run
exactly reproducible. ``native/deadline_iterator.hpp`` implements the same
rules in C++; both do the same double-precision operations in the same order
(an arrival is ``start + (i - warmup) / rate``), so under a virtual clock they
compute the same times and hence the same drop sets, ties included
(``tests/test_deadline.py`` holds them to identical output on random cases).

``slamsqueeze deadline-sim`` (:func:`sim_main`) runs the iterator under a
virtual clock on a processing-time trace read from stdin; its C++ twin is
``native/build/deadline_sim``.
"""

from __future__ import annotations

import math
import operator
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from pytest_slamsqueeze.core.spec import POLICIES

Clock = Callable[[], float]
Sleep = Callable[[float], None]
OnDrop = Callable[[int, float, float], None]


@dataclass(slots=True)
class Delivery:
    """One frame handed to the system.

    ``arrival`` is None for warmup frames, which have no place on the camera's
    schedule. ``request`` is when the system asked; ``handoff - request`` is
    how long it waited for the camera. Not frozen: that would cost a third of
    the iterator's time per frame, and the drop log keeps its own copy.
    """

    index: int
    arrival: float | None
    handoff: float
    request: float


@dataclass(slots=True)
class LogEntry:
    """A delivered frame in the drop log.

    ``next_request`` is when the system asked for the following frame, i.e.
    when it finished with this one; it stays None until that request comes
    (and for the last frame if the system never asks again).
    """

    index: int
    arrival: float | None
    handoff: float
    next_request: float | None = None
    request: float = math.nan


class VirtualClock:
    """A clock that moves only when told to, for simulations and tests.

    Pass ``clock=vc, sleep=vc.sleep, sleep_until=vc.sleep_until``;
    ``sleep_until`` lands exactly on the awaited arrival, which a relative
    ``sleep`` cannot promise in floating point.
    """

    def __init__(self, start: float = 0.0) -> None:
        self.now = float(start)

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        if not seconds >= 0.0:
            raise ValueError(f"cannot sleep a negative or NaN time: {seconds!r}")
        self.now += seconds

    advance = sleep

    def sleep_until(self, t: float) -> None:
        if t > self.now:
            self.now = t


def _as_int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        n = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if n < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {n}")
    return n


def _check(n_frames: object, rate_hz: object, capacity: object, policy: object, warmup: object) -> tuple[int, float, int, str, int]:
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)):
        try:
            rate = float(rate_hz)  # type: ignore[arg-type]  # numpy scalars and the like
        except (TypeError, ValueError):
            raise ValueError(f"rate_hz must be a number > 0, got {rate_hz!r}") from None
    else:
        rate = float(rate_hz)
    if not (rate > 0.0 and math.isfinite(rate)):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
    return (
        _as_int("n_frames", n_frames, 0),
        rate,
        _as_int("capacity", capacity, 1),
        str(policy),
        _as_int("warmup", warmup, 0),
    )


class DeadlineIterator:
    """Hands frames ``0..n_frames-1`` to a system as a camera at ``rate_hz`` would.

    Each :meth:`next` is one request. Warmup frames (the first ``warmup``)
    are handed over at once and never dropped, so one-time initialisation
    costs no frames. The camera clock starts at the first request after
    warmup; frame ``i`` arrives at ``start + (i - warmup) / rate_hz``. At a
    request, every frame that has arrived enters the buffer in index order
    (on a full buffer ``drop_oldest`` discards the oldest buffered frame,
    ``drop_newest`` the arriving one); then the oldest buffered frame is
    handed over, or, with an empty buffer, the next frame once it arrives.

    Drop times are camera times: the arrival of the frame that overflowed the
    buffer, which is when a real camera driver would have discarded a frame.
    """

    def __init__(
        self,
        n_frames: int,
        rate_hz: float,
        capacity: int = 2,
        policy: str = "drop_oldest",
        warmup: int = 0,
        clock: Clock = time.monotonic,
        sleep: Sleep = time.sleep,
        on_drop: OnDrop | None = None,
        on_deliver: Callable[[Delivery], None] | None = None,
        sleep_until: Callable[[float], None] | None = None,
    ) -> None:
        self.n_frames, self.rate_hz, self.capacity, self.policy, self.warmup = _check(
            n_frames, rate_hz, capacity, policy, warmup
        )
        self._clock = clock
        self._sleep = sleep
        self._sleep_until = sleep_until
        self._on_drop = on_drop
        self._on_deliver = on_deliver
        self._drop_oldest = self.policy == "drop_oldest"
        self._buffer: deque[tuple[int, float]] = deque()
        self._next = 0  # the first frame that has neither been buffered nor handed over
        self._last: LogEntry | None = None
        self.log: list[LogEntry] = []
        self.dropped: list[tuple[int, float, float]] = []
        self.start_time: float | None = None  # stays None when every frame is warmup

    def arrival(self, index: int) -> float | None:
        """When frame ``index`` reaches the buffer (None: warmup, or clock not started).

        The expression is the one the C++ iterator uses, so both round alike.
        """
        if index < self.warmup or self.start_time is None:
            return None
        return self.start_time + (index - self.warmup) / self.rate_hz

    @property
    def done(self) -> bool:
        return self._next >= self.n_frames and not self._buffer

    @property
    def frame_loss(self) -> float:
        """Dropped share of the selected frames (the paper's frame loss)."""
        return len(self.dropped) / self.n_frames if self.n_frames else 0.0

    def next(self) -> Delivery | None:
        """One request: the next frame, waiting for the camera if need be; None at the end."""
        now = self._clock()
        last = self._last
        if last is not None and last.next_request is None:
            last.next_request = now
        i = self._next
        if i < self.warmup and i < self.n_frames:
            self._next = i + 1
            return self._deliver(i, None, now, now)
        if i >= self.n_frames and not self._buffer:
            return None
        if self.start_time is None:
            self.start_time = now
        self._admit(now)
        if self._buffer:
            index, arrival = self._buffer.popleft()
            return self._deliver(index, arrival, now, now)
        index = self._next
        arrival = self.start_time + (index - self.warmup) / self.rate_hz
        handoff = self._wait_until(arrival)
        self._next = index + 1
        return self._deliver(index, arrival, now, handoff)

    def __iter__(self) -> Iterator[Delivery]:
        while (delivery := self.next()) is not None:
            yield delivery

    def _admit(self, now: float) -> None:
        """Move every frame that has arrived by ``now`` into the buffer, dropping on overflow."""
        start, warmup, rate, n = self.start_time, self.warmup, self.rate_hz, self.n_frames
        buffer, i = self._buffer, self._next
        assert start is not None
        while i < n:
            arrival = start + (i - warmup) / rate
            if arrival > now:
                break
            if len(buffer) < self.capacity:
                buffer.append((i, arrival))
            elif self._drop_oldest:
                old, old_arrival = buffer.popleft()
                buffer.append((i, arrival))
                self._drop(old, old_arrival, arrival)
            else:
                self._drop(i, arrival, arrival)
            i += 1
        self._next = i

    def _drop(self, index: int, arrival: float, t: float) -> None:
        self.dropped.append((index, arrival, t))
        if self._on_drop is not None:
            self._on_drop(index, arrival, t)

    def _wait_until(self, t: float) -> float:
        """Sleep until the clock reads ``t``; returns the clock then (>= t).

        Loops because a real sleep may wake early relative to another clock.
        """
        if self._sleep_until is not None:
            self._sleep_until(t)
        now = self._clock()
        while now < t:
            self._sleep(t - now)
            now = self._clock()
        return now

    def _deliver(self, index: int, arrival: float | None, request: float, handoff: float) -> Delivery:
        entry = LogEntry(index, arrival, handoff, None, request)
        self.log.append(entry)
        self._last = entry
        delivery = Delivery(index, arrival, handoff, request)
        if self._on_deliver is not None:
            self._on_deliver(delivery)
        return delivery


def simulate(
    rate: float,
    capacity: int,
    policy: str,
    warmup: int,
    n_frames: int,
    processing_times: Sequence[float],
) -> tuple[list[int], list[int]]:
    """Run the iterator on a virtual clock; returns (delivered, dropped) indices in event order.

    The system requests at time 0 and works ``processing_times[k]`` seconds
    on the k-th delivered frame before its next request (0 once they run out).
    """
    for k, p in enumerate(processing_times):
        if not (p >= 0.0 and math.isfinite(p)):
            raise ValueError(f"processing_times[{k}] must be finite and >= 0, got {p!r}")
    clock = VirtualClock(0.0)
    it = DeadlineIterator(
        n_frames, rate, capacity, policy, warmup,
        clock=clock, sleep=clock.sleep, sleep_until=clock.sleep_until,
    )
    delivered: list[int] = []
    times = iter(processing_times)
    while (d := it.next()) is not None:
        delivered.append(d.index)
        clock.now += next(times, 0.0)
    return delivered, [j for j, _, _ in it.dropped]
