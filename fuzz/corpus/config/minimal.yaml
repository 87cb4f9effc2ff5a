version: 1
jobs:
  - name: a
    scans: [ { path: a.ply } ]
    output: { merged: out/a.ply }
