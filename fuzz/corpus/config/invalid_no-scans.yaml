# expect: 5: jobs[0].scans: a job needs at least one scan
# Neither stanford_conf nor scans.
version: 1
jobs:
  - name: empty
    output: { merged: out/empty.ply }
