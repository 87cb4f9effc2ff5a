# expect: 11: jobs[0].denoise[1]: unknown scan name `scan_c` (did you mean `scan_a`?); this job's scans are `scan_a`, `b`
# denoise entries must name scans of the job (names default to the file stem).
version: 1
jobs:
  - name: targets
    scans:
      - path: scan_a.ply
      - { path: scan_b.ply, name: b }
    denoise:
      - b
      - scan_c
    output: { merged: out/targets.ply }
