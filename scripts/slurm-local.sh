#!/usr/bin/env bash
# Stands up a one-node Slurm cluster on this machine (Debian's slurm-wlm and munge, the
# daemons started directly as root, no systemd), runs the bundled bunny (configs/bunny.yaml)
# as a tiled job on it, one tile per work unit, as a job array (one `run --shard K/N` per
# task) plus a dependent `merge` job, and checks the merged outputs byte for byte against
# one single-process `beltrami run` of the untiled bunny.
#
#   sudo scripts/slurm-local.sh            # exits non-zero on any mismatch or failure
#
# Environment: TASKS (array size, at least 4, default 4), TILE (the tiles' cube edge in
# metres, default 1: the grid's planes through the local origin cut the bunny into 4 tiles),
# WAIT (seconds to wait for a Slurm job, default 3600), RERUN=0 (skip losing one task's
# tile and rerunning that task alone), WORK (folder for the runs, default a new temporary
# one), KEEP_SLURM=1 (leave the daemons running at the end). CARGO_TARGET_DIR and
# CARGO_BUILD_JOBS are honoured for the build. Each bunny tile's halo covers most of the
# bunny, so a tile costs most of a whole bunny job (about 70 % with the halo's taper).
# Optional: not part of .ci/run. See docs/cluster.md.
set -euo pipefail

TASKS=${TASKS:-4}
TILE=${TILE:-1}
WAIT=${WAIT:-3600}
RERUN=${RERUN:-1}
repo=$(cd "$(dirname "$0")/.." && pwd)
say() { printf 'slurm-local: %s\n' "$*" >&2; }
die() { say "FAIL: $*"; exit 1; }

[ "$(id -u)" = 0 ] || die "run as root (it installs packages and starts slurmctld, slurmd and munged)"

# --- packages -----------------------------------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q slurm-wlm munge >/dev/null
fi
say "$(slurmctld -V)"

# --- munge --------------------------------------------------------------------------------
host=$(hostname)
started=()
cleanup() {
    if [ "${KEEP_SLURM:-0}" != 1 ]; then
        for pidfile in "${started[@]}"; do
            if [ -s "$pidfile" ]; then
                kill "$(cat "$pidfile")" 2>/dev/null || true
            fi
        done
    fi
}
trap cleanup EXIT

if [ ! -s /etc/munge/munge.key ]; then
    mkdir -p /etc/munge
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown munge:munge /etc/munge/munge.key
chmod 400 /etc/munge/munge.key
mkdir -p /run/munge /var/lib/munge /var/log/munge
chown munge:munge /run/munge /var/lib/munge /var/log/munge
if ! munge -n >/dev/null 2>&1; then
    say "starting munged"
    runuser -u munge -- /usr/sbin/munged
    started+=(/run/munge/munged.pid)
    for _ in $(seq 50); do munge -n >/dev/null 2>&1 && break; sleep 0.1; done
    munge -n | unmunge >/dev/null || die "munged does not answer"
fi

# --- slurm --------------------------------------------------------------------------------
conf_dir=/etc/slurm
mkdir -p "$conf_dir" /var/spool/slurmctld /var/spool/slurmd /var/log/slurm
if ! scontrol ping 2>/dev/null | grep -q UP; then
    cat >"$conf_dir/slurm.conf" <<EOF
# Written by beltrami's scripts/slurm-local.sh: one node, daemons run as root.
ClusterName=beltrami-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName=$host CPUs=$(nproc) State=UNKNOWN
PartitionName=local Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
    say "starting slurmctld and slurmd (node $host, $(nproc) CPUs)"
    slurmctld
    started+=(/run/slurmctld.pid)
    slurmd
    started+=(/run/slurmd.pid)
fi
for _ in $(seq 60); do
    state=$(sinfo -h -n "$host" -o %T 2>/dev/null | head -1 || true)
    case "$state" in
        idle*|mixed*|allocated*) break ;;
        down*|drain*) scontrol update nodename="$host" state=resume 2>/dev/null || true ;;
    esac
    sleep 1
done
case "$state" in idle*|mixed*|allocated*) ;; *) die "node $host is '$state', not idle (see /var/log/slurm/)";; esac
say "node $host is $state"

