# Point-to-plane for 3D LiDAR scans with moving objects / partial overlap: the voxel pyramid of
# point_to_plane.yaml plus light trimming (keep the 95 % closest pairs) and a Cauchy kernel. Heavier
# trimming (85 %) dropped the few along-street constraints (poles, car faces) of a simulated street
# canyon and left it degenerate along the street (flagged, 0.97 m off); 95 % keeps them.
variant: point_to_plane
voxel_size: [1.0, 0.5, 0.25]
max_correspondence_distance: 1.0
trim_ratio: 0.95
kernel: cauchy
