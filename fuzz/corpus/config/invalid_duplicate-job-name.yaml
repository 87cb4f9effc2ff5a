# expect: 8: jobs[1].name: duplicate job name `same` (first used at line 5, column 11)
# Job names must be unique.
version: 1
jobs:
  - name: same
    scans: [{ path: scan_a.ply }]
    output: { merged: out/one.ply }
  - name: same
    scans: [{ path: scan_b.ply }]
    output: { merged: out/two.ply }
