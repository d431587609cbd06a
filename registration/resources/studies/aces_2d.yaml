# 2D: the ACES relations (Kümmerle et al. 2009) x our 2D variants and presets (+ peer libraries on the
# scans lifted to z = 0) x 3 perturbation levels around the reference relation.
# Run: registration study studies/aces_2d.yaml [--limit 2]   (CI: limit 2; scripts/run_studies.py: full)
name: aces_2d
kind: pairs
description: >
  ACES building (UT Austin), SICK scans of 180 beams over 180 deg: every second reference relation
  with t2 - t1 <= 5 s (348 pairs), the scan at t2 registered onto the scan at t1 from guesses around
  the reference relation at three perturbation levels (Pomerleau et al. 2013: fixed magnitudes,
  random directions). No voxel filter (the scans keep their beam order). Peer libraries register the
  scans lifted to z = 0; their estimate is projected back to SE(2).
seed: 2009
samples: 3
threads: 1
levels:
  easy: {translation: 0.1, rotation_deg: 2.0}
  medium: {translation: 0.3, rotation_deg: 10.0}
  hard: {translation: 0.6, rotation_deg: 20.0}
success: {t_ok: 0.1, r_ok: 1.0}

datasets:
  - name: aces
    kind: relations
    log: ../data/carmen-2d/aces.clf.bz2
    relations: ../data/carmen-2d/aces.relations
    max_dt: 5.0
    max_range: 50.0
    every: 2
    init: truth
    diagnostics: {config: scan2d_robust}

methods:
  # --- ours: the 2D variants with their recommended settings, and the 2D presets
  - {name: ours-p2line, variant: point_to_line}
  - {name: ours-p2line-projective, variant: point_to_line, options: {correspondence: projective}}
  - {name: ours-p2point, variant: point_to_point}
  - {name: ours-gicp, variant: gicp}
  - {name: ours-lesson, config: lesson_2d}
  - {name: ours-coarse-to-fine, config: scan2d_coarse_to_fine}
  - {name: ours-trimmed, config: trimmed_partial_overlap}
  # --- baselines on the scans lifted to z = 0 (small_gicp's PLANE_ICP is left out: its own normals
  #     of a planar scan point along z and it stays at the initial guess)
  - name: kiss-icp
    baseline: kiss_icp
    options: {max_range: 50.0, threshold: perturbation}   # map voxels 0.5 m: KISS-ICP's max_range / 100
  - {name: open3d-p2plane, baseline: open3d_point_to_plane, options: {max_correspondence_distance: 0.5}}
  - {name: open3d-gicp, baseline: open3d_gicp, options: {max_correspondence_distance: 0.5}}
  - name: small-gicp
    baseline: small_gicp
    options: {registration_type: GICP, max_correspondence_distance: 0.5, downsampling_resolution: 0.01}
