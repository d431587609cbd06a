# Global alignment in 3D: the bundled LiDAR pair and the Stanford bunny scans with no usable guess.
# Run: registration study global_3d [--limit 2]   (CI: a reduced run; scripts/run_studies.py: full)
name: global_3d
kind: pairs
description: >
  Global alignment with no initial guess: the 64-beam LiDAR pair with its source turned by any
  rotation about the vertical and moved up to 4 m, and every neighbour pair of the Stanford bunny
  scans (bun000 / bun045 / bun090 both ways, PCL's bun0 -> bun4) as scanned (their frames 34-45 deg
  apart) and with the source turned by a uniformly random rotation. The perturbation moves the
  source cloud (apply_to: source): a global method ignores the guess. Ours: FPFH features with
  maximum-clique + GNC-TLS (tls) or Open3D's RANSAC on the same matches, each refined by our ICP
  and verified; peers: Open3D FPFH + RANSAC, Open3D FGR and KISS-Matcher, each refined by Open3D's
  point-to-plane ICP; and our local ICP from the guess, to show the basin. Right within 0.1 m / 1 deg
  (bunny: 2 mm / 1 deg).
seed: 1212
samples: 8
threads: 1
success: {t_ok: 0.1, r_ok: 1.0}
levels:
  as-scanned: {translation: 0.0, rotation_deg: 0.0}

x-bunny: &bunny
  kind: bunny_conf
  conf: ../data/bunny-scans/bun.conf
  init: identity
  voxel_size: 0.002
  levels:
    as-scanned: {translation: 0.0, rotation_deg: 0.0, samples: 1}
    any-rotation: {translation: 0.0, rotation_deg: 180.0, spread: uniform, apply_to: source}
  success: {t_ok: 0.002, r_ok: 1.0}
  diagnostics: {variant: point_to_plane, max_correspondence_distance: 0.01, kernel: none,
                verify: {sensor_origin: none}}

datasets:
  - name: lidar-pair
    kind: pair
    source: ../data/lidar-pair/source.ply
    target: ../data/lidar-pair/target.ply
    truth: ../data/lidar-pair/T_target_source.txt
    init: identity
    voxel_size: 0.25
    levels:
      yaw-4m: {translation: 4.0, rotation_deg: 180.0, spread: uniform, axis: vertical, apply_to: source}
    diagnostics: {variant: point_to_plane, max_correspondence_distance: 1.0, kernel: none,
                  verify: {sensor_origin: none}}
  - {name: bunny.045-000, source: ../data/bunny-scans/bun045.ply.xz, target: ../data/bunny-scans/bun000.ply.xz, <<: *bunny}
  - {name: bunny.000-045, source: ../data/bunny-scans/bun000.ply.xz, target: ../data/bunny-scans/bun045.ply.xz, <<: *bunny}
  - {name: bunny.090-045, source: ../data/bunny-scans/bun090.ply.xz, target: ../data/bunny-scans/bun045.ply.xz, <<: *bunny}
  - {name: bunny.045-090, source: ../data/bunny-scans/bun045.ply.xz, target: ../data/bunny-scans/bun090.ply.xz, <<: *bunny}
  - name: bunny.pcl
    kind: pair
    source: ../data/bunny-pcl/bun0.pcd
    target: ../data/bunny-pcl/bun4.pcd
    truth: [[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0], [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]]
    init: identity
    levels:
      as-scanned: {translation: 0.0, rotation_deg: 0.0, samples: 1}
      any-rotation: {translation: 0.0, rotation_deg: 180.0, spread: uniform, apply_to: source}
    # PCL's reference pose (34.38 deg about +y) is good to about a degree: every method ends 0.9-1.1 deg from it
    success: {t_ok: 0.002, r_ok: 2.0}
    diagnostics: {variant: point_to_plane, max_correspondence_distance: 0.01, kernel: none,
                  verify: {sensor_origin: none}}

# object scale: the refinement's lengths scaled with the scene (as in pairs_3d / verification)
x-bunny-refine: &bunny_refine {voxel_size: [0.01, 0.005, 0.002], max_correspondence_distance: 0.01,
                                kernel: huber, kernel_scale_min: 0.0002, max_iterations: 100,
                                verify: {sensor_origin: none}}
# PCL's bun0 / bun4 are already thinned to about 5 mm spacing: no finer voxel than that
x-pcl-refine: &pcl_refine {voxel_size: [0.01, 0.005]}
x-bunny-o3d: &bunny_o3d {max_correspondence_distance: 0.005, max_iterations: 50}

methods:
  - {name: ours-tls, config: point_to_plane, init: global, options: {verify: {sensor_origin: none}},
     by_dataset: {"bunny*": {options: *bunny_refine}, "bunny.pcl": {options: *pcl_refine}}}
  - {name: ours-ransac, config: point_to_plane, init: global,
     options: {global_alignment: {method: ransac}, verify: {sensor_origin: none}},
     by_dataset: {"bunny*": {options: *bunny_refine}, "bunny.pcl": {options: *pcl_refine}}}
  - {name: ours-local, config: point_to_plane, options: {verify: {sensor_origin: none}},
     by_dataset: {"bunny*": {options: *bunny_refine}, "bunny.pcl": {options: *pcl_refine}}}
  - name: open3d-ransac
    baseline: open3d_ransac
    options: {max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {"bunny*": {options: *bunny_o3d}}
  - name: open3d-fgr
    baseline: open3d_fgr
    options: {max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {"bunny*": {options: *bunny_o3d}}
  - name: kiss-matcher
    baseline: kiss_matcher
    options: {max_correspondence_distance: 1.0, max_iterations: 50}
    by_dataset: {"bunny*": {options: *bunny_o3d}}
