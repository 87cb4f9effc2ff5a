#!/usr/bin/env bash
# Installs what the peer harness (scripts/peers/) needs from Debian packages: CGAL
# (header-only, with Eigen for jet fitting and TBB for Parallel_tag), PCL (for
# MovingLeastSquares), pkg-config, and jq (compare.sh). g++ is assumed present.
# Idempotent: packages already installed are skipped; nothing runs when all are there.
# OPTIONAL: not part of .ci/run or cargo test. Needs root (or sudo).
set -euo pipefail

pkgs=(libcgal-dev libeigen3-dev libtbb-dev libpcl-dev pkg-config jq)

missing=()
for p in "${pkgs[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done

if [ ${#missing[@]} -eq 0 ]; then
    echo "peers/install.sh: all present (${pkgs[*]})"
    exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

echo "peers/install.sh: installing ${missing[*]}"
$SUDO apt-get update
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
echo "peers/install.sh: done"
