# expect: 6: params.neighbors.k_min: expected a non-negative integer, got the string `sixteen`
# Each field must have the right type.
version: 1
params:
  neighbors:
    k_min: sixteen
jobs:
  - name: wrong-type
    scans: [{ path: scan_a.ply }]
    output: { merged: out/wrong-type.ply }
