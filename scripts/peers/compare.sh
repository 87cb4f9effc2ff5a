#!/usr/bin/env bash
# Compares beltrami's default run with the peer smoothers on a synthetic set:
#   scripts/peers/compare.sh SET_DIR [OUT_DIR]
# SET_DIR is a folder written by `beltrami synth ... -o SET_DIR` (set.yaml, gt.ply, scans/).
# OUT_DIR (default SET_DIR/peers) receives every file made here and table.md.
#
#  1. noisy.ply: the noisy scans merged in the world frame, from `beltrami run` on a copy of
#     set.yaml with `flow.iterations: 0` (no flow: the points keep their input positions,
#     each mapped by its pose; order scan by scan, row by row; scan_index kept).
#  2. beltrami.ply: `beltrami run` on a copy of set.yaml as it is (default parameters; the
#     set's noise_sigma, which synth writes, is used as beltrami always would).
#  3. jet.ply, bilateral.ply, mls.ply: each peer (run.sh) on noisy.ply.
#  4. `beltrami eval --pred X --gt SET_DIR/gt.ply` for each. The near-edge selection radius
#     is fixed to the noisy cloud's default (3 x its median spacing) for every row, so the
#     near-edge ratios compare the same band around the edges.
# Prints a markdown table. Seconds: the peers' own `seconds:` line; for beltrami the job's
# time less loading, writing and the inter-scan residual measurement (run report).
# THREADS (default 2) sets the thread count of every method; BELTRAMI the binary (default
# target/release/beltrami). OPTIONAL: not part of .ci/run or cargo test.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
BELTRAMI="${BELTRAMI:-$repo/target/release/beltrami}"
THREADS="${THREADS:-2}"

