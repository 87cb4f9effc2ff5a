# Two jobs in one config. Top-level `params` apply to both; each job may
# override any of them under its own `params` (merged field by field:
# built-in defaults <- top-level params <- job params).
version: 1

params:
  noise_sigma: auto
  flow: { iterations: 10, fidelity: 0.2 }
  grid: { size: 21, window: 7 }

jobs:
  # All ten bunny scans, the paper's update (only the own scan's height evolves).
  - name: bunny-own
    stanford_conf: ../data/bunny/bun.conf
    denoise: all
    params:
      flow: { update: own, iterations: 20 }    # iterations 20 here; fidelity stays 0.2
    output:
      merged: out/batch/bunny-own.ply

  # Same registration, but only three scans are denoised; all ten are used as
  # channels. Stronger smoothing with a larger patch, and a known noise level.
  - name: bunny-front
    stanford_conf: ../data/bunny/bun.conf
    denoise: [bun000, bun045, 7]               # names or 0-based indices (7 is bun315)
    params:
      noise_sigma: 0.0003                      # metres
      grid: { size: 25, window: 9 }
      flow: { fidelity: 0.05 }                 # iterations stays 10 from the top level
      non_finite: drop                         # drop NaN/infinite points (with a warning) instead of refusing the scan
    output:
      merged: out/batch/bunny-front.ply
      per_scan_dir: out/batch/bunny-front
      ascii: true
