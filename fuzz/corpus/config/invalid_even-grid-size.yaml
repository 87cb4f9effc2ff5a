# expect: 6: params.grid.size: expected an odd number from 5 to 201, got 20
# The grid needs a centre node, so its size is odd.
version: 1
params:
  grid:
    size: 20
    window: 7
jobs:
  - name: even
    scans: [{ path: scan_a.ply }]
    output: { merged: out/even.ply }
