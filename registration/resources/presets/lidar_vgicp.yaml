# The fastest GICP-class configuration: small_gicp's voxelised GICP (VGICP, Koide et al. 2021)
# against a Gaussian voxel map of 1 m cells, on a two-level voxel pyramid (1 m, then 0.25 m;
# gates 4 m and 1 m). Our diagnostics come from small_gicp's own final Gauss-Newton system.
# On the lidar pair from 12 guesses perturbed by up to 0.5 m / 10 deg: worst case 2.2 cm / 0.21 deg,
# all converged. A single 0.25 m level fails there from the larger guesses (worst 2.9 deg), and
# 0.5 m voxel maps are less robust (1.2 deg); see README "Speed" for its time against the peers.
variant: gicp
backend: small_gicp
voxel_size: [1.0, 0.25]
vgicp_resolution: 1.0
max_correspondence_distance: 1.0
