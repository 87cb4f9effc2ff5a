# expect: 5: jobs[0].name: job name `../escape` must not contain `/` or `\`
# Job names must be safe as file names, so they may not contain path separators.
version: 1
jobs:
  - name: ../escape
    scans: [{ path: scan_a.ply }]
    output: { merged: out/escape.ply }
