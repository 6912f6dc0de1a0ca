#!/usr/bin/env bash
# Install pytest-slamsqueeze and everything it needs on Debian/Ubuntu, as root
# (cgroups need root): system packages with apt, Python packages into ./.venv.
# Safe to run again; it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")"

APT_PACKAGES=(
  python3 python3-venv python3-dev g++ make    # the venv and the C++ deadline iterator
  stress-ng                                    # competing CPU / memory workloads
  libgl1 libegl1 libopengl0 libsm6 libice6 libx11-6 libxext6   # what the pyorbslam3 wheel links against
)
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  echo "install.sh: apt-get install ${missing[*]}"
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get update -q
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

PYTHON="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test]'
echo "install.sh: done; run .venv/bin/pytest suites/e1_cpu.py"
