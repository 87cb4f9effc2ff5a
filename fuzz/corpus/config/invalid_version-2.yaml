# expect: 3: version: unsupported config version 2
# Only schema version 1 exists.
version: 2
jobs:
  - name: future
    scans: [{ path: scan_a.ply }]
    output: { merged: out/future.ply }
