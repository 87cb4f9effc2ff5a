#!/usr/bin/env bash
# Fuzzes beltrami's parsers (PLY reader, YAML config loader, Stanford .conf reader) with
# cargo-fuzz, one target after the other, each for a bounded time. See docs/hardening.md.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]    # default: 300 s each, all three targets
#   scripts/fuzz.sh 60 ply                              # one minute of the PLY target only
#
# Needs a nightly toolchain and cargo-fuzz (`rustup toolchain install nightly`,
# `cargo install cargo-fuzz`). Environment:
#   FUZZ_NICE=N      niceness of the fuzzing processes (default 19; shared machines)
#   FUZZ_SANITIZER=S cargo-fuzz sanitizer: address (default), none, ...
#
# The committed seed corpus fuzz/corpus/<target>/ is only read; new inputs go to the
# work corpus fuzz/corpus-work/<target>/ (ignored by git). Crashes, timeouts and
# out-of-memory inputs are written to fuzz/artifacts/<target>/; the script stops at the
# first target that fails and prints how to reproduce. Each target's libFuzzer log goes
# to fuzz/logs/<target>.log (ignored by git); the last status line (#runs, cov, ft,
# corp, exec/s) is printed at the end.
#
# To add to the committed corpus the work-corpus inputs that reach new code, see
# docs/hardening.md ("Updating the corpus").
set -euo pipefail

cd "$(dirname "$0")/../fuzz"

seconds=${1:-300}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(ply config conf)
fi
case $seconds in
    '' | *[!0-9]*)
        echo "usage: $0 [SECONDS_PER_TARGET] [TARGET...]" >&2
        exit 2
        ;;
esac
niceness=${FUZZ_NICE:-19}
sanitizer=${FUZZ_SANITIZER:-address}

# Per-target libFuzzer options: input size, dictionary.
max_len() {
    case $1 in
        ply) echo 16384 ;;
        config) echo 8192 ;;
        *) echo 4096 ;;
    esac
}

mkdir -p logs
for t in "${targets[@]}"; do
    nice -n "$niceness" cargo +nightly fuzz build --sanitizer "$sanitizer" "$t"
done

status=0
for t in "${targets[@]}"; do
    mkdir -p "corpus-work/$t" "artifacts/$t"
    dict=()
    if [ -f "dicts/$t.dict" ]; then
        dict=("-dict=dicts/$t.dict")
    fi
    echo "== $t: $seconds s (log: fuzz/logs/$t.log)"
    start=$(date +%s)
    set +e
    nice -n "$niceness" cargo +nightly fuzz run --sanitizer "$sanitizer" "$t" \
        "corpus-work/$t" "corpus/$t" -- \
        -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=512 \
        -max_len="$(max_len "$t")" -print_final_stats=1 \
        "${dict[@]}" >"logs/$t.log" 2>&1
    rc=$?
    set -e
    end=$(date +%s)
    last=$(grep -E '^#[0-9]+' "logs/$t.log" | tail -n 1 || true)
    echo "   exit $rc after $((end - start)) s; last status: ${last:-none}"
    grep -E '^stat::' "logs/$t.log" || true
    if [ $rc -ne 0 ]; then
        status=$rc
        echo "   $t FAILED; artifacts:" >&2
        ls -l "artifacts/$t" >&2 || true
        echo "   reproduce: (cd fuzz && cargo +nightly fuzz run $t artifacts/$t/<file>)" >&2
        echo "   then add the input to fuzz/regressions/$t/ with a test (docs/hardening.md)" >&2
        break
    fi
done
exit $status
