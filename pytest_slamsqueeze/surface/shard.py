"""``--squeeze-shard K/N``: a deterministic share of a session's cells, for several machines or CI jobs.

The unit is a test item that runs cells (one with ``squeeze_point``,
``slam_run`` or ``slam_runner``): an item's repeats, and under
``--squeeze-variant`` both A/B sides, run inside it, so sharding by item keeps
them together. Items are balanced by their expected time, greedy
longest-processing-time first: sorted by (expected time, descending; node id),
each goes to the shard with the least time so far (the lowest K on a tie).

The expected time is ``repeats x frames / rate`` (x2 with two variants), taken
only from what the command line and the markers say: ``repeats=``/
``--squeeze-repeats``, ``frames=``/``--squeeze-frames`` (else 500, the
paper's selection and the embedded sequence's length), ``rate=``/
``--squeeze-rate`` (else the kind's nominal rate). The dataset itself is never
opened for this: a machine that lacks the recording, or has not rendered the
embedded sequence yet, must split the session exactly as one that has it.
A cell without the deadline counts as a deadline one (its speed is unknown
until it runs). The split is done after ``-k``/``-m`` and before xdist
distributes anything (every worker computes the same one), so the same command
line gives the same shards on every machine.

Items that run no cell (plain tests) run in shard 1 only, so the shards'
union is the session exactly once. The paper's findings are judged by
``slamsqueeze merge`` on the merged folder, not per shard. The shard's record,
``shard.json`` in its results folder, names K, N, the host label, the items it
ran and every item the split considered (their order orders the merged JUnit).
"""

from __future__ import annotations

import re
from fractions import Fraction
from typing import Any

FILE = "shard.json"
NOMINAL_FRAMES = 500
NOMINAL_RATE_HZ = {"euroc": 20, "tum": 30, "kitti": 10, "synthetic": 20}
CELL_FIXTURES = ("squeeze_point", "slam_run", "slam_runner")


def parse(text: str) -> tuple[int, int]:
    """``K/N`` with 1 <= K <= N."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m:
        raise ValueError("expected K/N (this machine's share K of N shards, 1 <= K <= N), e.g. 2/3")
    k, n = int(m.group(1)), int(m.group(2))
    if not 1 <= k <= n:
        raise ValueError(f"K must lie between 1 and N, got {k}/{n}")
    return k, n


def runs_cells(item: Any) -> bool:
    return any(f in getattr(item, "fixturenames", ()) for f in CELL_FIXTURES)


def expected_s(item: Any, settings: Any, sides: int = 1) -> Fraction:
    """Camera time the item's cell is expected to take, from the command line and the markers only."""
    callspec = getattr(item, "callspec", None)
    point = callspec.params.get("squeeze_point") if callspec is not None else None

    def setting(name: str) -> Any:
        value = point.override(name.replace("-", "_"), None) if point is not None else None
        return settings[name] if value is None else value

    repeats = int(setting("repeats") or 1)
    frames = int(setting("frames") or NOMINAL_FRAMES)
    kind = point.dataset[0] if point is not None else "synthetic"
    rate = setting("rate") or NOMINAL_RATE_HZ.get(kind, 20)
    return Fraction(repeats * frames * sides) / Fraction(str(rate))


def assign(weights: list[Fraction], n: int) -> tuple[list[int], list[Fraction]]:
    """Greedy LPT over ``weights`` (already in a deterministic order: ties keep it); returns each weight's
    shard (0-based) and every shard's load."""
    loads = [Fraction(0)] * n
    out = [0] * len(weights)
    for i in sorted(range(len(weights)), key=lambda i: (-weights[i], i)):
        k = min(range(n), key=lambda j: (loads[j], j))
        out[i] = k
        loads[k] += weights[i]
    return out, loads


def split(items: list[Any], settings: Any, k: int, n: int, sides: int = 1
          ) -> tuple[list[Any], list[Any], dict[str, Any]]:
    """(kept, deselected, record) of shard ``k`` of ``n``; see the module's docstring."""
    cell_items = sorted((it for it in items if runs_cells(it)), key=lambda it: it.nodeid)
    weights = [expected_s(it, settings, sides) for it in cell_items]
    shards, loads = assign(weights, n)
    mine = {id(it) for it, s in zip(cell_items, shards) if s == k - 1}
    kept = [it for it in items if (id(it) in mine if runs_cells(it) else k == 1)]
    kept_ids = {id(it) for it in kept}
    dropped = [it for it in items if id(it) not in kept_ids]
    weight_of = {it.nodeid: float(w) for it, w in zip(cell_items, weights)}
    record = {
        "shard": k, "of": n, "sides": sides,
        "items": [it.nodeid for it in kept],
        "expected_s": {it.nodeid: weight_of[it.nodeid] for it in kept if it.nodeid in weight_of},
        "loads_s": [float(x) for x in loads],
        "collected": [it.nodeid for it in items],
        "plain_items": "shard 1",
    }
    return kept, dropped, record
