#!/usr/bin/env bash
# Installs Debian's libembree-dev (Embree 3.13), the peer of bench/embree and bench/embree_compare.py, if missing.
# Optional: the boxwood library and its tests do not need it (scripts/setup.sh installs it too, for the benchmark).
set -euo pipefail
if dpkg -s libembree-dev >/dev/null 2>&1; then
    echo "setup_embree: libembree-dev $(dpkg-query -W -f='${Version}' libembree-dev) already installed"
    exit 0
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
echo "setup_embree: installing libembree-dev"
$SUDO apt-get update -qq
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libembree-dev >/dev/null
echo "setup_embree: installed libembree-dev $(dpkg-query -W -f='${Version}' libembree-dev)"
