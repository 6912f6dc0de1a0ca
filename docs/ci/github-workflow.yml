# pytest-slamsqueeze on GitHub Actions: the interleaved A/B gate on a pull request (docs/ci/README.md).
#
# Copy to .github/workflows/slamsqueeze.yml in the repository of a Python SLAM system whose tests use
# pytest-slamsqueeze. On a pull request it checks out main beside the branch, installs each into its own venv,
# and runs the suite once with both as variants, alternately, repeat by repeat (--squeeze-variant: A = main,
# B = the branch): a regression of the branch fails its test, so pytest exits 1 and the job fails. The JUnit
# file, report.html, metrics.json/.csv, the tables and the findings are uploaded as an artifact either way.
#
# THE RUNNER MUST BE SELF-HOSTED AND PRIVILEGED. The caps are cgroup limits that the plugin writes itself:
#   * the job runs as root, on the host (not in a container without its own cgroup namespace);
#   * cgroup v1: the controllers' hierarchies (cpu, cpuacct, memory, blkio, cpuset) mounted and writable;
#   * cgroup v2 (/sys/fs/cgroup/cgroup.controllers exists): the session must own a delegated subtree, so the
#     gate step starts pytest in a systemd scope with Delegate=yes (systemd-run --scope -p Delegate=yes),
#     which needs systemd as PID 1 and root. A runner service unit of its own with Delegate=yes works too
#     (then set SLAMSQUEEZE_SCOPE to 0).
# GitHub-hosted runners give none of this: every capped cell would fail as "the constraint was not in force".
# Give the runner the label "slamsqueeze" and let it run one job at a time (one runner process per machine):
# two measurements on one machine measure each other. A root runner runs the pull request's code as root, so
# the gate skips pull requests from forks (and the repository should require approval for outside
# contributors' workflows).
#
# A C++ system (OpenVINS, OKVIS2) is gated the same way with system= variants instead of python= ones:
#   slamsqueeze build openvins --source "$GITHUB_WORKSPACE/main"
#   slamsqueeze build openvins --source "$GITHUB_WORKSPACE/branch"
#   --squeeze-variant "main:system=pytest_slamsqueeze.systems.openvins.adapter:OpenVins@$GITHUB_WORKSPACE/main"
#   --squeeze-variant "branch:system=pytest_slamsqueeze.systems.openvins.adapter:OpenVins@$GITHUB_WORKSPACE/branch"
# (docs/ci/gitlab-ci.yml shows that one in full).

name: slamsqueeze

on:
  pull_request:
  push:
    branches: [main]
  workflow_dispatch:
    inputs:
      suite:
        description: "The suite: pytest's paths and options (e.g. tests_slam/ -k e1)"
        type: string
        default: tests_slam/
      sharded:
        description: "Run the gate as three shards on three runners, then merge them"
        type: boolean
        default: false

permissions:
  contents: read

concurrency:  # one measurement of a branch at a time; a newer push cancels the older
  group: slamsqueeze-${{ github.event.pull_request.number || github.ref }}
  cancel-in-progress: true

env:
  SUITE: ${{ inputs.suite || 'tests_slam/' }}
  # the settings of the gate; --squeeze-findings report keeps the paper's findings out of the JUnit file
  SQUEEZE_ARGS: --squeeze-repeats 3 --squeeze-alpha 0.05 --squeeze-findings report
  # what pip installs to get the plugin (a version from PyPI, a git URL or a path)
  SLAMSQUEEZE_PIP: pytest-slamsqueeze
  SLAMSQUEEZE_SCOPE: "1"
  BASE_REF: ${{ github.base_ref || 'main' }}

