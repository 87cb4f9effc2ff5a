version: 1
params: &p { noise_sigma: 0.02, flow: { iterations: 3 } }
jobs:
  - name: a
    params: *p
    scans: &s [ { path: a.ply } ]
    output: { merged: a.ply.out }
  - name: b
    scans: *s
    params: { <<: *p, non_finite: drop }
    output: { merged: b.out }
