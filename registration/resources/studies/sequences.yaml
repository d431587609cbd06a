# Sequences: scan-to-scan odometry (ours) against KISS-ICP's whole pipeline, on the ACES log (2D) and
# on a simulated 3D LiDAR drive (exact ground truth). Trajectories go to trajectories/ in KITTI and TUM.
# Run: registration study studies/sequences.yaml [--limit 50]   (limit = frames per sequence)
name: sequences
kind: sequence
description: >
  ACES: 1500 consecutive scans from the start of the robot's motion (scan 126 on), registered
  scan-to-scan from the odometry increment. The log's poses are its wheel odometry, so ATE and RPE
  there measure the disagreement with odometry, not the error; the reference relations of Kümmerle
  et al. (2009) that fall inside the sequence are ground truth and are scored too. KISS-ICP runs on
  the scans lifted to z = 0 (it works; its pose is projected back to SE(2)). sim-street: a
  32-beam LiDAR drive of 120 frames, 1 m apart, with exact poses (registration.simulate). On that
  street of box buildings and flat ground, point-to-point registration (KISS-ICP's, and our own
  point_to_point run for comparison) finds only a fraction of the forward motion; point-to-plane and
  GICP do not have that problem.
seed: 0
threads: 1
rpe_delta: 5.0

datasets:
  - name: aces
    kind: carmen
    log: ../data/carmen-2d/aces.clf.bz2
    relations: ../data/carmen-2d/aces.relations
    start: 126
    frames: 1500
    max_range: 50.0
    init: odometry
    rpe_delta: 2.0
  - name: sim-street
    kind: folder
    simulate: {frames: 120, seed: 3, step: 1.0, beams: 32, cols: 900}
    voxel_size: 0.25
    init: constant_velocity
    rpe_delta: 10.0

methods:
  - {name: ours-p2line, config: scan2d_robust, datasets: [aces]}
  - {name: ours-gicp-2d, variant: gicp, datasets: [aces]}
  - {name: ours-p2plane, config: point_to_plane, datasets: ["sim-*"]}
  - {name: ours-gicp, config: gicp, datasets: ["sim-*"]}
  - {name: ours-p2point, variant: point_to_point, datasets: ["sim-*"]}   # point-to-point, like KISS-ICP
  - name: kiss-icp
    baseline: kiss_icp
    options: {max_range: 100.0}
    by_dataset: {aces: {options: {max_range: 50.0}}}
