#!/usr/bin/env bash
# Runs one peer smoother on a PLY: scripts/peers/run.sh METHOD IN.ply OUT.ply [--threads N]
#   METHOD: jet (CGAL jet_smooth_point_set), bilateral (CGAL bilateral_smooth_point_set),
#           mls (PCL MovingLeastSquares). Parameters: docs/peers.md.
# OUT.ply has x y z (double) in IN's point order, plus IN's scan_index if it has one. The
# program prints `seconds: X` (wall time of the smoothing) to stderr. Builds the program
# first if it is missing (build.sh). Default 2 threads.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
usage="usage: $0 jet|bilateral|mls IN.ply OUT.ply [--threads N]"
if [ $# -lt 3 ]; then echo "$usage" >&2; exit 2; fi
method="$1"; shift
case "$method" in
    jet|bilateral|mls) ;;
    *) echo "$0: unknown method '$method'" >&2; echo "$usage" >&2; exit 2 ;;
esac
if [ ! -x "$here/build/peer_$method" ]; then "$here/build.sh" >&2; fi
exec "$here/build/peer_$method" "$@"
