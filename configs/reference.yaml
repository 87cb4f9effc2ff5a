# Every key of a beltrami config (schema version 1), with its default value.
# docs/config.md describes each one; everything except `version`, the job's
# `name`, its scans and its `output` may be left out.
version: 1                        # required; the only version is 1

params:                           # defaults for every job; a job's own `params` override them field by field
  noise_sigma: auto               # noise level σ in world units (> 0), or `auto` to estimate it per job
  neighbors:
    k_min: 16                     # minimum neighbours per neighbourhood, ≥ 3; r_kmin is the mean k_min-th neighbour distance
    k_max: 96                     # most neighbours taken from one scan (Eq. 9 clamp), k_min to 4096
    radius_sigmas: 5.0            # R = max(radius_sigmas · σ, r_kmin) (Eq. 8), > 0
    thin_parts: auto              # separate | off | auto: leave out the far side of a thin wall (auto: single unstructured clouds)
    slabs: false                  # true: a single cloud's walls 2–3.5 σ thick go onto their faces first (docs/algorithm.md)
    adaptive_radius: auto         # on | off | auto: smaller fits (0.5 R … R, never below r_kmin) where the surface has relief finer than R (auto: registered sets)
    relief_kernel: 0.6            # where the adaptive radius shrinks the fits, samples weigh exp(−(ρ/(0.6 R))²) in the quadric fits; 0: unweighted
  grid:
    size: 21                      # nodes per side M of the local height-map grid over [−R, R], odd, 5 to 201
    window: 7                     # patch window W = 2w + 1 (Eq. 1), odd, ≤ size − 4
    interpolation: linear         # resampling onto the grid: linear (Delaunay, reference) | splat (Gaussian)
    triangulation: auto           # linear's triangles: scan (each scan's own, once per job) | point (per point and iteration) | auto (scan for registered sets)
  flow:
    beta: 6.0                     # dimensionless edge weight β (Eq. 3), ≥ 0
    dt: 0.25                      # time step in grid units, in (0, 0.25]
    iterations: 10                # number of Jacobi iterations (smoothing strength), 0 to 100000
    update: consensus             # own (the paper's: only the own scan evolves) | consensus (weighted mean over channels)
    consensus_heights: quadric    # other scans' centre heights in consensus: quadric (local fit) | interpolated (grid value)
    own_height: quadric           # the own scan's centre height with quadric heights: quadric (its fit) | point (the point itself)
    fidelity: 0.3                 # weight λ ≥ 0 of the data term −λ(I − I⁰)
    tol: 0.0                      # stop early when max |δ| < tol · σ, ≥ 0; 0 never stops early
    direction: auto               # normal (Eq. 11) | line_of_sight (along the ray from the scan's sensor) | auto (line_of_sight where the pose's translation looks like the sensor)
  normals:
    method: robust                # robust (Fleishman et al. 2005, default) | pca (smallest covariance eigenvector)
    seed: 0                       # job seed for robust, 0 to 2^64 − 1
    subsets: 8                    # robust: random candidate planes per point, 1 to 1000
    subset_size: 3                # robust: points per candidate, the point included, 3 to 32
    threshold: 2.5                # robust: inlier threshold in robust σ (never below σ), 1 to 10
    inliers_only: true            # robust: resample only the inliers (edge-aware)
    crease_angle: 40              # degrees; neighbours whose normal is further off leave the fits (90: none)
    crease_sharpen: auto          # on | off | auto (on for registered sets, off for one unstructured cloud): a normals pass first, sharpened normals
    crease_filter_rounds: 20      # mode-seeking steps that sharpen the normals the crease test compares (0: none)
    crease_filter_smooth: 5       # then rounds of the same filter over the whole cloud (0: none)
    crease_filter_angle: 20       # degrees; the filter's scale (a normal this far off weighs 1/e)
    crease_snap: auto             # on | off | auto (on for registered sets, off for one unstructured cloud): a point landing past a crease goes to its two faces' planes
  non_finite: fail                # NaN/infinite input coordinates: fail (refuse the scan) | drop (drop them, with a warning)
  fusion:
    mode: robust                  # robust (Tukey biweight of all scans' heights on max(σ, scale)) | guarded (each height refused beyond 3σ of the point)
    scale: auto                   # the scans' disagreement in world units (≥ 0), or auto (measured where they overlap)
    cutoff: 4.685                 # robust: a height beyond cutoff · scale from the estimate gets weight 0, 1 to 20
    incidence: false              # true: weigh each scan's height by |cos| of its viewing angle (VRIP)
  registration: auto              # off | rigid | warp | rigid_warp | auto (rigid or warp, whichever explains the overlaps better; applied only when it lowers their distance to ≤ 0.8)

jobs:                             # required, at least one
  - name: reference               # required, unique; letters, digits, `_`, `-`, `.` and the like (used in file names)
    stanford_conf: ../data/bunny/bun.conf   # optional Stanford .conf; its scans come first, named by file stem
    # Instead of stanford_conf and scans (docs/formats.md):
    #   e57: scans.e57            # every Data3D of an E57 file is a scan, posed by its pose
    #   las: strips.laz           # every point_source_id of a LAS/LAZ file is a scan (identity pose)
    #   scans: [0, Station_2]     # with e57 or las: optional, the file's scans by name or 0-based index (LAS: point_source_id)
    scans:                        # optional list (stanford_conf, scans, or both; at least one scan in all)
      - path: ../data/bunny/bun_zipper.ply  # required; relative to this file's folder (here: the reconstructed model, as an extra channel)
        name: zipper              # optional, default the file stem; unique within the job
        weight: 1.0               # optional channel weight, > 0 (default: none given)
        # pose (optional, default identity), one of:
        #   matrix: [r00, r01, r02, tx,  r10, r11, r12, ty,  r20, r21, r22, tz,  0, 0, 0, 1]   # row-major 4x4
        #   translation: [tx, ty, tz] and quaternion: [qx, qy, qz, qw]   # p_world = R(q)·p + t
        translation: [0.0, 0.0, 0.0]
        quaternion: [0.0, 0.0, 0.0, 1.0]
    denoise: all                  # all | list of scan names and/or 0-based indices into the job's scans
    params: {}                    # optional, same keys as the top-level params; overrides them for this job
    output:                       # required; at least one of merged, per_scan_dir, poses, e57 and las
      merged: out/reference/denoised.ply   # all denoised target points, world frame
      per_scan_dir: out/reference/scans    # one <scan name>.ply per target scan, in its sensor frame
      ascii: false                # write ASCII PLY instead of binary little endian
      poses: out/reference/poses.yaml      # optional: this job's scans as a config, each pose corrected by the registration's rigid part (input poses when none was applied)
      # e57: out/reference/denoised.e57    # optional: every scan of the job in one E57 file, one Data3D each with its pose
      # las: out/reference/denoised.laz    # optional: every scan in one LAS (.las) or LAZ (.laz) file; all scans must come from LAS/LAZ
