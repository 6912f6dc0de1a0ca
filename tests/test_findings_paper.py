"""The paper's own tables through the criteria: every finding its numbers support comes out reproduced.

The tables (tests/data/paper_tables.json, transcribed from
../shared/paper/SLAMSqueezeBench.tex) give means over three runs. Each entry
becomes a cell of three runs, deterministic, spread around the entry:

* frame loss by ±0.5 points, ATE and SPE by ±0.0005 m, K by ±1 pose: the
  table's own precision (each run's entry would print as the table's, or one
  unit off), kept inside what the quantity allows (no loss below 0 %, no K
  above the frames selected), so every run mean is the paper's entry;
* the order of the three offsets rotates by a hash of the cell and metric,
  so two cells do not move in lockstep;
* a failed entry (``L / x``) is three failed runs with loss ``L``; ``x``
  alone, three runs that failed before their first frame.

Where a criterion needs a figure the tables do not print (CPU use, GPU busy
share, memory peaks, the E6 phases), the data file gives the paper's text
for it and the value chosen to agree with that text.
"""

from __future__ import annotations

import json
import re
import zlib
from pathlib import Path
from typing import Any

import pytest

from pytest_slamsqueeze.evaluation import findings as fd

DATA = json.loads((Path(__file__).parent / "data" / "paper_tables.json").read_text())
ROWS = {"orbslam3i": ("orbslam3", "stereo-inertial"), "orbslam3": ("orbslam3", "stereo"),
        "okvis2x": ("okvis2", "stereo-inertial"), "cuvslam": ("cuvslam", "stereo")}
ENTRY = re.compile(r"^(?:(?P<loss>[\d.]+)(?:/(?P<ate>[\d.]+)/(?P<spe>[\d.]+) \[(?P<k>\d+)\]| / x))?"
                   r"(?P<x>x)?(?: \((?P<workers>\d+)\))?$")
# the table's precision: loss in points, ATE/SPE in metres, K in poses
TABLE_SPREAD = {"loss": 0.5, "ate": 0.0005, "spe": 0.0005, "k": 1.0}


def system_of(name: str) -> tuple[str, str]:
    return ROWS.get(name, (name, "mono"))


def family(name: str) -> dict[str, Any]:
    return next(f for f in DATA["families"].values() if name in f["rows"])


def parse(entry: str) -> dict[str, Any]:
    m = ENTRY.match(entry.strip())
    assert m, entry
    failed = m["ate"] is None
    return {"failed": failed, "loss": None if m["loss"] is None else float(m["loss"]),
            "ate": None if failed else float(m["ate"]), "spe": None if failed else float(m["spe"]),
            "k": None if failed else int(m["k"]), "workers": m["workers"]}


def spread(uid: str, metric: str, mean: float | None, d: float, low: float, high: float) -> list[float | None]:
    """Three values with the given mean: mean - d, mean, mean + d (d kept inside [low, high]), in an order
    that depends on the cell and the metric."""
    if mean is None:
        return [None] * 3
    d = max(0.0, min(d, mean - low, high - mean))
    offsets = [-d, 0.0, d]
    k = zlib.crc32(f"{uid}/{metric}".encode()) % 3
    return [mean + o for o in offsets[k:] + offsets[:k]]


def failure_text(name: str, experiment: str, caps: dict[str, Any]) -> str:
    if experiment == "E5" and caps:
        return f"out of memory (cap {caps['memory_mb']} MB)"
    if name in DATA["E1"]["text"]["failure"]:
        return DATA["E1"]["text"]["failure"][name]
    return "the paper marks this setting failed"


