# Three overlapping synthetic flight strips of a rolling terrain in survey coordinates
# (data/strips.laz, written by `cargo run --release --example format_examples`), one
# point_source_id each. docs/formats.md walks through it.
#
# Run from anywhere: relative paths resolve against this file's folder, so the results
# land in configs/out/strips/.
version: 1

params:
  noise_sigma: 0.02   # metres: the strips' simulated height noise
  flow:
    direction: normal # strips have no sensor position (the pose is the identity): move along the normal

jobs:
  - name: strips
    las: ../data/strips.laz   # every point_source_id is one scan (a channel)
    scans: [101, 102, 103]    # optional: pick strips by point_source_id or name (strips-101)
    denoise: all
    output:
      las: out/strips/denoised.laz     # every record as read, X Y Z denoised
      merged: out/strips/denoised.ply  # all points, survey coordinates, double precision