# --- beltrami -----------------------------------------------------------------------------
say "building beltrami (release)"
(cd "$repo" && cargo build --release --locked --quiet)
bin="${CARGO_TARGET_DIR:-$repo/target}/release/beltrami"
case "$bin" in /*) ;; *) bin="$repo/$bin" ;; esac
[ -x "$bin" ] || die "no binary at $bin"

# --- the bunny, tiled --------------------------------------------------------------------
# The work folder must be on a file system that every task sees at the same path: here,
# one node, any local folder.
work=${WORK:-$(mktemp -d /tmp/beltrami-slurm.XXXXXX)}
mkdir -p "$work/ref" "$work/sharded"
chmod 755 "$work"
say "work folder $work"
# configs/bunny.yaml twice, its scans by absolute path, outputs under each tree's out/:
# ref/ untiled for the single-process run, sharded/ tiled (cubes of edge TILE metres on a
# grid from the job's local origin) for the array.
conf=$repo/data/bunny/bun.conf
sed -e "s#stanford_conf: ../data/bunny/bun.conf#stanford_conf: $conf#" \
    "$repo/configs/bunny.yaml" >"$work/ref/bunny.yaml"
sed -e "s#stanford_conf: ../data/bunny/bun.conf#stanford_conf: $conf#" \
    -e "s#^    denoise: all\$#&\n    tiles: { size: $TILE }#" \
    "$repo/configs/bunny.yaml" >"$work/sharded/bunny.yaml"
grep -q "stanford_conf: $conf" "$work/ref/bunny.yaml" || die "cannot point the config at $conf"
grep -q "tiles: { size: $TILE }" "$work/sharded/bunny.yaml" || die "cannot add tiles to the config"
"$bin" check "$work/sharded/bunny.yaml" >/dev/null || die "the tiled config does not check (see: $bin check $work/sharded/bunny.yaml)"
# A shard beyond every unit runs nothing and says how many units (tiles) there are.
units=$("$bin" run "$work/sharded/bunny.yaml" --shard 1000000/1000000 2>&1 |
    sed -n 's#^shard [0-9/]*: 0 of \([0-9]*\) work units.*#\1#p')
[ -n "$units" ] && [ "$units" -ge 4 ] || die "the tiled bunny has '${units:-?}' tiles, fewer than 4 (TILE=$TILE)"
[ "$TASKS" -ge 4 ] || die "TASKS=$TASKS: the check wants an array of at least 4 tasks"
say "tiled bunny: $units tiles (tiles: { size: $TILE }), $TASKS array tasks"

say "reference: one single-process untiled run"
clock=$SECONDS
"$bin" run "$work/ref/bunny.yaml" --quiet --report "$work/ref/report.json"
say "reference took $((SECONDS - clock)) s"

# --- the array and the merge (the scripts of docs/cluster.md) -----------------------------
cat >"$work/shard.sbatch" <<EOF
#!/bin/bash
#SBATCH --job-name=beltrami-shard
#SBATCH --array=1-$TASKS
#SBATCH --cpus-per-task=1
#SBATCH --output=$work/logs/shard-%A_%a.out
set -euo pipefail
exec "$bin" run "$work/sharded/bunny.yaml" \\
    --shard "\$SLURM_ARRAY_TASK_ID/\${SHARDS:-\$SLURM_ARRAY_TASK_COUNT}" \\
    --threads "\${SLURM_CPUS_PER_TASK:-1}" \\
    --report "$work/logs/shard-\$SLURM_ARRAY_TASK_ID.json"
EOF
cat >"$work/merge.sbatch" <<EOF
#!/bin/bash
#SBATCH --job-name=beltrami-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=$work/logs/merge-%j.out
set -euo pipefail
exec "$bin" merge "$work/sharded/bunny.yaml" --report "$work/sharded/report.json"
EOF
mkdir -p "$work/logs"
array=$(sbatch --parsable "$work/shard.sbatch")
array=${array%%;*}
merge=$(sbatch --parsable --dependency=afterok:"$array" "$work/merge.sbatch")
merge=${merge%%;*}
say "submitted array job $array ($TASKS tasks) and merge job $merge (afterok:$array)"

job_state() { scontrol show job "$1" 2>/dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' | head -1; }
wait_for() { # waits until job $1 completes; fails if it or a job it depends on fails
    local deadline=$((SECONDS + WAIT)) state
    while :; do
        state=$(job_state "$1")
        case "$state" in
            COMPLETED) return 0 ;;
            FAILED|CANCELLED|TIMEOUT|NODE_FAIL|OUT_OF_MEMORY|BOOT_FAIL|DEADLINE)
                cat "$work"/logs/*.out >&2 || true
                die "job $1 ended $state" ;;
            PENDING)
                if scontrol show job "$1" | grep -q 'Reason=DependencyNeverSatisfied'; then
                    cat "$work"/logs/*.out >&2 || true
                    die "a shard task failed: the dependency of job $1 can never be satisfied"
                fi ;;
        esac
        [ $SECONDS -lt $deadline ] || die "timed out waiting for job $1 (state '$state')"
        sleep 2
    done
}
wait_for "$merge"
for f in "$work"/logs/shard-*.out; do
    say "$(basename "$f"): $(grep -m1 '^shard ' "$f" || echo '?')"
done
say "merge log: $(tail -1 "$work"/logs/merge-*.out)"

# --- compare ------------------------------------------------------------------------------
compare() {
    local ref_files got_files n=0 f
    ref_files=$(cd "$work/ref/out" && find . -type f -not -path '*/.beltrami-parts/*' | sort)
    got_files=$(cd "$work/sharded/out" && find . -type f -not -path '*/.beltrami-parts/*' | sort)
    [ "$ref_files" = "$got_files" ] || die "the merged outputs are other files than the reference's:
$(diff <(echo "$ref_files") <(echo "$got_files"))"
    while IFS= read -r f; do
        cmp -s "$work/ref/out/$f" "$work/sharded/out/$f" || die "$f differs from the single-process run's"
        n=$((n + 1))
    done <<<"$ref_files"
    [ "$n" -ge 11 ] || die "only $n output files (the merged cloud and 10 scans expected)"
    statuses=$(grep -o '"status": "[a-z_]*"' "$work/sharded/report.json" | sort | uniq -c | tr -s ' ')
    say "merged report: $statuses"
    tile_lines=$(grep -c '"interior":' "$work/sharded/report.json" || true)
    [ "$tile_lines" = "$units" ] || die "the merged report has $tile_lines tile lines, not $units"
    say "OK: $n output files of the bunny, $units tiles from $TASKS array tasks + merge, are byte-identical to the single-process untiled run"
}
compare

# --- rerun one task (docs/cluster.md, "Rerunning a failed task") --------------------------
# Lose unit 1's work (the second tile's partial report; task 2 holds it), see merge refuse
# naming the tile, rerun task 2 alone, merge again.
[ "$RERUN" = 1 ] || { say "RERUN=0: not rerunning a task"; exit 0; }
# (grep -l, not a loop ending in a failed grep: under pipefail that stopped the script.)
lost=$(grep -l '"index": 1,' "$work"/sharded/out/bunny/.beltrami-parts/*.tile_*.unit.json | head -1 || true)
[ -n "$lost" ] || die "no partial report of tile 1"
rm "$lost"
if "$bin" merge "$work/sharded/bunny.yaml" 2>"$work/logs/refused.txt"; then
    die "merge succeeded with tile 1's partial results missing"
fi
grep -q "unit 1 (job 'bunny', tile \[" "$work/logs/refused.txt" || die "merge did not name the missing tile: $(cat "$work/logs/refused.txt")"
say "merge refused as it should: $(sed -n 2p "$work/logs/refused.txt" | sed 's/^ *//')"
rerun=$(sbatch --parsable --array=2 --export=ALL,SHARDS="$TASKS" "$work/shard.sbatch")
rerun=${rerun%%;*}
merge=$(sbatch --parsable --dependency=afterok:"$rerun" "$work/merge.sbatch")
merge=${merge%%;*}
say "resubmitted task 2 of $TASKS as job $rerun, merge job $merge"
wait_for "$merge"
say "rerun log: $(grep -m1 '^shard ' "$work/logs/shard-${rerun}_2.out")"
compare
