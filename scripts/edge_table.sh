#!/bin/bash
# The near-edge table of issue 13: three synthetic sets (CAD 4 views; bunny mesh 6 views with
# 0.1° mis-registration; bunny 12-view turntable; 1 % noise), beltrami with the crease test off
# (crease_angle 90, "before") and on (the default), and the peers (scripts/peers/build), all scored
# by `beltrami eval` within 2 % of the bounding radius of a sharp edge. Needs `cargo build --release`
# and the peers (scripts/peers/install.sh && scripts/peers/build.sh). Usage: scripts/edge_table.sh [WORK_DIR]
set -e
cd "$(dirname "$0")/.."
ROOT=$(pwd)
B=$ROOT/target/release/beltrami
P=$ROOT/scripts/peers/build
W=${1:-/tmp/edge_table}; mkdir -p $W; cd $W
mk(){ name=$1; shift; [ -d $name ] || $B synth "$@" -o $name >/dev/null; }
mk cad4 --shape cad --views 4 --noise 1%
mk bunny6 --mesh $ROOT/data/bunny/bun_zipper.ply --views 6 --noise 1% --misregister 0.1,0
mk bunny12 --mesh $ROOT/data/bunny/bun_zipper.ply --turntable 12 --noise 1%
for s in cad4 bunny6 bunny12; do
  d=$W/$s
  for v in "noisy|  flow: { iterations: 0 }" "before|  normals: { crease_angle: 90 }" "default|"; do
    n=${v%%|*}; extra=${v#*|}
    python3 - "$d" "$n" "$extra" <<'PY'
import sys
d,n,extra=sys.argv[1:]
s=open(f"{d}/set.yaml").read()
if extra: s=s.replace("params:\n","params:\n"+extra+"\n",1)
s=s.replace("out/denoised.ply",f"out/{n}.ply").replace("per_scan_dir: out/scans\n","")
open(f"{d}/{n}.yaml","w").write(s)
PY
    $B run $d/$n.yaml --quiet
  done
  for m in jet bilateral mls; do $P/peer_$m $d/out/noisy.ply $d/out/$m.ply --threads 2 2>/dev/null >/dev/null; done
  R=$($B eval --pred $d/out/noisy.ply --gt $d/gt.ply --json $d/out/noisy.json >/dev/null; jq .bounding_radius $d/out/noisy.json)
  E=$(python3 -c "print(0.02*$R)")
  line="$s (near-edge radius $E):"
  for m in noisy before default jet bilateral mls; do
    $B eval --pred $d/out/$m.ply --gt $d/gt.ply --edge-distance $E --json $d/out/$m.json >/dev/null
  done
  python3 - $d <<'PY'
import json,sys
d=sys.argv[1]
J={m:json.load(open(f"{d}/out/{m}.json")) for m in ["noisy","before","default","jet","bilateral","mls"]}
n=J["noisy"]
row=[]
for m in ["before","default","jet","bilateral","mls"]:
    e=J[m]["near_edges"]["pred_to_gt"]["rms"]/n["near_edges"]["pred_to_gt"]["rms"]
    o=J[m]["pred_to_gt"]["rms"]/n["pred_to_gt"]["rms"]
    row.append(f"{m} {e:.3f} (all {o:.3f})")
print(d.split('/')[-1], f"{n['near_edges']['pred_to_gt']['count']} near-edge points:", " | ".join(row))
PY
done
