#!/bin/sh
# Re-run every figure of BENCHMARKS.md, each a ratio against its peer measured in the same run.
# usage: benchmarks/run_all.sh [quick]   (quick: fewer frames/poses/rounds, for a busy machine)
# Output: each benchmark's own lines, also kept in benchmarks/last-run.txt.
set -e
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
export OPENBLAS_NUM_THREADS=1
if [ "$1" = quick ]; then
    DEADLINE="--frames 200000 --repeats 2"; METRICS="--poses 20000 --repeats 5 --evo-repeats 1"
    TELEMETRY="--seconds 3"; HARNESS="--frames 200 --rounds 1"; SESSION="--repeats 1"
else
    DEADLINE=""; METRICS=""; TELEMETRY=""; HARNESS="--rounds 2"; SESSION="--repeats 1"
fi
{
    echo "== $(date -u +%Y-%m-%dT%H:%M:%SZ) $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg)"
    echo "== deadline iterator: ns/frame, Python vs C++";  nice -n 5 $PY benchmarks/bench_deadline.py $DEADLINE
    echo "== ATE+SPE: pytest-slamsqueeze vs evo";          nice -n 5 $PY benchmarks/bench_metrics.py $METRICS
    echo "== telemetry: sampling thread's CPU share";       nice -n 5 $PY benchmarks/bench_telemetry.py $TELEMETRY
    echo "== harness overhead: harness vs bare loop";       nice -n 5 $PY benchmarks/bench_harness.py $HARNESS
    echo "== ORB-SLAM3 track time (context)";               nice -n 5 $PY benchmarks/bench_orbslam3.py
    echo "== start-up parsing: IMU by NumPy vs line parser"; nice -n 5 $PY benchmarks/bench_parsers.py
    KEPT=$(mktemp -d)
    echo "== session wall vs camera time (quick start)";   nice -n 5 $PY benchmarks/bench_session.py $SESSION --keep "$KEPT/session"
    echo "== per-run plots: one-pass layout vs constrained"; nice -n 5 $PY benchmarks/bench_plots.py "$KEPT/session" --runs 12
    rm -rf "$KEPT"
    if command -v podman >/dev/null; then
        echo "== container start-up per run";              nice -n 5 $PY benchmarks/bench_container_startup.py
    fi
} 2>&1 | tee benchmarks/last-run.txt