jobs:
  gate:
    name: A/B gate (main against the branch)
    # never a fork's pull request on a root runner: its code would run as root on the machine
    if: >-
      (github.event_name == 'pull_request' && github.event.pull_request.head.repo.full_name == github.repository)
      || (github.event_name == 'workflow_dispatch' && !inputs.sharded)
    runs-on: [self-hosted, linux, slamsqueeze]
    timeout-minutes: 360
    steps:
      - name: Check out the branch
        uses: actions/checkout@v5
        with:
          path: branch
          fetch-depth: 0
      - name: Check out main beside it
        run: |
          git -C branch fetch --no-tags origin "$BASE_REF"
          git -C branch worktree add --detach "$GITHUB_WORKSPACE/main" FETCH_HEAD
      - name: Install main and the branch, each into its own venv
        run: |
          for side in main branch; do
            python3 -m venv "$GITHUB_WORKSPACE/$side/.venv"
            "$GITHUB_WORKSPACE/$side/.venv/bin/pip" install --quiet "$SLAMSQUEEZE_PIP" -e "$GITHUB_WORKSPACE/$side"
          done
      - name: Check the cgroup delegation
        run: |
          test "$(id -u)" = 0 || { echo "::error::the caps need root (see the comment at the top)"; exit 1; }
          check=(branch/.venv/bin/python -c 'from pytest_slamsqueeze.constraints.cgroups import detect; print(detect())')
          if [ -f /sys/fs/cgroup/cgroup.controllers ] && [ "$SLAMSQUEEZE_SCOPE" = 1 ]; then
            check=(systemd-run --scope --quiet -p Delegate=yes -- "${check[@]}")
          fi
          "${check[@]}"
      - name: Interleaved A/B gate
        working-directory: branch
        run: |
          read -r -a suite <<< "$SUITE"
          read -r -a squeeze <<< "$SQUEEZE_ARGS"
          cmd=(.venv/bin/python -m pytest "${suite[@]}" "${squeeze[@]}"
               --squeeze-variant "main:python=$GITHUB_WORKSPACE/main/.venv/bin/python"
               --squeeze-variant "branch:python=$GITHUB_WORKSPACE/branch/.venv/bin/python"
               --squeeze-results "$GITHUB_WORKSPACE/results" --junitxml "$GITHUB_WORKSPACE/junit.xml")
          if [ -f /sys/fs/cgroup/cgroup.controllers ] && [ "$SLAMSQUEEZE_SCOPE" = 1 ]; then
            cmd=(systemd-run --scope --quiet -p Delegate=yes --unit "slamsqueeze-$GITHUB_RUN_ID-$GITHUB_RUN_ATTEMPT"
                 -- "${cmd[@]}")
          fi
          "${cmd[@]}"
      - name: Tables in the job summary
        if: always()
        run: cat results/tables/*.md >> "$GITHUB_STEP_SUMMARY" 2>/dev/null || true
      - name: Publish the JUnit file, report.html and the metrics
        if: always()
        uses: actions/upload-artifact@v6
        with:
          name: slamsqueeze-gate
          # results/ holds junit.xml (a copy), report.html, metrics.json, metrics.csv, tables/, findings.*
          # and every run's folder; a JUnit reader action (test-reporter, action-junit-report) can read
          # results/junit.xml: a failed cell threshold or a regression is a failed testcase
          path: |
            results/
            junit.xml
          if-no-files-found: warn
          retention-days: 30

  # The matrix variant: the same A/B gate as three shards, one per runner (--squeeze-shard K/3), merged into
  # one results folder (slamsqueeze merge). A shard with a regression fails its own job; the merge runs anyway.
  shard:
    name: A/B gate, shard ${{ matrix.shard }}/3
    if: github.event_name == 'workflow_dispatch' && inputs.sharded
    runs-on: [self-hosted, linux, slamsqueeze]
    timeout-minutes: 360
    strategy:
      fail-fast: false
      matrix:
        shard: [1, 2, 3]
    steps:
      - name: Check out the branch
        uses: actions/checkout@v5
        with:
          path: branch
          fetch-depth: 0
      - name: Check out main beside it
        run: |
          git -C branch fetch --no-tags origin "$BASE_REF"
          git -C branch worktree add --detach "$GITHUB_WORKSPACE/main" FETCH_HEAD
      - name: Install main and the branch, each into its own venv
        run: |
          for side in main branch; do
            python3 -m venv "$GITHUB_WORKSPACE/$side/.venv"
            "$GITHUB_WORKSPACE/$side/.venv/bin/pip" install --quiet "$SLAMSQUEEZE_PIP" -e "$GITHUB_WORKSPACE/$side"
          done
      - name: Interleaved A/B gate, this shard
        working-directory: branch
        env:
          SHARD: ${{ matrix.shard }}
        run: |
          read -r -a suite <<< "$SUITE"
          read -r -a squeeze <<< "$SQUEEZE_ARGS"
          cmd=(.venv/bin/python -m pytest "${suite[@]}" "${squeeze[@]}" --squeeze-shard "$SHARD/3"
               --squeeze-variant "main:python=$GITHUB_WORKSPACE/main/.venv/bin/python"
               --squeeze-variant "branch:python=$GITHUB_WORKSPACE/branch/.venv/bin/python"
               --squeeze-results "$GITHUB_WORKSPACE/shard-$SHARD" --junitxml "$GITHUB_WORKSPACE/shard-$SHARD.xml")
          if [ -f /sys/fs/cgroup/cgroup.controllers ] && [ "$SLAMSQUEEZE_SCOPE" = 1 ]; then
            cmd=(systemd-run --scope --quiet -p Delegate=yes --unit "slamsqueeze-$GITHUB_RUN_ID-$SHARD" -- "${cmd[@]}")
          fi
          "${cmd[@]}"
      - name: Keep the shard's results folder
        if: always()
        uses: actions/upload-artifact@v6
        with:
          name: slamsqueeze-shard-${{ matrix.shard }}
          path: shard-${{ matrix.shard }}/
          if-no-files-found: warn
          retention-days: 7

  merge:
    name: Merge the shards
    needs: shard
    if: always() && needs.shard.result != 'skipped'
    runs-on: [self-hosted, linux, slamsqueeze]  # merging needs no privilege: any runner with Python will do
    steps:
      - name: Fetch every shard's results folder
        uses: actions/download-artifact@v7
        with:
          pattern: slamsqueeze-shard-*
          path: shards
      - name: Merge
        run: |
          python3 -m venv .venv
          .venv/bin/pip install --quiet "$SLAMSQUEEZE_PIP"
          # one table, JUnit file, report.html, metrics.json/.csv and findings from the three
          .venv/bin/slamsqueeze merge shards/slamsqueeze-shard-* --into merged --findings report
      - name: Publish the merged JUnit file, report.html and the metrics
        if: always()
        uses: actions/upload-artifact@v6
        with:
          name: slamsqueeze-merged
          path: merged/
          retention-days: 30
      - name: Fail when a shard failed (a regression, or a shard that did not finish)
        if: needs.shard.result != 'success'
        run: |
          echo "::error::a shard's gate failed (${{ needs.shard.result }}): see its job and merged/report.html"
          exit 1

  # On main: store the cells as the baseline "main" (--squeeze-save), kept between runs by actions/cache,
  # for the stored-baseline gate (--squeeze-compare main --squeeze-baselines baselines) where main cannot be
  # built beside the branch, and for a history of main on this runner.
  baseline:
    name: Baseline of main
    if: github.event_name == 'push'
    runs-on: [self-hosted, linux, slamsqueeze]
    timeout-minutes: 360
    steps:
      - uses: actions/checkout@v5
      - name: Restore the stored baselines
        uses: actions/cache/restore@v5
        with:
          path: baselines
          key: slamsqueeze-baselines-${{ runner.name }}-${{ github.sha }}
          restore-keys: slamsqueeze-baselines-${{ runner.name }}-
      - name: Install
        run: |
          python3 -m venv .venv
          .venv/bin/pip install --quiet "$SLAMSQUEEZE_PIP" -e .
      - name: Run the suite and save it as baseline main
        run: |
          read -r -a suite <<< "$SUITE"
          read -r -a squeeze <<< "$SQUEEZE_ARGS"
          cmd=(.venv/bin/python -m pytest "${suite[@]}" "${squeeze[@]}" --squeeze-save main
               --squeeze-baselines "$GITHUB_WORKSPACE/baselines" --squeeze-results "$GITHUB_WORKSPACE/results"
               --junitxml "$GITHUB_WORKSPACE/junit.xml")
          if [ -f /sys/fs/cgroup/cgroup.controllers ] && [ "$SLAMSQUEEZE_SCOPE" = 1 ]; then
            cmd=(systemd-run --scope --quiet -p Delegate=yes --unit "slamsqueeze-$GITHUB_RUN_ID" -- "${cmd[@]}")
          fi
          "${cmd[@]}"
      - name: Store the baselines
        if: always()
        uses: actions/cache/save@v5
        with:
          path: baselines
          key: slamsqueeze-baselines-${{ runner.name }}-${{ github.sha }}
      - name: Publish the JUnit file, report.html and the metrics
        if: always()
        uses: actions/upload-artifact@v6
        with:
          name: slamsqueeze-main
          path: |
            results/
            junit.xml
          retention-days: 90
