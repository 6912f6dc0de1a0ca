"""E3: contention on a shared GPU: SqueezeGPU beside each system (Table "E3").

Duty cycles 0.25, 0.50, 0.75 and 0.95 with 4096 x 4096 matrices, and 0.95
with 8192 x 8192. On a host without a GPU every column skips with the reason.
"""

import pytest


def squeezegpu(duty: float, n: int) -> dict:
    return {"kind": "squeezegpu", "matmul_n": n, "duty_cycle": duty, "vram_mb": 0, "device": "cuda"}


COLUMNS = [{"label": f"duty {d:.2f}", "workload": squeezegpu(d, 4096)} for d in (0.25, 0.5, 0.75, 0.95)]
COLUMNS.append({"label": "8192 duty 0.95", "workload": squeezegpu(0.95, 8192)})


@pytest.mark.slam(system="installed", sensor="paper")
@pytest.mark.squeeze(columns=COLUMNS, experiment="E3")
def test_e3(slam_run):
    for run in slam_run.runs:
        busy = [w.get("busy_share") for w in run.telemetry.get("workload_info", {}).values()]
        assert busy and all(b is not None for b in busy), f"{run.run_id}: SqueezeGPU reported nothing"
