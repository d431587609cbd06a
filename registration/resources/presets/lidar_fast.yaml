# A fast GICP configuration: small_gicp's GICP (multi-threaded C++) on a two-level
# voxel pyramid (1 m, then 0.5 m; gates 2 m and 1 m). Our diagnostics are still computed at the
# final pose. On the lidar pair from 12 guesses perturbed by up to 0.5 m / 10 deg: worst case
# 1.0 cm / 0.23 deg (the 0.25 m pyramid of gicp.yaml: 0.4 cm / 0.11 deg, slower).
variant: gicp
backend: small_gicp
voxel_size: [1.0, 0.5]
max_correspondence_distance: 1.0
