# pytest-slamsqueeze on GitLab CI: the interleaved A/B gate on a merge request (docs/ci/README.md).
#
# Copy to .gitlab-ci.yml (or include it) in the repository of a C++ SLAM system that pytest-slamsqueeze
# runs, here an OpenVINS fork. On a merge request it checks out the target branch (main) beside the branch,
# builds both (slamsqueeze build openvins --source DIR), and runs the suite once with both as variants,
# alternately, repeat by repeat (--squeeze-variant: A = main, B = the branch): a regression of the branch
# fails its test, so pytest exits 1 and the job fails. The JUnit file goes to GitLab's test report
# (artifacts:reports:junit: a failed cell threshold or a regression is a failed testcase there; the slam.*
# properties are not read, and need not be), and results/ (report.html, metrics.json/.csv, tables/,
# findings.*, every run's folder) is kept as an artifact either way.
#
# THE RUNNER MUST BE SELF-HOSTED AND PRIVILEGED. The caps are cgroup limits that the plugin writes itself:
#   * shell executor: gitlab-runner runs the job as root on the host (user = "root" for the runner, or
#     gitlab-runner with passwordless sudo around pytest);
#   * docker executor: privileged = true, and the container in the host's cgroup namespace:
#     [runners.docker] privileged = true, cgroupns_mode = "host" (docker run's --cgroupns=host), with
#     /sys/fs/cgroup mounted read-write (volumes = ["/sys/fs/cgroup:/sys/fs/cgroup:rw"]);
#   * cgroup v1: the controllers' hierarchies (cpu, cpuacct, memory, blkio, cpuset) mounted and writable;
#   * cgroup v2 (/sys/fs/cgroup/cgroup.controllers exists): the session must own a delegated subtree: on a
#     systemd host the job starts pytest in a systemd scope with Delegate=yes (systemd-run --scope
#     -p Delegate=yes), or the runner's service has Delegate=yes (then set SLAMSQUEEZE_SCOPE to "0"; so too
#     in a docker container, which has no systemd: delegate on the host to the runner's service instead).
# Shared GitLab.com runners give none of this: every capped cell would fail as "the constraint was not in
# force". Tag the runner "slamsqueeze" and give it concurrent = 1: two measurements on one machine measure
# each other.
#
# A Python system is gated the same way with python= variants instead of system= ones: install main and the
# branch into their own venvs and pass
#   --squeeze-variant "main:python=$MAIN/.venv/bin/python" --squeeze-variant "branch:python=$PWD/.venv/bin/python"
# (docs/ci/github-workflow.yml shows that one in full).

workflow:
  rules:
    - if: $CI_PIPELINE_SOURCE == "merge_request_event"
    - if: $CI_COMMIT_BRANCH == $CI_DEFAULT_BRANCH
    - if: $CI_PIPELINE_SOURCE == "web"
    - if: $CI_PIPELINE_SOURCE == "schedule"

stages:
  - gate
  - merge

variables:
  GIT_DEPTH: "0"
  # the suite: pytest's paths and options (here the package's own E1 suite, OpenVINS rows only)
  SUITE: "--pyargs pytest_slamsqueeze.suites.e1_cpu --squeeze-systems openvins"
  # the settings of the gate; --squeeze-findings report keeps the paper's findings out of the JUnit file
  SQUEEZE_ARGS: "--squeeze-repeats 3 --squeeze-alpha 0.05 --squeeze-findings report"
  # what pip installs to get the plugin (a version from PyPI, a git URL or a path)
  SLAMSQUEEZE_PIP: "pytest-slamsqueeze"
  SLAMSQUEEZE_SCOPE: "1"
  # the squeeze cache (rendered sequences, vocabularies, the two builds), kept on the runner between jobs
  SLAMSQUEEZE_CACHE: "/var/cache/slamsqueeze"
  ADAPTER: "pytest_slamsqueeze.systems.openvins.adapter:OpenVins"

.squeeze-runner:
  tags: [slamsqueeze]
  before_script:
    - test "$(id -u)" = 0 || { echo "the caps need root (see the comment at the top)"; exit 1; }
    - python3 -m venv .venv
    - .venv/bin/pip install --quiet "$SLAMSQUEEZE_PIP"
    # cgroup v2 outside a delegated unit: pytest runs in a systemd scope with Delegate=yes
    - |
      squeeze() {
        if [ -f /sys/fs/cgroup/cgroup.controllers ] && [ "$SLAMSQUEEZE_SCOPE" = 1 ]; then
          systemd-run --scope --quiet -p Delegate=yes -- "$@"
        else
          "$@"
        fi
      }
    - squeeze .venv/bin/python -c 'from pytest_slamsqueeze.constraints.cgroups import detect; print(detect())'
    # main beside the branch, outside its tree (the build keys a --source folder by its content)
    - export MAIN="$CI_BUILDS_DIR/slamsqueeze-main-$CI_JOB_ID"
    - git fetch --no-tags origin "${CI_MERGE_REQUEST_TARGET_BRANCH_NAME:-$CI_DEFAULT_BRANCH}"
    - git worktree add --detach "$MAIN" FETCH_HEAD
    - .venv/bin/slamsqueeze build openvins --source "$MAIN"
    - .venv/bin/slamsqueeze build openvins --source "$CI_PROJECT_DIR"
  after_script:
    - git worktree remove --force "$CI_BUILDS_DIR/slamsqueeze-main-$CI_JOB_ID" || true

