"""E5: which machines can run each system: combined CPU, memory and GPU memory budgets (Table "E5").

Uncapped, a smaller desktop (8 cores, 16 GiB, 8 GiB GPU) and an embedded board
(6 cores, 4 GiB, 4 GiB GPU). A GPU memory cap needs a GPU and HAMi-core; for a
system that uses no GPU on a host without one, the GPU part does not apply and
the CPU and memory caps run alone (recorded in the cell's caps).
"""

import pytest

GIB = 1024
COLUMNS = [
    {"label": "uncapped"},
    {"label": "8 / 16 / 8", "cpu": 8, "memory_mb": 16 * GIB, "gpu_memory_mb": 8 * GIB},
    {"label": "6 / 4 / 4", "cpu": 6, "memory_mb": 4 * GIB, "gpu_memory_mb": 4 * GIB},
]


@pytest.mark.slam(system="installed", sensor="paper")
@pytest.mark.squeeze(columns=COLUMNS, experiment="E5")
def test_e5(slam_run):
    memory = slam_run.labels["caps"].get("memory_mb")
    for run in slam_run.runs:
        peak = run.telemetry.get("slam", {}).get("mem_peak_mb")
        if memory and run.succeeded:
            assert peak is not None and peak <= memory, f"{run.run_id}: {peak} MB under a {memory} MB cap"
