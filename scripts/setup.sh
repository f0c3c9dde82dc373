# Sourced by demo.sh and test.sh: installs what boxwood needs on a fresh Debian machine, idempotently.
#   Debian: a C++20 compiler, CMake, Ninja, GoogleTest, Embree 3 (the benchmark peer; not needed by the library),
#   libusb (which the open3d wheel loads).
#   PyPI (into .venv): scripts/requirements.txt (build, runtime, test and benchmark deps).
# Then builds and installs the Python package into .venv (incremental: the CMake build dir is kept).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

need=()
for pkg in g++ cmake ninja-build libgtest-dev python3-venv libembree-dev libusb-1.0-0; do
    dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
    echo "setup: installing Debian packages: ${need[*]}"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi

PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv"
    "$PY" -m venv .venv
fi
VPY="$ROOT/.venv/bin/python"
"$VPY" -m pip install -q --upgrade pip >/dev/null
"$VPY" -m pip install -q -r scripts/requirements.txt
echo "setup: building the Python package"
"$VPY" -m pip install -q --no-build-isolation --no-deps .
export PATH="$ROOT/.venv/bin:$PATH"
