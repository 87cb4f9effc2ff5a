# expect: 8: jobs[0].params.grid.windw: unknown field `windw` (did you mean `window`?)
# A misspelt key is refused with its place, not ignored.
version: 1
jobs:
  - name: typo
    scans: [{ path: scan_a.ply }]
    params:
      grid: { size: 21, windw: 7 }
    output: { merged: out/typo.ply }
