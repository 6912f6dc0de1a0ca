"""Whether a runner executable waits for the start gate: it says so when asked (``RUNNER --contract``).

The start gate keeps start-up out of the CPU cap, but only a runner that waits
for ``go`` may be spawned uncapped: one built on an older
``native/slamsqueeze_runner.hpp`` would start its clock at once, uncapped. Such
a runner reads ``--contract`` as a spec path and exits non-zero, so it is
capped from its spawn, as before. Each executable is asked once per process
(again when it is rebuilt).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
from typing import Mapping, Sequence

from pytest_slamsqueeze.core.spec import RUNNER_CONTRACT

PROBE_TIMEOUT_S = 10.0


def waits_for_go(argv: Sequence[str], env: Mapping[str, str] | None = None) -> bool:
    """True when ``argv + ['--contract']`` answers with a contract that has the start gate."""
    if not argv:
        return False
    env_items = tuple(sorted((env or {}).items()))
    return _ask(tuple(argv), _version_of(argv[0]), env_items)


def _version_of(program: str) -> tuple[int, int] | None:
    path = shutil.which(program) or program
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


@functools.lru_cache(maxsize=64)
def _ask(argv: tuple[str, ...], version: tuple[int, int] | None, env_items: tuple[tuple[str, str], ...]) -> bool:
    if version is None:
        return False
    try:
        proc = subprocess.run([*argv, "--contract"], capture_output=True, text=True, timeout=PROBE_TIMEOUT_S,
                              stdin=subprocess.DEVNULL, env={**os.environ, **dict(env_items)})
    except (OSError, subprocess.SubprocessError):
        return False
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        return False
    try:
        answer = json.loads(lines[-1])
    except ValueError:
        return False
    if not isinstance(answer, dict) or answer.get("start_gate") is not True:
        return False
    contract = answer.get("runner_contract")
    return isinstance(contract, int) and contract >= RUNNER_CONTRACT
