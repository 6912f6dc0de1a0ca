"""E2: CPU caps versus competing CPU workloads that leave the same average CPU use (Table "E2").

For each E1 cap the test takes the system's mean CPU use under that cap from
the E1 cell of this session (or measures that cell, with the session's
repeats, when E1 did not run), then searches the number of stress-ng CPU workers that brings the
uncapped system's mean CPU use to the same value, and runs the cell with that
many workers. Every probe of the search is a real run, kept in the results
(experiment "E2-search") and recorded in JUnit as ``slam.e2_search``.
"""

import json

import pytest

CAPS = [4, 2, 1, 0.5]
MAX_WORKERS = 256
MATCH = 0.05  # a probe within 5 % of the target CPU use ends the search


def search_workers(cpu_use, target: float, max_workers: int = MAX_WORKERS) -> int:
    """Fewest workers whose run's mean CPU use is closest to ``target``: doubling, then bisection.

    ``cpu_use(w)`` is a measured run; more workers leave the system less CPU,
    so the use falls with w (up to run-to-run noise).
    """
    if cpu_use(0) <= target * (1 + MATCH):
        return 0
    lo, hi = 0, 1
    while cpu_use(hi) > target * (1 + MATCH) and hi < max_workers:
        lo, hi = hi, min(hi * 2, max_workers)
    while hi - lo > 1 and abs(cpu_use(hi) - target) > MATCH * target:
        mid = (lo + hi) // 2
        if cpu_use(mid) > target:
            lo = mid
        else:
            hi = mid
    probed = {w: cpu_use(w) for w in (lo, hi)}
    return min(probed, key=lambda w: (abs(probed[w] - target), w))


@pytest.mark.slam(system="installed", sensor="paper")
@pytest.mark.squeeze(columns=[{"label": f"{c:g} core{'s' if c != 1 else ''}", "cpu": c} for c in CAPS],
                     experiment="E2")
def test_e2(squeeze_point, slam_runner, record_property):
    cap, label = squeeze_point.scenario.caps["cpu"], squeeze_point.scenario.name
    # the capped cell the findings compare with: E1's when this session measured it, else measured here
    # with the same repeats (never a one-run re-measurement)
    reference = slam_runner(point=squeeze_point, cpu=cap, experiment="E2-reference", column=label, reuse=True)
    target = reference.cpu_mean_cores
    assert target is not None, "no CPU measurement in the capped reference run"
    probes: dict[int, float] = {}

    def cpu_use(workers: int) -> float:
        if workers not in probes:
            wl = [{"kind": "stress-cpu", "workers": workers}] if workers else []
            probe = slam_runner(point=squeeze_point, workloads=wl, repeats=1, experiment="E2-search",
                                column=f"{label}: {workers} workers")
            assert probe.cpu_mean_cores is not None, f"no CPU measurement with {workers} workers"
            probes[workers] = probe.cpu_mean_cores
        return probes[workers]

    workers = search_workers(cpu_use, target)
    record_property("slam.e2_target_cores", f"{target:.4f}")
    record_property("slam.e2_workers", str(workers))
    record_property("slam.e2_search", json.dumps({str(w): round(u, 4) for w, u in sorted(probes.items())}))
    wl = [{"kind": "stress-cpu", "workers": workers}] if workers else []
    cell = slam_runner(point=squeeze_point, workloads=wl, column=label, record=True, note=str(workers),
                       labels={"e2_reference": reference.uid, "e2_cap": cap, "e2_target_cores": target})
    assert cell.runs
