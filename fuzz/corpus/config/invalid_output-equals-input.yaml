# expect: 8: jobs[0].output.merged: is the same file as input scan `scan_a`
# Outputs are compared with inputs after resolving `.` and `..`.
version: 1
jobs:
  - name: clobber
    scans: [{ path: data/scan_a.ply }]
    output:
      merged: ./out/../data/scan_a.ply
