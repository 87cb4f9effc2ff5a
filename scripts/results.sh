#!/bin/sh
# Regenerates the results table (examples/results_table.rs); arguments go to the example.
#   scripts/results.sh --quick                               # 20-45 s here, to stdout
#   scripts/results.sh --real-bunny --out docs/results.md    # the table in docs/, 25-30 min here
#   scripts/results.sh --help
exec cargo run --release --manifest-path "$(dirname "$0")/../Cargo.toml" \
    --example results_table -- "$@"
