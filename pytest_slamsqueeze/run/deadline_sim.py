"""``slamsqueeze deadline-sim``: the deadline iterator on a virtual clock, fed processing times on stdin.

The C++ twin (native/) reads and writes the same text, so both are checked against one another
case by case.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import BinaryIO, TextIO

from pytest_slamsqueeze.core.spec import POLICIES
from pytest_slamsqueeze.run.deadline import simulate

_FLOAT = re.compile(rb"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_INT = re.compile(rb"[0-9]+")
_INT_MAX = 2**63 - 1  # the C++ twin parses into int64
HEADER = "RATE CAPACITY POLICY WARMUP FRAMES"
USAGE = f"""usage: slamsqueeze deadline-sim [--batch]

Simulates the deadline iterator on a virtual clock.
stdin: a line '{HEADER}' (e.g. '20 2 drop_oldest 0 500'), then one
processing time in seconds per line: the k-th is how long the system works on
the k-th delivered frame before its next request (missing ones count as 0).
stdout: 'delivered I0 I1 ...' and 'dropped J0 J1 ...'.
--batch: any number of cases, each starting at its header line; two output
lines per case. Malformed input: a message naming the line, exit code 2."""


class SimInputError(ValueError):
    def __init__(self, line: int, message: str) -> None:
        super().__init__(f"line {line}: {message}")
        self.line = line


@dataclass
class SimCase:
    rate: float
    capacity: int
    policy: str
    warmup: int
    n_frames: int
    processing: list[float]


def _show(tok: bytes) -> str:
    return tok.decode("utf-8", errors="replace")


def _parse_int(tok: bytes, name: str, minimum: int, line: int) -> int:
    if _INT.fullmatch(tok):
        n = int(tok)
        if minimum <= n <= _INT_MAX:
            return n
    raise SimInputError(line, f"{name} must be an integer >= {minimum}, got '{_show(tok)}'")


def _parse_header(fields: list[bytes], line: int) -> SimCase:
    if len(fields) != 5:
        raise SimInputError(line, f"expected '{HEADER}', got {len(fields)} fields")
    rate_tok, cap_tok, policy_tok, warmup_tok, frames_tok = fields
    rate = float(rate_tok) if _FLOAT.fullmatch(rate_tok) else math.nan
    if not (rate > 0.0 and math.isfinite(rate)):
        raise SimInputError(line, f"RATE must be a finite number > 0, got '{_show(rate_tok)}'")
    capacity = _parse_int(cap_tok, "CAPACITY", 1, line)
    policy = _show(policy_tok)
    if policy not in POLICIES:
        raise SimInputError(line, f"POLICY must be drop_oldest or drop_newest, got '{policy}'")
    warmup = _parse_int(warmup_tok, "WARMUP", 0, line)
    n_frames = _parse_int(frames_tok, "FRAMES", 0, line)
    return SimCase(rate, capacity, policy, warmup, n_frames, [])


def parse_sim_input(data: bytes, batch: bool = False) -> list[SimCase]:
    """Parse deadline-sim input; the grammar matches the C++ twin's byte for byte.

    Blank lines are ignored; fields are split on ASCII whitespace, numbers are
    plain decimals (no 'inf', no '1_000'), so both parsers accept the same text.
    """
    cases: list[SimCase] = []
    for number, raw in enumerate(data.split(b"\n"), start=1):
        fields = raw.split()
        if not fields:
            continue
        if not cases or (batch and len(fields) != 1):
            cases.append(_parse_header(fields, number))
            continue
        if len(fields) != 1:
            raise SimInputError(number, f"expected one processing time in seconds, got {len(fields)} fields")
        tok = fields[0]
        p = float(tok) if _FLOAT.fullmatch(tok) else math.nan
        if not (p >= 0.0 and math.isfinite(p)):
            raise SimInputError(number, f"processing time must be a finite number >= 0, got '{_show(tok)}'")
        cases[-1].processing.append(p)
    if not cases and not batch:
        raise SimInputError(1, f"missing header '{HEADER}'")
    return cases


def format_sim_output(delivered: Sequence[int], dropped: Sequence[int]) -> str:
    return "".join(
        (" ".join(["delivered", *map(str, delivered)]), "\n", " ".join(["dropped", *map(str, dropped)]), "\n")
    )


def run_sim(data: bytes, batch: bool = False) -> str:
    """deadline-sim's whole job without the process around it (tests call it in-process)."""
    out = []
    for case in parse_sim_input(data, batch):
        delivered, dropped = simulate(case.rate, case.capacity, case.policy, case.warmup, case.n_frames, case.processing)
        out.append(format_sim_output(delivered, dropped))
    return "".join(out)


def sim_main(argv: list[str], stdin: BinaryIO | None = None, stdout: TextIO | None = None) -> int:
    """``slamsqueeze deadline-sim [--batch]``: see USAGE."""
    if any(a in ("-h", "--help") for a in argv):
        print(USAGE)
        return 0
    unknown = [a for a in argv if a != "--batch"]
    if unknown:
        print(f"deadline-sim: unknown argument {unknown[0]!r}\n\n{USAGE}", file=sys.stderr)
        return 2
    data = (stdin if stdin is not None else sys.stdin.buffer).read()
    try:
        text = run_sim(data, batch="--batch" in argv)
    except SimInputError as e:
        print(f"deadline-sim: {e}", file=sys.stderr)
        return 2
    (stdout if stdout is not None else sys.stdout).write(text)
    return 0
