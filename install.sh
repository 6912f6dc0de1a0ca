#!/usr/bin/env bash
# Install pytest-slamsqueeze and everything it needs on Debian/Ubuntu, as root
# (cgroups need root): system packages with apt, Python packages into ./.venv.
# Safe to run again; it only adds what is missing.
#   --with-native-systems  also install the build packages of the C++ systems (OKVIS2, ...) and build
#                          them into the squeeze cache (slamsqueeze build all; once per machine, about
#                          15 minutes for OKVIS2 on 2 cores; later runs find the cache and do nothing)
set -euo pipefail
cd "$(dirname "$0")"
WITH_NATIVE=0
for arg in "$@"; do
  case "$arg" in
    --with-native-systems|--with-okvis2) WITH_NATIVE=1 ;;
    -h|--help) sed -n '2,9p' "$0"; exit 0 ;;
    *) echo "install.sh: unknown option $arg (see --help)" >&2; exit 2 ;;
  esac
done

APT_PACKAGES=(
  python3 python3-venv python3-dev g++ make    # the venv and the C++ deadline iterator
  nlohmann-json3-dev                           # the C++ runner contract (native/slamsqueeze_runner.hpp)
  stress-ng                                    # competing CPU / memory workloads
  libgl1 libegl1 libopengl0 libsm6 libice6 libx11-6 libxext6   # what the pyorbslam3 wheel links against
)
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
apt_install() {  # installs the packages given that are not installed yet
  local missing=() p
  for p in "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ "${#missing[@]}" -gt 0 ]; then
    echo "install.sh: apt-get install ${missing[*]}"
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get update -q
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}"
  fi
}
apt_install "${APT_PACKAGES[@]}"

PYTHON="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test]'
if [ "$WITH_NATIVE" -eq 1 ]; then
  # shellcheck disable=SC2046  # one package name per word
  apt_install $(.venv/bin/slamsqueeze build all --apt-packages)
  # without a system's source tarball (../shared/vendor) that system is skipped, and its cells skip saying so
  .venv/bin/slamsqueeze build all --skip-missing-sources
fi
echo "install.sh: done; run .venv/bin/pytest suites/e1_cpu.py"
