# Point-to-plane for 3D LiDAR scans with moving objects / partial overlap: the voxel pyramid of
# point_to_plane.yaml plus trimming (keep the 85 % closest pairs) and a Cauchy kernel.
variant: point_to_plane
voxel_size: [1.0, 0.5, 0.25]
max_correspondence_distance: 1.0
trim_ratio: 0.85
kernel: cauchy
