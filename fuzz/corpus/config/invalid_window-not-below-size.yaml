# expect: 8: jobs[0].params.grid.window: expected at most grid.size − 4 = 17
# The centre update reads w + 2 nodes around the centre, so window ≤ size − 4.
version: 1
jobs:
  - name: window
    scans: [{ path: scan_a.ply }]
    params:
      grid: { size: 21, window: 21 }
    output: { merged: out/window.ply }
