"""Interleaved A/B: two variants of the same cells, run alternately in one session.

The merge gate that host drift cannot fool: a branch against main on the
same runner, in the same session, repeat by repeat (A B A B ...), so a host
that slows down half-way slows both sides alike, where a stored baseline
from yesterday's host would read the slowdown as a regression.

``--squeeze-variant NAME[:KEY=VALUE[,KEY=VALUE...]]``, given twice; the first
is the reference (A), the second the candidate (B). Keys:

* ``python=PATH``: the Python runner of another environment (another
  checkout's venv, with its own adapter and system packages installed);
* ``system=module:Class``: another adapter for the same cells;
* ``option.NAME=JSON``: an option laid over what ``prepare`` returned
  (``option.busy_s=0.03``; a value that is not JSON is a string);
* ``env.NAME=VALUE``: an environment variable of the runner.

A variant with no keys is this environment as it is (``--squeeze-variant
main:python=/src/main/.venv/bin/python --squeeze-variant branch``).
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from typing import Any

from pytest_slamsqueeze.run.runtime import PYTHON_RUNNER

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$")


@dataclass(frozen=True)
class Variant:
    name: str
    python: str | None = None
    system: str | None = None
    options: tuple[tuple[str, Any], ...] = ()
    env: tuple[tuple[str, str], ...] = ()

    def runner(self, default: list[str]) -> list[str]:
        """The runner's argv prefix: another interpreter's Python runner, or the system's own runner."""
        if self.python is None:
            return list(default)
        if default:
            raise ValueError(f"variant {self.name!r}: python= applies to the Python runner; this system has "
                             f"its own runner ({default[0]})")
        return [self.python, *PYTHON_RUNNER]

    def apply_options(self, options: dict[str, Any]) -> dict[str, Any]:
        return {**options, **dict(self.options)}

    def describe(self) -> str:
        parts = [f"python={self.python}"] if self.python else []
        parts += [f"system={self.system}"] if self.system else []
        parts += [f"option.{k}={json.dumps(v)}" for k, v in self.options]
        parts += [f"env.{k}={v}" for k, v in self.env]
        return f"{self.name} ({', '.join(parts) or 'this environment'})"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "python": self.python or sys.executable, "system": self.system,
                "options": dict(self.options), "env": dict(self.env)}


def parse(text: str) -> Variant:
    name, _, rest = text.partition(":")
    name = name.strip()
    if not _NAME.match(name):
        raise ValueError(f"{text!r}: a variant starts with its name (letters, digits, '_', '-', '.'), "
                         "then ':KEY=VALUE,...'")
    python = system = None
    options: list[tuple[str, Any]] = []
    env: list[tuple[str, str]] = []
    for part in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, value = part.partition("=")
        if not eq:
            raise ValueError(f"{text!r}: {part!r} is not KEY=VALUE (keys: python, system, option.NAME, env.NAME)")
        if key == "python":
            python = value
        elif key == "system":
            if ":" not in value:
                raise ValueError(f"{text!r}: system= takes module:Class")
            system = value
        elif key.startswith("option.") and len(key) > 7:
            try:
                options.append((key[7:], json.loads(value)))
            except ValueError:
                options.append((key[7:], value))
        elif key.startswith("env.") and len(key) > 4:
            env.append((key[4:], value))
        else:
            raise ValueError(f"{text!r}: unknown key {key!r} (keys: python, system, option.NAME, env.NAME)")
    return Variant(name, python, system, tuple(options), tuple(env))


def parse_pair(texts: list[str]) -> tuple[Variant, Variant] | None:
    """None without variants; else (A, B), or an error unless exactly two with different names."""
    if not texts:
        return None
    variants = [parse(t) for t in texts]
    if len(variants) != 2:
        raise ValueError(f"give exactly two variants (the reference A, then the candidate B); got {len(variants)}")
    if variants[0].name == variants[1].name:
        raise ValueError(f"the two variants share the name {variants[0].name!r}")
    return variants[0], variants[1]
