"""Progress of long one-off work (rendering a sequence, training a vocabulary), to whoever listens.

The work reports ``(task, done, total)``; the pytest surface installs a sink
that draws it in pytest's terminal conventions, the command line one that
prints to stderr. With no sink it costs one function call.
"""

from __future__ import annotations

from typing import Callable

Sink = Callable[[str, int, int], None]
_sink: Sink | None = None


def set_sink(sink: Sink | None) -> Sink | None:
    """Install ``sink`` (None: none); returns the previous one, to restore."""
    global _sink
    previous, _sink = _sink, sink
    return previous


def report(task: str, done: int, total: int) -> None:
    if _sink is not None:
        _sink(task, done, total)
