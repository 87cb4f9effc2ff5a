# expect: 8: jobs[0].scans[0].matrix: rotation is not orthonormal with determinant +1
# Poses must be rigid: this matrix scales x by 2.
version: 1
jobs:
  - name: scaled
    scans:
      - path: scan_a.ply
        matrix: [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]
    output: { merged: out/scaled.ply }
