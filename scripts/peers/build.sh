#!/usr/bin/env bash
# Builds the peer smoothers into scripts/peers/build/: peer_jet, peer_bilateral (CGAL +
# TBB), peer_mls (PCL + CGAL) and peer_diff (checks that an output keeps its input's points). Needs the packages of install.sh. Rebuilds a program
# only when its sources are newer than it. OPTIONAL: not part of .ci/run or cargo test.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
src="$here/src"
out="$here/build"
mkdir -p "$out"

CXX="${CXX:-g++}"
FLAGS=(-std=c++17 -O2 -DNDEBUG -DCGAL_EIGEN3_ENABLED -I/usr/include/eigen3 -w)

build() {  # name source extra-flags...
    local name="$1" file="$2"; shift 2
    if [ "$out/$name" -nt "$src/$file" ] && [ "$out/$name" -nt "$src/common.hpp" ]; then
        echo "build.sh: $name is up to date"
        return
    fi
    echo "build.sh: building $name"
    "$CXX" "${FLAGS[@]}" "$src/$file" -o "$out/$name.tmp" "$@"
    mv "$out/$name.tmp" "$out/$name"
}

build peer_diff diff.cpp
build peer_jet jet.cpp -ltbb -lpthread
build peer_bilateral bilateral.cpp -ltbb -lpthread
# shellcheck disable=SC2046
build peer_mls mls.cpp $(pkg-config --cflags --libs pcl_surface pcl_search pcl_kdtree pcl_common) -fopenmp -ltbb -lpthread
echo "build.sh: done ($out)"
