"""E1: compute scarcity under a deadline (the paper's Table "E1").

Two uncapped baselines, without and with the deadline, then CPU caps of 4, 2,
1 and 0.5 cores, each with the deadline, for every installed system on the
configured dataset. A test checks that its cell was measured validly (every
frame delivered without the deadline, the cap held); the cell's outcome, a
SLAM failure included, is the result, shown in the table and in JUnit.
"""

import pytest

E1 = [
    {"label": "no deadline", "deadline": False},
    {"label": "deadline"},
    {"label": "4 cores", "cpu": 4},
    {"label": "2 cores", "cpu": 2},
    {"label": "1 core", "cpu": 1},
    {"label": "0.5 cores", "cpu": 0.5},
]
CAP_TOLERANCE = 1.05  # measured CPU use may exceed a binding cap by at most 5 %


@pytest.mark.slam(system="installed", sensor="paper")
@pytest.mark.squeeze(columns=E1, experiment="E1")
def test_e1(slam_run):
    if not slam_run.labels["deadline"]:
        losses = [r.frame_loss_pct for r in slam_run.runs]
        assert losses == [0.0] * len(losses), f"without the deadline every frame must be delivered: loss {losses}"
    cap = slam_run.labels["caps"].get("cpu")
    if cap and all(slam_run.labels["cap_binding"].values()):
        for run in slam_run.runs:
            used = run.cpu_mean_cores
            assert used is not None, f"{run.run_id}: no CPU measurement"
            assert used <= cap * CAP_TOLERANCE, f"{run.run_id}: used {used:.3f} cores under a {cap:g}-core cap"