ab-gate:
  extends: .squeeze-runner
  stage: gate
  rules:
    - if: $CI_PIPELINE_SOURCE == "merge_request_event"
  timeout: 6h
  script:
    - |
      squeeze .venv/bin/python -m pytest $SUITE $SQUEEZE_ARGS \
        --squeeze-variant "main:system=$ADAPTER@$MAIN" \
        --squeeze-variant "branch:system=$ADAPTER@$CI_PROJECT_DIR" \
        --squeeze-results results --junitxml junit.xml
  artifacts:
    when: always
    expire_in: 30 days
    paths:
      - results/
      - junit.xml
    reports:
      junit: junit.xml

# The matrix variant: the same A/B gate as three shards, one per runner (parallel: 3 sets CI_NODE_INDEX and
# CI_NODE_TOTAL, --squeeze-shard K/N), merged into one results folder by the next job (slamsqueeze merge).
# A shard with a regression fails its own job; the merge runs anyway (when: always) and fails too.
ab-gate-sharded:
  extends: .squeeze-runner
  stage: gate
  rules:
    - if: $CI_PIPELINE_SOURCE == "web"
    - if: $CI_PIPELINE_SOURCE == "schedule"
  parallel: 3
  timeout: 6h
  script:
    - |
      squeeze .venv/bin/python -m pytest $SUITE $SQUEEZE_ARGS --squeeze-shard "$CI_NODE_INDEX/$CI_NODE_TOTAL" \
        --squeeze-variant "main:system=$ADAPTER@$MAIN" \
        --squeeze-variant "branch:system=$ADAPTER@$CI_PROJECT_DIR" \
        --squeeze-results "shards/shard-$CI_NODE_INDEX" --junitxml "shards/shard-$CI_NODE_INDEX.xml"
  artifacts:
    when: always
    expire_in: 7 days
    paths:
      - shards/

merge-shards:
  stage: merge
  tags: [slamsqueeze]  # merging needs no privilege: any runner with Python will do
  rules:
    - if: $CI_PIPELINE_SOURCE == "web"
      when: always
    - if: $CI_PIPELINE_SOURCE == "schedule"
      when: always
  needs:
    - job: ab-gate-sharded
      artifacts: true
  script:
    - python3 -m venv .venv
    - .venv/bin/pip install --quiet "$SLAMSQUEEZE_PIP"
    # one table, JUnit file, report.html, metrics.json/.csv and findings from the three
    - .venv/bin/slamsqueeze merge shards/shard-1 shards/shard-2 shards/shard-3 --into merged --findings report
    # the merged JUnit file holds every shard's testcases: a failed one (a regression) fails this job too
    - |
      .venv/bin/python - <<'EOF'
      import sys
      import xml.etree.ElementTree as ET
      suite = ET.parse("merged/junit.xml").getroot().find("testsuite")
      bad = int(suite.get("failures", 0)) + int(suite.get("errors", 0))
      print(f"merged JUnit: {suite.get('tests')} tests, {bad} failed")
      sys.exit(1 if bad else 0)
      EOF
  artifacts:
    when: always
    expire_in: 30 days
    paths:
      - merged/
    reports:
      junit: merged/junit.xml

# On the default branch: store the cells as the baseline "main" (--squeeze-save) in the runner's cache, for
# the stored-baseline gate (--squeeze-compare main --squeeze-baselines baselines) where main cannot be built
# beside the branch, and for a history of main on this runner.
baseline:
  stage: gate
  tags: [slamsqueeze]
  rules:
    - if: $CI_COMMIT_BRANCH == $CI_DEFAULT_BRANCH && $CI_PIPELINE_SOURCE == "push"
  timeout: 6h
  cache:
    key: slamsqueeze-baselines
    paths:
      - baselines/
    when: always
  script:
    - test "$(id -u)" = 0 || { echo "the caps need root (see the comment at the top)"; exit 1; }
    - python3 -m venv .venv
    - .venv/bin/pip install --quiet "$SLAMSQUEEZE_PIP"
    - .venv/bin/slamsqueeze build openvins --source "$CI_PROJECT_DIR"
    - |
      run=(.venv/bin/python -m pytest $SUITE $SQUEEZE_ARGS --squeeze-save main --squeeze-baselines baselines
           --squeeze-results results --junitxml junit.xml)
      if [ -f /sys/fs/cgroup/cgroup.controllers ] && [ "$SLAMSQUEEZE_SCOPE" = 1 ]; then
        run=(systemd-run --scope --quiet -p Delegate=yes -- "${run[@]}")
      fi
      "${run[@]}"
  artifacts:
    when: always
    expire_in: 90 days
    paths:
      - results/
      - junit.xml
    reports:
      junit: junit.xml
