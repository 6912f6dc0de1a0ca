"""E4: a real co-tenant reading the same frames (Table "E4").

The paper's co-tenant is SAM 3 on the GPU; where it is not installed (or there
is no GPU) that column skips with the reason. The CPU co-tenant is real robot
perception on the same frames (dense optical flow and feature tracking with
OpenCV), looping the sequence for as long as the run lasts.
"""

import pytest

COLUMNS = [
    {"label": "beside SAM 3", "workload": {"kind": "cotenant", "model": "sam3", "prompt": "chair"}},
    {"label": "beside optical flow", "workload": {"kind": "cotenant", "model": "flow"}},
]


@pytest.mark.slam(system="installed", sensor="paper")
@pytest.mark.squeeze(columns=COLUMNS, experiment="E4")
def test_e4(slam_run):
    for run in slam_run.runs:
        info = list(run.telemetry.get("workload_info", {}).values())
        assert info and info[0].get("frames_processed", 0) > 0, f"{run.run_id}: the co-tenant processed no frames"
