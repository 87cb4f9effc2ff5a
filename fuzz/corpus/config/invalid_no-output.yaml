# expect: 8: jobs[0].output: give at least one of `merged`
# A job must write something.
version: 1
jobs:
  - name: silent
    scans: [{ path: scan_a.ply }]
    output:
      ascii: true