die() { echo "compare.sh: $*" >&2; exit 1; }
if [ $# -lt 1 ] || [ $# -gt 2 ]; then echo "usage: $0 SET_DIR [OUT_DIR]" >&2; exit 2; fi
[ -d "$1" ] || die "$1: no such folder"
set_dir="$(cd "$1" && pwd)"
[ -f "$set_dir/set.yaml" ] || die "$set_dir/set.yaml: missing (make the set with beltrami synth)"
[ -f "$set_dir/gt.ply" ] || die "$set_dir/gt.ply: missing"
[ -x "$BELTRAMI" ] || die "$BELTRAMI: not found (cargo build --release)"
command -v jq >/dev/null || die "jq not found (scripts/peers/install.sh)"
out="${2:-$set_dir/peers}"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
"$here/build.sh" >/dev/null

# A copy of set.yaml: scan paths made absolute, the merged output in $out, no per-scan
# output, and with $1 non-empty `flow.iterations: $1` under `params:`.
make_config() {
    awk -v set="$set_dir" -v merged="$2" -v iters="$1" '
        /^[[:space:]]*flow:/ && iters != "" { bad = 1 }
        /^params:/ { print; if (iters != "") { print "  flow:"; print "    iterations: " iters; done = 1 }; next }
        /^[[:space:]]*path:/ {
            match($0, /path:[[:space:]]*/); p = substr($0, RSTART + RLENGTH)
            if (p !~ /^\//) p = set "/" p
            print substr($0, 1, RSTART - 1) "path: " p; next }
        /^[[:space:]]*merged:/ { match($0, /merged:/); print substr($0, 1, RSTART - 1) "merged: " merged; next }
        /^[[:space:]]*per_scan_dir:/ { next }
        { print }
        END { if (iters != "" && (bad || !done)) exit 3 }' "$set_dir/set.yaml"
}

make_config 0 "$out/noisy.ply" > "$out/noisy.yaml" ||
    die "$set_dir/set.yaml: cannot add flow.iterations: 0 (no top-level params: block, or a flow: block already)"
make_config "" "$out/beltrami.ply" > "$out/beltrami.yaml"

echo "compare.sh: noisy merged cloud (beltrami run, flow.iterations: 0)" >&2
"$BELTRAMI" run "$out/noisy.yaml" --threads "$THREADS" --quiet --report "$out/noisy_run.json" ||
    die "beltrami run $out/noisy.yaml failed"
echo "compare.sh: beltrami (default parameters)" >&2
"$BELTRAMI" run "$out/beltrami.yaml" --threads "$THREADS" --quiet --report "$out/beltrami_run.json" ||
    die "beltrami run $out/beltrami.yaml failed"
jq '.jobs[0] | .seconds - (.report.load_s // 0) - (.report.write_s // 0) - (.report.inter_scan_s // 0)' \
    "$out/beltrami_run.json" > "$out/beltrami.seconds"

methods=(noisy beltrami)
for m in jet bilateral mls; do
    echo "compare.sh: $m" >&2
    if "$here/run.sh" "$m" "$out/noisy.ply" "$out/$m.ply" --threads "$THREADS" 2> "$out/$m.log"; then
        awk '/^seconds:/ { print $2 }' "$out/$m.log" > "$out/$m.seconds"
        grep -v -e '^[a-z_]*seconds:' "$out/$m.log" | sed 's/^/    /' >&2 || true
        methods+=("$m")
    else
        echo "compare.sh: $m failed:" >&2
        sed 's/^/    /' "$out/$m.log" >&2
    fi
done

eval_one() {  # method [extra eval args]
    local m="$1"; shift
    "$BELTRAMI" eval --pred "$out/$m.ply" --gt "$set_dir/gt.ply" --json "$out/$m.eval.json" "$@" \
        > "$out/$m.eval.txt" || die "beltrami eval on $out/$m.ply failed"
}
eval_one noisy
edge="$(jq -r '.near_edges.edge_distance // empty' "$out/noisy.eval.json")"
edge_args=()
[ -n "$edge" ] && edge_args=(--edge-distance "$edge")

q() { jq -r "$1 // \"nan\"" "$2"; }
n_rms="$(q .pred_to_gt.rms "$out/noisy.eval.json")"
n_edge="$(q .near_edges.pred_to_gt.rms "$out/noisy.eval.json")"
n_points="$(q .points "$out/noisy.eval.json")"
{
    echo "| method | points | mean move | RMS dist | RMS ÷ noisy | near-edge RMS ÷ noisy | P2M ×1e4 | Chamfer ×1e4 | seconds |"
    echo "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    for m in "${methods[@]}"; do
        [ "$m" = noisy ] || eval_one "$m" "${edge_args[@]}"
        j="$out/$m.eval.json"
        move="$("$here/build/peer_diff" "$out/noisy.ply" "$out/$m.ply" | awk '{ print $4 }')" ||
            die "$m.ply does not keep noisy.ply's points one for one"
        secs="-"
        [ -f "$out/$m.seconds" ] && secs="$(cat "$out/$m.seconds")"
        awk -v m="$m" -v pts="$(q .points "$j")" -v move="$move" -v rms="$(q .pred_to_gt.rms "$j")" \
            -v nrms="$n_rms" -v edge="$(q .near_edges.pred_to_gt.rms "$j")" -v nedge="$n_edge" \
            -v p2m="$(q .p2m_1e4 "$j")" -v cd="$(q .chamfer_l2_1e4 "$j")" -v secs="$secs" '
            function num(x) { return x != "nan" && x != "" }
            BEGIN {
                er = (num(edge) && num(nedge) && nedge > 0) ? sprintf("%.3f", edge / nedge) : "–"
                p = num(p2m) ? sprintf("%.4f", p2m) : "–"
                s = (secs == "-") ? "–" : sprintf("%.2f", secs)
                printf "| %s | %d | %.3e | %.3e | %.3f | %s | %s | %.3f | %s |\n",
                    m, pts, move, rms, rms / nrms, er, p, cd, s
            }'
        [ "$(q .points "$j")" = "$n_points" ] || echo "compare.sh: $m has $(q .points "$j") points, noisy $n_points" >&2
    done
} > "$out/table.md"
echo
echo "Set: $set_dir; $n_points points; $THREADS threads; near-edge radius ${edge:-–} (noisy cloud's default)."
echo
cat "$out/table.md"
