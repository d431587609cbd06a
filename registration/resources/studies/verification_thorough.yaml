# Verification calibration, thorough mode (swap + restarts on top of the cheap signals), on a subset of
# the verification study's runs: the same datasets, methods and levels, fewer pairs and guesses.
# Verification calibration: labelled registrations (right / wrong from ground truth) from guesses that
# produce plenty of wrong results, for every method of ours and the peers; every estimate is judged by
# the same diagnostics + verification, so the report holds the verdict's confusion matrix, false-accept
# and false-reject rates per dataset, and a ROC curve per signal.
# Run: registration study verification_thorough [--limit 1]   (CI: a reduced run; scripts/run_studies.py: full)
name: verification_thorough
kind: pairs
description: >
  Labelled registrations for the verdict: ACES 2D relations from guesses 0.3 m / 10 deg and 1 m / 30 deg
  around the reference relation; the 64-beam LiDAR pair and four simulated street pairs (exact truth)
  from guesses up to 4 m / 90 deg; the Stanford bunny scans (six ordered pairs of bun000 / bun045 /
  bun090 and PCL's bun0 / bun4) from guesses around the identity. A run is right within 0.1 m / 1 deg
  (object scans: 2 mm / 1 deg), grossly wrong beyond three times that.
seed: 1611
samples: 4
threads: 1
levels:
  near: {translation: 1.0, rotation_deg: 10.0}
  mid: {translation: 2.0, rotation_deg: 30.0}
  far: {translation: 4.0, rotation_deg: 90.0}
success: {t_ok: 0.1, r_ok: 1.0}

x-aces: &aces_levels
  medium: {translation: 0.3, rotation_deg: 10.0}
  hard: {translation: 1.0, rotation_deg: 30.0}
x-bunny: &bunny
  kind: bunny_conf
  conf: ../data/bunny-scans/bun.conf
  init: identity
  voxel_size: 0.005
  levels:
    near: {translation: 0.005, rotation_deg: 5.0}
    far: {translation: 0.02, rotation_deg: 20.0}
  success: {t_ok: 0.002, r_ok: 1.0}
  diagnostics: {variant: point_to_plane, max_correspondence_distance: 0.01, kernel: none,
                verify: {mode: thorough, sensor_origin: none}}
x-street: &street
  kind: simulated_pair
  beams: 32
  cols: 900
  voxel_size: 0.25
  diagnostics: {variant: point_to_plane, max_correspondence_distance: 1.0, kernel: none, verify: {mode: thorough}}

datasets:
  - name: aces
    kind: relations
    log: ../data/carmen-2d/aces.clf.bz2
    relations: ../data/carmen-2d/aces.relations
    max_dt: 5.0
    max_range: 50.0
    every: 16
    init: truth
    levels: *aces_levels
    diagnostics: {config: scan2d_robust, verify: {mode: thorough}}
  - name: lidar-pair
    kind: pair
    source: ../data/lidar-pair/source.ply
    target: ../data/lidar-pair/target.ply
    truth: ../data/lidar-pair/T_target_source.txt
    voxel_size: 0.25
    diagnostics: {variant: point_to_plane, max_correspondence_distance: 1.0, kernel: none, verify: {mode: thorough}}
  - {name: sim-street.1, seed: 1, <<: *street}
  - {name: sim-street.2, seed: 2, <<: *street}
  - {name: bunny.045-000, source: ../data/bunny-scans/bun045.ply.xz, target: ../data/bunny-scans/bun000.ply.xz, <<: *bunny}
  - {name: bunny.000-045, source: ../data/bunny-scans/bun000.ply.xz, target: ../data/bunny-scans/bun045.ply.xz, <<: *bunny}
  - {name: bunny.090-045, source: ../data/bunny-scans/bun090.ply.xz, target: ../data/bunny-scans/bun045.ply.xz, <<: *bunny}
  - {name: bunny.045-090, source: ../data/bunny-scans/bun045.ply.xz, target: ../data/bunny-scans/bun090.ply.xz, <<: *bunny}
  - {name: bunny.090-000, source: ../data/bunny-scans/bun090.ply.xz, target: ../data/bunny-scans/bun000.ply.xz, <<: *bunny}
  - {name: bunny.000-090, source: ../data/bunny-scans/bun000.ply.xz, target: ../data/bunny-scans/bun090.ply.xz, <<: *bunny}

x-bunny-p2plane: &bunny_p2plane {voxel_size: [0.03, 0.015, 0.005], max_correspondence_distance: 0.01,
                                  kernel: huber, kernel_scale_min: 0.0002, max_iterations: 100}
x-bunny-gicp: &bunny_gicp {voxel_size: [0.03, 0.015, 0.005], max_correspondence_distance: 0.01,
                            max_iterations: 100}

methods:
  # --- ours, 2D
  - {name: ours-p2line, variant: point_to_line, datasets: [aces]}
  - {name: ours-p2point, variant: point_to_point, datasets: [aces]}
  - {name: ours-gicp-2d, variant: gicp, datasets: [aces]}
  - {name: ours-coarse-to-fine, config: scan2d_coarse_to_fine, datasets: [aces]}
  # --- ours, 3D (object scans: the object-scale preset and scaled options)
  - {name: ours-p2plane, config: point_to_plane, datasets: ["lidar-*", "sim-*", "bunny*"],
     by_dataset: {"bunny*": {options: *bunny_p2plane}}}
  - {name: ours-robust, config: point_to_plane_robust, datasets: ["lidar-*", "sim-*", "bunny*"],
     by_dataset: {"bunny*": {config: partial_overlap_3d}}}
  - {name: ours-gicp, config: gicp, datasets: ["lidar-*", "sim-*", "bunny*"],
     by_dataset: {"bunny*": {options: *bunny_gicp}}}
  - {name: ours-gicp-sg, config: gicp, backend: small_gicp, datasets: ["lidar-*", "sim-*", "bunny*"],
     by_dataset: {"bunny*": {options: *bunny_gicp}}}
  # --- peers, called directly
  - name: kiss-icp
    baseline: kiss_icp
    options: {threshold: perturbation}
    by_dataset:
      aces: {options: {max_range: 50.0}}
      "bunny*": {options: {max_range: 0.3, voxel_size: 0.005, initial_threshold: 0.02, min_motion_th: 0.001}}
  - name: open3d-p2plane
    baseline: open3d_point_to_plane
    options: {max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {aces: {options: {max_correspondence_distance: 0.5}},
                 "bunny*": {options: {max_correspondence_distance: 0.01}}}
  - name: small-gicp
    baseline: small_gicp
    options: {registration_type: GICP, max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {aces: {options: {max_correspondence_distance: 0.5, downsampling_resolution: 0.01}},
                 "bunny*": {options: {max_correspondence_distance: 0.01}}}
