version: 1
jobs:
  - name: bunny
    stanford_conf: bun.conf
    denoise: all
    output: { merged: out/bunny.ply }
