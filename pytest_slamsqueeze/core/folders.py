"""Results folders that belong to one writer, atomically, across processes, xdist workers and sessions.

``exists()`` then ``mkdir()`` lets two workers pick the same folder; ``mkdir``
alone is atomic: exactly one caller creates a name, the others move on to the
next one. A run folder is further owned through an ``O_EXCL`` file, so a
runner never appends to another runner's files even where the folder was
made beforehand.
"""

from __future__ import annotations

import os
from pathlib import Path

OWNER = ".owner"


def claim_dir(parent: Path, name: str) -> Path:
    """Create and return ``parent/name``, or ``name~2``, ``name~3``... if taken: never one another caller got."""
    parent.mkdir(parents=True, exist_ok=True)
    n = 1
    while True:
        folder = parent / (name if n == 1 else f"{name}~{n}")
        try:
            folder.mkdir()
            return folder
        except FileExistsError:
            n += 1


def claim_run_folder(out: Path) -> str | None:
    """Make ``out`` this runner's own: None when claimed, else why it cannot be."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(out / OWNER, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        try:
            who = (out / OWNER).read_text().strip()
        except OSError:
            who = "?"
        return f"results folder {out} already belongs to another run ({who})"
    with os.fdopen(fd, "w") as fh:
        fh.write(f"pid {os.getpid()}\n")
    return None
