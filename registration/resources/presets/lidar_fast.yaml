# A fast GICP configuration: small_gicp's GICP (multi-threaded C++), with the finest level of the
# scene-derived pyramid kept to about 10,000 points instead of every point (speed over the last
# millimetres). Our diagnostics are still computed at the final pose.
variant: gicp
backend: small_gicp
voxel_points: 10000
