# expect: 7: jobs[0].params.flow.fidelity: expected a number ≥ 0, got -0.1
# A negative fidelity weight would push points away from the data.
version: 1
jobs:
  - name: fidelity
    scans: [{ path: scan_a.ply }]
    params: { flow: { fidelity: -0.1 } }
    output: { merged: out/fidelity.ply }
