"""Files that readers in other processes may open at any moment: written whole or not at all.

A JSON file (a run's status, a workload's report, a baseline) is written to
``<name>.part`` beside it and renamed over it, so a reader sees the old
content or the new, never half of either; a ``.part`` left behind marks a
writer that died mid-write.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def write_json_atomic(path: str | os.PathLike[str], data: Any, *, indent: int = 2, sort_keys: bool = True,
                      default: Callable[[Any], Any] | None = None) -> Path:
    return write_text_atomic(path, json.dumps(data, indent=indent, sort_keys=sort_keys, default=default))
