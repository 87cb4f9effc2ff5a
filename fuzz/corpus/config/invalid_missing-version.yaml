# expect: 3: version: missing required field `version`
# `version: 1` is required.
params:
  noise_sigma: auto
jobs:
  - name: unversioned
    scans: [{ path: scan_a.ply }]
    output: { merged: out/unversioned.ply }
