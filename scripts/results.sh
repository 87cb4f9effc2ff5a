#!/bin/sh
# Regenerates the results table (examples/results_table.rs); arguments go to the example.
#   scripts/results.sh --quick                        # about a minute, to stdout
#   scripts/results.sh --real-bunny --out docs/results.md   # the full table, ~40 min
#   scripts/results.sh --help
exec cargo run --release --manifest-path "$(dirname "$0")/../Cargo.toml" \
    --example results_table -- "$@"
