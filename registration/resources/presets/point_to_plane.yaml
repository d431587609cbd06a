# Point-to-plane for 3D LiDAR scans, coarse to fine over 1 m, 0.5 m and 0.25 m voxels (the gate
# grows with the voxel size: 4 m, 2 m, 1 m). Huber IRLS with a MAD scale.
variant: point_to_plane
voxel_size: [1.0, 0.5, 0.25]
max_correspondence_distance: 1.0
kernel: huber
