# Scans listed one by one, with the two pose forms.
#
# These are four of the Stanford bunny scans with their poses from
# data/bunny/bun.conf written out by hand. Both forms map a scan's sensor frame
# to the world frame: p_world = R·p + t.
#
# Note the quaternion: config quaternions use the standard convention R(q) and
# are written [x, y, z, w]. Stanford .conf files rotate by the *conjugate*, so
# bun.conf's `bun045.ply ... 0.00548449 -0.294635 -0.0038555 0.955586` becomes
# [-0.00548449, 0.294635, 0.0038555, 0.955586] here (x, y, z negated).
version: 1

params:
  noise_sigma: auto

jobs:
  - name: bunny-four
    scans:
      # No pose: the identity (bun000 defines the bunny's world frame).
      - { path: ../data/bunny/bun000.ply }

      # Translation + quaternion [x, y, z, w]; unit length is not required
      # (the quaternion is normalised), zero length is an error.
      - path: ../data/bunny/bun045.ply
        translation: [-0.0520211, -0.000383981, -0.0109223]
        quaternion: [-0.00548449, 0.294635, 0.0038555, 0.955586]

      # Row-major 4x4 matrix [R t; 0 0 0 1]. R must be a rotation
      # (orthonormal, det +1, to 1e-6) and the last row exactly 0 0 0 1.
      - path: ../data/bunny/bun090.ply
        matrix: [-0.003101617164,  0.000374928708,  0.999995119688,  2.20761e-05,
                 -0.001326438461,  0.999999048443, -0.000379044305, -3.34606e-05,
                 -0.99999431025,  -0.001327607638, -0.003101116893, -7.20881e-05,
                  0,               0,               0,               1]

      # A name other than the file stem, and a channel weight.
      - path: ../data/bunny/top2.ply
        name: top
        weight: 0.5
        matrix: [ 0.945808273869,  0.014738571563,  0.32439094252,  -0.0530127,
                 -0.221924342491, -0.69993399405,   0.678853437925,  0.138516,
                  0.237057578007, -0.714055444963, -0.658732514932,  0.0990356,
                  0,               0,               0,               1]

    # Denoise two of the four; the other two still take part as channels.
    denoise: [bun045, 2]
    output:
      per_scan_dir: out/bunny-four     # out/bunny-four/bun045.ply and bun090.ply, each in its sensor frame
