# expect: 8: params.flow.dt: duplicate key `dt` (first given at line 6, column 5)
# A key given twice in one mapping is refused (which one should win?).
version: 1
params:
  flow:
    dt: 0.25
    beta: 2.0
    dt: 0.1
jobs:
  - name: dup-key
    scans: [{ path: scan_a.ply }]
    output: { merged: out/dup-key.ply }
