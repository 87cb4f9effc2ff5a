# Denoise the ten registered range scans of the Stanford bunny
# (data/bunny, poses from the repository's bun.conf) as ten channels.
#
# Run from anywhere: relative paths resolve against this file's folder, so the
# results land in configs/out/bunny/.
version: 1

params:
  # Estimated per job from local fit residuals (docs/sigma.md): about 0.05 mm here. The
  # bunny scans are in metres (the model is about 0.15 m tall); give a number to override.
  noise_sigma: auto

jobs:
  - name: bunny
    # bmesh lines in file order: bun000 bun045 bun090 bun180 bun270 top2 top3
    # bun315 chin ear_back. Scan names are the file stems.
    stanford_conf: ../data/bunny/bun.conf
    denoise: all
    output:
      merged: out/bunny/denoised.ply      # all ten scans, world frame
      per_scan_dir: out/bunny/scans       # out/bunny/scans/bun000.ply, ... in each sensor frame
      ascii: false                        # binary little endian
