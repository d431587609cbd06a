# The fastest GICP-class configuration: small_gicp's voxelised GICP (VGICP, Koide et al. 2021)
# against a Gaussian voxel map of 4 finest voxels, on the scene-derived pyramid whose finest level
# keeps about 10,000 points. Our diagnostics come from small_gicp's own final Gauss-Newton system.
variant: gicp
backend: small_gicp
voxel_points: 10000
vgicp_resolution: auto
