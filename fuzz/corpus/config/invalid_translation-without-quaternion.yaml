# expect: 9: jobs[0].scans[1].translation: `translation` needs a `quaternion` too
# translation and quaternion come as a pair.
version: 1
jobs:
  - name: half-pose
    scans:
      - path: scan_a.ply
      - path: scan_b.ply
        translation: [0.1, 0, 0]
    output: { merged: out/half-pose.ply }
