#!/bin/sh
# End-to-end benchmark (examples/bench_e2e.rs, docs/performance.md); arguments go to the example.
#   scripts/bench.sh                              # 100k and 1M points, 1 and 2 threads
#   scripts/bench.sh --sizes 10m --threads 2      # the 10 M-point set
#   scripts/bench.sh --bunny --sizes none         # the bundled bunny job
#   cargo bench --bench kernel                    # the per-point kernel
set -e
cd "$(dirname "$0")/.."
cargo build --release --quiet
exec cargo run --release --quiet --example bench_e2e -- "$@"
