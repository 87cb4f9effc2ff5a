# expect: 7: jobs[0].denoise[0]: scan index 2 is out of range; this job has 2 scans (indices 0 to 1)
# Indices are 0-based.
version: 1
jobs:
  - name: index
    scans: [{ path: scan_a.ply }, { path: scan_b.ply }]
    denoise: [2]
    output: { merged: out/index.ply }
