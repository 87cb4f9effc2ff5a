# expect: 9: jobs[0].params.flow.dt: expected in (0, 0.25] (the explicit scheme's stability bound), got 0.3
# The explicit scheme is only stable for dt ≤ 0.25.
version: 1
jobs:
  - name: dt
    scans: [{ path: scan_a.ply }]
    params:
      flow:
        dt: 0.3
    output: { merged: out/dt.ply }
