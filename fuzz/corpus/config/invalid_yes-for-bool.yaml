# expect: 9: jobs[0].output.ascii: expected `true` or `false`, got `yes`
# Strict YAML 1.2 booleans: yes/no/on/off are strings, not booleans.
version: 1
jobs:
  - name: yes-bool
    scans: [{ path: scan_a.ply }]
    output:
      merged: out/yes-bool.ply
      ascii: yes
