# expect: 5: params.neighbors.k_min: expected at least 3, got 2
# A plane (and a normal) needs at least three points.
version: 1
params:
  neighbors: { k_min: 2 }
jobs:
  - name: kmin
    scans: [{ path: scan_a.ply }]
    output: { merged: out/kmin.ply }
