"""E6: recovery after a transient squeeze (the paper's E6).

Clean for the first 30 % of the selection, 0.5 cores for the next 20 %,
released for the remaining 50 % (suites/scenarios/e6_recovery.yaml). Per phase
the cell reports the share of frames received and the share of received frames
with a pose, in the terminal table and as JUnit properties.
"""

from pathlib import Path

import pytest

SCENARIO = Path(__file__).parent / "scenarios" / "e6_recovery.yaml"


@pytest.mark.slam(system="orbslam3", sensor="paper")
@pytest.mark.squeeze(scenario=str(SCENARIO), experiment="E6")
def test_e6(slam_run, record_property):
    for k, run in enumerate(slam_run.runs, start=1):
        names = [p["phase"] for p in run.phases]
        assert names == ["clean", "squeeze", "released"], f"{run.run_id}: phases {names}"
        for p in run.phases:
            record_property(f"slam.r{k}.{p['phase']}.received_pct", f"{p['received_pct']:.1f}")
            posed = p["posed_pct"]
            record_property(f"slam.r{k}.{p['phase']}.posed_pct", "" if posed is None else f"{posed:.1f}")
        squeeze = run.phases[1]
        assert squeeze["caps"] == {"cpu": 0.5}
