# Generalized-ICP (Segal et al. 2009) for 3D LiDAR scans, coarse to fine over 1 m, 0.5 m, 0.25 m.
variant: gicp
voxel_size: [1.0, 0.5, 0.25]
max_correspondence_distance: 1.0
normal_k: 10
