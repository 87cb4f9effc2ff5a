# expect: 8: jobs[0].scans[0].matrix: either as `matrix` or as `translation` + `quaternion`, not both
# Exactly one pose form per scan (or none, for the identity).
version: 1
jobs:
  - name: both
    scans:
      - path: scan_a.ply
        matrix: [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]
        translation: [0, 0, 0]
        quaternion: [0, 0, 0, 1]
    output: { merged: out/both.ply }
