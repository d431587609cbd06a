# 3D pairs with ground truth x (our presets on every backend + peer libraries) x 3 perturbation levels.
# Run: registration study studies/pairs_3d.yaml [--limit 1]   (CI: limit 1; scripts/run_studies.py: full)
name: pairs_3d
kind: pairs
description: >
  The bundled 3D pairs with ground truth: a 64-beam LiDAR pair (street scale, 0.25 m voxels) and
  three Stanford-bunny pairs (object scale, 5 mm voxels: bun0->bun4 of PCL, bun045->bun000 and
  bun090->bun045 of the Stanford scans), each from initial guesses around the ground truth at three
  perturbation levels (Pomerleau et al. 2013: fixed magnitudes, random directions). Our presets
  run on our loop (native) and on the Open3D and small_gicp backends; the baselines call KISS-ICP,
  Open3D and small_gicp directly on the same preprocessed clouds. The lidar pair's reference pose is
  itself an estimate (it and fast_gicp_relative.txt differ by 0.02 m / 0.5 deg), hence the loose
  street-scale thresholds.
seed: 2013
samples: 16
threads: 1
levels:
  easy: {translation: 0.1, rotation_deg: 2.0}
  medium: {translation: 0.5, rotation_deg: 10.0}
  hard: {translation: 1.0, rotation_deg: 20.0}
success: {t_ok: 0.2, r_ok: 2.0}

x-bunny: &bunny
  voxel_size: 0.005
  levels:
    easy: {translation: 0.005, rotation_deg: 2.0}
    medium: {translation: 0.02, rotation_deg: 10.0}
    hard: {translation: 0.04, rotation_deg: 20.0}
  success: {t_ok: 0.005, r_ok: 2.0}
  diagnostics: {variant: point_to_plane, max_correspondence_distance: 0.01, kernel: none}

datasets:
  - name: lidar-pair
    kind: pair
    source: ../data/lidar-pair/source.ply
    target: ../data/lidar-pair/target.ply
    truth: ../data/lidar-pair/T_target_source.txt
    voxel_size: 0.25
    diagnostics: {variant: point_to_plane, max_correspondence_distance: 1.0, kernel: none}
  - name: bunny-pcl
    kind: pair
    source: ../data/bunny-pcl/bun0.pcd
    target: ../data/bunny-pcl/bun4.pcd
    truth: [[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0], [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]]
    <<: *bunny
  - name: bunny-045-000
    kind: bunny_conf
    conf: ../data/bunny-scans/bun.conf
    source: ../data/bunny-scans/bun045.ply.xz
    target: ../data/bunny-scans/bun000.ply.xz
    <<: *bunny
  - name: bunny-090-045
    kind: bunny_conf
    conf: ../data/bunny-scans/bun.conf
    source: ../data/bunny-scans/bun090.ply.xz
    target: ../data/bunny-scans/bun045.ply.xz
    <<: *bunny

# object-scale replacements of the street-scale presets (lengths scaled with the scene)
x-bunny-p2plane: &bunny_p2plane {voxel_size: [0.03, 0.015, 0.005], max_correspondence_distance: 0.01,
                                  kernel: huber, kernel_scale_min: 0.0002, max_iterations: 100}
x-bunny-p2plane-plain: &bunny_p2plane_plain {voxel_size: [0.03, 0.015, 0.005], max_correspondence_distance: 0.01,
                                              kernel: none, max_iterations: 100}
x-bunny-gicp: &bunny_gicp {voxel_size: [0.03, 0.015, 0.005], max_correspondence_distance: 0.01,
                            max_iterations: 100}

methods:
  # --- ours: three presets x three backends
  - {name: ours-p2plane, config: point_to_plane, by_dataset: {"bunny*": {options: *bunny_p2plane}}}
  - {name: ours-p2plane-o3d, config: point_to_plane, backend: open3d,
     by_dataset: {"bunny*": {options: *bunny_p2plane}}}
  # small_gicp has no robust kernels and neither library trims: the backends run the plain variants
  - {name: ours-p2plane-sg, config: point_to_plane, backend: small_gicp, options: {kernel: none},
     by_dataset: {"bunny*": {options: *bunny_p2plane_plain}}}
  - {name: ours-robust, config: point_to_plane_robust, by_dataset: {"bunny*": {config: partial_overlap_3d}}}
  - {name: ours-gicp, config: gicp, by_dataset: {"bunny*": {options: *bunny_gicp}}}
  - {name: ours-gicp-o3d, config: gicp, backend: open3d, by_dataset: {"bunny*": {options: *bunny_gicp}}}
  - {name: ours-gicp-sg, config: gicp, backend: small_gicp, by_dataset: {"bunny*": {options: *bunny_gicp}}}
  # --- baselines, called directly
  - name: kiss-icp
    baseline: kiss_icp
    options: {threshold: perturbation}          # KISS-ICP defaults: max_range 100 m, 1 m map voxels
    by_dataset:
      "bunny*": {options: {max_range: 0.3, voxel_size: 0.005, initial_threshold: 0.02, min_motion_th: 0.001}}
  - name: open3d-p2plane
    baseline: open3d_point_to_plane
    options: {max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {"bunny*": {options: {max_correspondence_distance: 0.01}}}
  - name: open3d-gicp
    baseline: open3d_gicp
    options: {max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {"bunny*": {options: {max_correspondence_distance: 0.01}}}
  - name: small-gicp
    baseline: small_gicp
    options: {registration_type: GICP, max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {"bunny*": {options: {max_correspondence_distance: 0.01}}}
  - name: small-gicp-plane
    baseline: small_gicp
    options: {registration_type: PLANE_ICP, max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {"bunny*": {options: {max_correspondence_distance: 0.01}}}
