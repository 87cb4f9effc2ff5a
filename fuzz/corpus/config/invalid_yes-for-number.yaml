# expect: 9: jobs[0].params.flow.iterations: expected a non-negative integer, got the string `yes`
# `yes` is a string under strict booleans, so it is refused for a number field.
version: 1
jobs:
  - name: yes-number
    scans: [{ path: scan_a.ply }]
    params:
      flow:
        iterations: yes
    output: { merged: out/yes-number.ply }
