"""Live progress in pytest's terminal conventions.

Per run: the cell, repeat k of n, frames delivered and dropped so far, and
elapsed against expected time. On a terminal a live line is redrawn (pytest's
``rewrite``) and replaced by one line when the run ends; elsewhere (CI logs)
only that one line per finished run is written; under ``-q`` nothing. Long
one-off work (rendering a sequence, training a vocabulary) reports through
``core.progress`` the same way. xdist workers have no terminal: they stay quiet.
"""

from __future__ import annotations

import contextlib
import textwrap
import time
from typing import Any

import pytest

from pytest_slamsqueeze.core import progress as core_progress
from pytest_slamsqueeze.evaluation.results import RunResult

REDRAW_S = 0.25


class LiveProgress:
    def __init__(self, config: pytest.Config) -> None:
        self.config = config
        self._tr: Any = None
        self._run: dict[str, Any] | None = None
        self._last_draw = 0.0
        self._live = False
        self._task: tuple[str, float] | None = None
        self.lines: list[str] = []  # every finished-run line written (tests read them)

    @property
    def tr(self) -> Any:
        if self._tr is None:
            self._tr = self.config.pluginmanager.get_plugin("terminalreporter")
        return self._tr

    @property
    def enabled(self) -> bool:
        return (self.tr is not None and self.config.get_verbosity() >= 0
                and getattr(self.config, "workerinput", None) is None)

    @property
    def tty(self) -> bool:
        return bool(self.enabled and self.tr.isatty())

    # -- runs ----------------------------------------------------------------------
    def begin_run(self, cell: str, repeat: int, repeats: int, selected: int, expected_s: float | None,
                  nodeid: str | None = None) -> None:
        self._run = {"cell": cell, "k": repeat, "n": repeats, "selected": selected, "expected": expected_s,
                     "nodeid": nodeid}
        self._last_draw = 0.0

    def update(self, spec: Any, prog: Any, elapsed_s: float) -> None:
        """The orchestrator's callback: redraw the live line at most every REDRAW_S seconds."""
        if self._run is None or not self.tty:
            return
        now = time.monotonic()
        if now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        self._draw(self.live_text(prog.delivered, prog.dropped, elapsed_s, started=prog.ready is not None))

    def live_text(self, delivered: int, dropped: int, elapsed_s: float, started: bool = True) -> str:
        r = self._run or {}
        expected = f" of ~{r['expected']:.0f} s" if r.get("expected") else ""
        what = (f"{delivered}/{r.get('selected', '?')} frames delivered, {dropped} dropped" if started
                else "starting the system")
        return f"  {r.get('cell')}  run {r.get('k')}/{r.get('n')}  {what}  {elapsed_s:.0f} s{expected}"

    def finish_run(self, result: RunResult) -> None:
        r = self._run or {}
        self._run = None
        if not self.enabled:
            return
        why = textwrap.shorten(result.failure or "", 120, placeholder=" ...")  # cut between words
        outcome = "ok" if result.succeeded else f"failed ({why})"
        line = (f"  {r.get('cell', result.labels.get('cell'))}  run {r.get('k', '?')}/{r.get('n', '?')}  "
                f"{result.delivered}/{result.selected} frames delivered, {result.dropped} dropped, "
                f"{result.wall_s:.1f} s: {outcome}")
        self.lines.append(line)
        self._finish_line(line, r.get("nodeid"))

    # -- one-off tasks ---------------------------------------------------------------
    def task(self, name: str, done: int, total: int) -> None:
        """The ``core.progress`` sink: a live line on a terminal, a line at the start and end elsewhere."""
        if not self.enabled:
            return
        now = time.monotonic()
        if self._task is None or self._task[0] != name:
            self._task = (name, now)
            if not self.tty:
                self._finish_line(f"slamsqueeze: {name}: {total} to do")
        elapsed = now - self._task[1]
        if done >= total:
            self._task = None
            self._finish_line(f"slamsqueeze: {name}: {total}/{total} done in {elapsed:.0f} s")
        elif self.tty and now - self._last_draw >= REDRAW_S:
            self._last_draw = now
            self._draw(f"slamsqueeze: {name}: {done}/{total}, {elapsed:.0f} s")

    def install(self) -> None:
        self._previous = core_progress.set_sink(self.task)

    def uninstall(self) -> None:
        core_progress.set_sink(getattr(self, "_previous", None))

    # -- drawing ------------------------------------------------------------------------
    def _uncaptured(self) -> contextlib.AbstractContextManager[None]:
        """Output capture is on during a test: write past it, as pytest's live logging does."""
        capman = self.config.pluginmanager.get_plugin("capturemanager")
        return capman.global_and_fixture_disabled() if capman is not None else contextlib.nullcontext()

    def _draw(self, text: str) -> None:
        with self._uncaptured():
            self._draw_now(text)

    def _finish_line(self, text: str, nodeid: str | None = None) -> None:
        with self._uncaptured():
            self._finish_now(text, nodeid)

    def _draw_now(self, text: str) -> None:
        tr = self.tr
        if not self._live:
            tr.ensure_newline()  # below pytest's "path ..." line; pytest writes its prefix again after us
            self._live = True
        width = max(getattr(tr._tw, "fullwidth", 80) - 1, 20)
        tr.rewrite(text[:width], erase=True)

    def _finish_now(self, text: str, nodeid: str | None = None) -> None:
        tr = self.tr
        if self._live:
            tr.rewrite(text, erase=True)
            self._live = False
        else:
            tr.ensure_newline()
            tr.write(text)
        if nodeid and self.config.get_verbosity() <= 0 and hasattr(tr, "write_fspath_result"):
            tr.currentfspath = None
            tr.write_fspath_result(nodeid, "")  # a new line with the file's name, for the result's letter
        else:
            tr.write("\n")
            tr.currentfspath = None  # pytest -v writes its location prefix again on the next line
