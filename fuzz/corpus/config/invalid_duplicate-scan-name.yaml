# expect: 8: jobs[0].scans[1].path: duplicate scan name `scan_a` (scans[1] and scans[0])
# Scan names (default: the file stem) must be unique within a job.
version: 1
jobs:
  - name: twins
    scans:
      - path: left/scan_a.ply
      - path: right/scan_a.ply
    output: { per_scan_dir: out/twins }
