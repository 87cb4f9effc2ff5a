# expect: 6: -: invalid YAML: unclosed bracket
# Broken YAML (an unclosed flow sequence): reported alone, with the parser's location.
version: 1
jobs:
  - name: broken
    scans: [{ path: scan_a.ply },
    output: { merged: out/broken.ply }
