"""Files that readers in other processes may open at any moment: written whole or not at all.

A JSON file (a run's status, a workload's report, a baseline) is written to
``<name>.part`` beside it and renamed over it, so a reader sees the old
content or the new, never half of either; a ``.part`` left behind marks a
writer that died mid-write.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable


def read_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A JSON object from a file, or ``{}`` where the file is missing, half-written or not an object: for
    readers of results folders, where a file another process has not written (yet) means "nothing"."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def write_json_atomic(path: str | os.PathLike[str], data: Any, *, indent: int = 2, sort_keys: bool = True,
                      default: Callable[[Any], Any] | None = None) -> Path:
    return write_text_atomic(path, json.dumps(data, indent=indent, sort_keys=sort_keys, default=default))


def content_file(folder: str | os.PathLike[str], stem: str, text: str, suffix: str) -> Path:
    """``folder/<stem>-<digest of text><suffix>``, written once: a settings file named by what it says.

    Concurrent writers (xdist workers, sessions) use a temporary name of their own and rename it into place;
    they write the same bytes, so whichever rename lands last changes nothing.
    """
    path = Path(folder) / f"{stem}-{hashlib.sha256(text.encode()).hexdigest()[:12]}{suffix}"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".part{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path
