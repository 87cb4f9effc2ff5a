# expect: 5: params.noise_sigma: expected a positive number of world units or `auto`, got -0.0005
# σ is a length; use `auto` to estimate it.
version: 1
params:
  noise_sigma: -0.0005
jobs:
  - name: sigma
    scans: [{ path: scan_a.ply }]
    output: { merged: out/sigma.ply }