def make_cell(experiment: str, name: str, column: str, entry: str, *, scale: float = 1.0,
              caps: dict[str, Any] | None = None, telemetry: dict[str, Any] | None = None,
              labels: dict[str, Any] | None = None, run_extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """One cell of three runs around the paper's entry."""
    system, sensor = system_of(name)
    fam, caps, e = family(name), caps or {}, parse(entry)
    key = f"{system}-{sensor}"
    uid = f"{experiment}--{key}--{re.sub(r'[^A-Za-z0-9_.]+', '-', column).strip('-')}"
    frames = fam["frames"]
    s = {m: d * scale for m, d in TABLE_SPREAD.items()}
    loss = spread(uid, "loss", e["loss"], s["loss"], 0.0, 100.0)
    ate = spread(uid, "ate", e["ate"], s["ate"], 0.0, 1e9)
    spe = spread(uid, "spe", e["spe"], s["spe"], 0.0, 1e9)
    k = spread(uid, "k", e["k"], s["k"], 1.0, float(frames))
    runs = []
    for i in range(3):
        run = {"run_id": f"r{i + 1}", "valid": True, "outcome": "failed" if e["failed"] else "succeeded",
               "failure": failure_text(name, experiment, caps) if e["failed"] else None,
               "frame_loss_pct": loss[i], "ate_m": ate[i], "spe_m": spe[i],
               "poses": None if k[i] is None else round(k[i]), "selected": frames,
               "delivered": 0 if e["loss"] is None else round(frames * (1 - loss[i] / 100.0)),
               "telemetry": {"slam": dict(telemetry or {})}}
        run.update(run_extra or {})
        runs.append(run)
    ok = [r for r in runs if r["outcome"] == "succeeded"]

    def mean(key: str, which: list[dict[str, Any]]) -> float | None:
        v = [r[key] for r in which if r[key] is not None]
        return sum(v) / len(v) if v else None

    cpu = (telemetry or {}).get("cpu_mean_cores")
    return {"key": key, "uid": uid, "system": system, "dataset": "paper", "column": column,
            "labels": {"experiment": experiment, "sensor": sensor, "caps": caps, "rate_hz": fam["rate_hz"],
                       "cap_binding": {"cpu": caps["cpu"] < DATA["host"]["cores"]} if "cpu" in caps else {},
                       **(labels or {})},
            "failed": not ok, "frame_loss_pct": mean("frame_loss_pct", runs), "ate_m": mean("ate_m", ok),
            "spe_m": mean("spe_m", ok), "poses": mean("poses", ok), "cpu_mean_cores": cpu, "entry": entry,
            "failures": [r["failure"] for r in runs if r["outcome"] != "succeeded"],
            "runs": [r["run_id"] for r in runs], "run_results": runs}


def e1_cells(scale: float) -> list[dict[str, Any]]:
    """E1; the CPU use of a capped cell (which E2's search matched) is 95 % of the cap, at most the uncapped use."""
    t, cells = DATA["E1"], []
    for name, entries in t["rows"].items():
        cpu = t["text"]["cpu"].get(name, {})
        period_ms, dl_loss = 1000.0 / family(name)["rate_hz"], parse(entries[1])["loss"]
        # a row that loses frames under the deadline is slower than the camera without it (chosen: period/(1-loss))
        ms = period_ms / (1 - dl_loss / 100.0) if dl_loss else 0.6 * period_ms
        for column, c, entry in zip(t["columns"], t["caps"], entries):
            caps = {} if c is None else {"cpu": c}
            if c is None:
                tel = {"cpu_mean_cores": cpu["mean_cores"], "cpu_peak_cores_1s": cpu["peak_cores_1s"]} if cpu else {}
            else:
                tel = {"cpu_mean_cores": min(0.95 * c, cpu.get("mean_cores", 99.0))}
            extra = {"tracking_s": family(name)["frames"] * ms / 1000.0} if column == "no deadline" else {}
            cells.append(make_cell("E1", name, column, entry, scale=scale, caps=caps, telemetry=tel,
                                   labels={"deadline": column != "no deadline"}, run_extra=extra))
    return cells


def e2_cells(scale: float, e1: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """E2; the search matched each workload cell's CPU use to its capped cell's (the paper: "similar")."""
    t, cells = DATA["E2"], []
    by = {(c["key"], c["column"]): c for c in e1}
    for name, entries in t["rows"].items():
        system, sensor = system_of(name)
        for column, entry in zip(t["columns"], entries):
            ref = by[(f"{system}-{sensor}", column)]
            cells.append(make_cell("E2", name, column, entry, scale=scale,
                                   telemetry={"cpu_mean_cores": ref["cpu_mean_cores"]},
                                   labels={"note": parse(entry)["workers"], "e2_reference": ref["uid"]}))
    return cells


def busy_pct(name: str, share: float) -> float:
    """The device's busy share with the system and a workload of ``share`` on it (independent occupancy)."""
    own = DATA["E4"]["text"]["gpu_alone_busy_share"] if name in DATA["gpu_systems"] else 0.0
    return 100.0 * (1 - (1 - own) * (1 - share))


def e3_e4_cells(scale: float) -> list[dict[str, Any]]:
    cells = []
    for name, entries in DATA["E3"]["rows"].items():
        for column, duty, entry in zip(DATA["E3"]["columns"], DATA["E3"]["duty"], entries):
            cells.append(make_cell("E3", name, column, entry, scale=scale,
                                   telemetry={"gpu_util_mean_pct": busy_pct(name, duty)},
                                   run_extra={"workload_info": {"squeezegpu": {"busy_share": duty}}}))
    share = DATA["E4"]["text"]["cotenant_busy_share"]
    for name, (entry,) in DATA["E4"]["rows"].items():
        cells.append(make_cell("E4", name, "beside SAM 3", entry, scale=scale,
                               telemetry={"gpu_util_mean_pct": busy_pct(name, share)}))
    return cells


def e5_cells(scale: float) -> list[dict[str, Any]]:
    t, cells = DATA["E5"], []
    for name, entries in t["rows"].items():
        mem, gmem = t["text"]["peaks_mb"][name]
        for column, budget, entry in zip(t["columns"], t["budgets"], entries):
            tel = {"mem_peak_mb": mem, "gpu_mem_peak_mb": gmem} if budget is None else {}
            cells.append(make_cell("E5", name, column, entry, scale=scale, caps=budget or {}, telemetry=tel,
                                   labels={"gpu_caps": "hami"} if budget else {}))
    return cells


def e6_cells(scale: float) -> list[dict[str, Any]]:
    """E6: the per-run shares the paper's ranges give (in the data file), one cell per ORB-SLAM3 row."""
    t, cells = DATA["E6"], []
    for name, rows in t["rows"].items():
        system, sensor = system_of(name)
        runs = []
        for i in range(3):
            reset = rows["reset"][i]
            clean = rows["clean_received"][i]
            runs.append({
                "run_id": f"r{i + 1}", "valid": True, "outcome": "failed" if reset else "succeeded",
                "failure": "map reset: tracking lost at frame 160 and ORB-SLAM3 started a new map" if reset else None,
                "phases": [
                    {"phase": "clean", "frames": t["phases"]["clean"], "received_pct": clean, "posed_pct": 100.0,
                     "saved_poses": 0 if reset else round(t["phases"]["clean"] * clean / 100)},
                    {"phase": "squeeze", "frames": t["phases"]["squeeze"],
                     "received_pct": rows["squeeze_received"][i], "posed_pct": 50.0},
                    {"phase": "released", "frames": t["phases"]["released"],
                     "received_pct": rows["released_received"][i], "posed_pct": rows["released_posed"][i]}]})
        cells.append({"key": f"{system}-{sensor}", "uid": f"E6--{system}-{sensor}--e6-recovery", "system": system,
                      "dataset": "paper", "column": "e6-recovery",
                      "labels": {"experiment": "E6", "sensor": sensor, "caps": {}, "rate_hz": 20.0},
                      "failed": all(r["outcome"] == "failed" for r in runs), "run_results": runs})
    return cells


def paper_cells(scale: float = 1.0) -> list[dict[str, Any]]:
    e1 = e1_cells(scale)
    return e1 + e2_cells(scale, e1) + e3_e4_cells(scale) + e5_cells(scale) + e6_cells(scale)


PAPER_HOST = fd.Context(host_cores=DATA["host"]["cores"], gpu=True, gpu_systems=tuple(DATA["gpu_systems"]))


def outcomes(scale: float = 1.0) -> dict[str, fd.Outcome]:
    return {o.id: o for o in fd.evaluate(paper_cells(scale), PAPER_HOST)}


def test_the_cells_reproduce_the_papers_entries():
    """The three runs of each cell average to the paper's entry (the spread moves nothing the table shows)."""
    for c in (c for c in paper_cells() if "entry" in c):  # E6's cells are its phases, not an entry
        e = parse(c["entry"])
        if e["loss"] is not None:
            assert c["frame_loss_pct"] == pytest.approx(e["loss"]), c["uid"]
        for key, k in (("ate_m", "ate"), ("spe_m", "spe"), ("poses", "k")):
            assert (c.get(key) is None) == (e[k] is None) and (e[k] is None or c[key] == pytest.approx(e[k])), c["uid"]
        assert len(fd.valid_runs(c)) == 3 and fd.failed(c) == e["failed"], c["uid"]


def test_every_finding_the_papers_numbers_support_is_reproduced():
    got = outcomes()
    print("\n" + "\n".join(f"{fid}: {o.verdict} -- {o.reason}" for fid, o in got.items()))
    not_repro = {fid: (o.verdict, o.reason, o.measured) for fid, o in got.items() if o.verdict != fd.REPRODUCED}
    assert not not_repro, not_repro


@pytest.mark.parametrize("fid, shown", [
    ("E1.1", "orbslam3 stereo: no deadline -> deadline, frame loss: 0 % -> 15 % (n=3/3), +15 %"),
    ("E1.2", "droidslam mono: deadline -> 4 cores (mean use 1.80, 1 s peak 5.30 cores), frame loss: 34 % -> 50 %"),
    ("E1.3", "orbslam3 stereo: tracking lost in 3 of 3 runs at 2 cores"),
    ("E1.4", "vggtslam mono: deadline -> 0.5 cores, K: 41 -> 17"),
    ("E2.2", "dpvslam mono at 1 core: cap -> workload, K: 327 -> 283"),
    ("E4.2", "dpvslam mono: GPU 84 % busy beside SAM 3, matched to E3 duty 0.75 (82 % busy) and duty 0.95"),
    ("E6.1", "5 of 6 runs reset the map (the paper: 5 of 6)"),
])
def test_the_papers_examples_are_the_lines_that_decide(fid, shown):
    """Each finding's example in the paper's text is among its measured lines, with its interval."""
    lines = outcomes()[fid].measured
    assert any(line.startswith(shown) or shown in line for line in lines), (shown, lines)
    assert fid in ("E1.3", "E6.1") or any("interval" in line for line in lines)  # those two count runs


def test_e5_1_reads_droidslam_as_borderline_as_the_paper_does():
    lines = outcomes()["E5.1"].measured
    assert any(line.startswith("droidslam mono at 8 / 16 / 8") and "borderline, not counted" in line for line in lines)
    assert any(line.startswith("s3pogs mono: left out") for line in lines)


@pytest.mark.parametrize("scale", [2.0, 5.0])
def test_more_spread_never_turns_a_finding_into_not_reproduced(scale):
    """With runs spread 2x and 5x the table's precision, a finding is reproduced or says which repeats
    would decide it; the noise never reads as the paper being wrong."""
    got = outcomes(scale)
    print("\n" + "\n".join(f"{fid}: {o.verdict} -- {o.reason}" for fid, o in got.items()))
    for fid, o in got.items():
        assert o.verdict != fd.NOT_REPRODUCED, (fid, o.reason, o.measured)
        if o.verdict == fd.UNDECIDABLE:
            assert o.reason.startswith("not decidable: needs "), (fid, o.reason)


def test_the_modules_transcriptions_agree_with_the_data_file():
    """findings.py shows the paper's entries beside the measured ones: the same as the transcribed tables."""
    for table, columns, exp in ((fd.PAPER_E1, fd.E1_COLUMNS, "E1"), (fd.PAPER_E2, fd.E2_COLUMNS, "E2"),
                                (fd.PAPER_E3, fd.E3_COLUMNS, "E3"), (fd.PAPER_E4, fd.E4_COLUMNS, "E4"),
                                (fd.PAPER_E5, fd.E5_COLUMNS, "E5")):
        assert columns == DATA[exp]["columns"]
        for name, text in table.items():
            assert text.split(" | ") == DATA[exp]["rows"][name], (exp, name)
