# Three of the Stanford bunny's range scans (bun000, bun045, bun315) as one E57 file,
# each a Data3D with its pose from bun.conf (data/bunny3.e57, written by
# `cargo run --release --example format_examples`). docs/formats.md walks through it.
#
# Run from anywhere: relative paths resolve against this file's folder, so the results
# land in configs/out/bunny3/.
version: 1

params:
  noise_sigma: auto   # about 0.05 mm here (the scans are in metres)

jobs:
  - name: bunny3
    e57: ../data/bunny3.e57   # every Data3D is one scan (a channel), posed by its pose
    # scans: [bun000, bun315] # optional: pick Data3D by name or 0-based index
    denoise: all
    output:
      e57: out/bunny3/denoised.e57     # the same three Data3D, names and poses, denoised
      merged: out/bunny3/denoised.ply  # all points in the file's (world) frame
