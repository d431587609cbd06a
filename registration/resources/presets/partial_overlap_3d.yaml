# Object-scale 3D scans with partial overlap and a large initial error (measured on the Stanford
# bunny scans, ~0.15 m objects, 34-56 degrees apart, 60-90 % overlap, from the identity):
# point-to-plane on a voxel pyramid (3 cm -> 1.5 cm -> 5 mm; the gate grows with the voxel size,
# 6 cm -> 3 cm -> 1 cm), trimming to the 70 % closest pairs and a Cauchy kernel with a MAD scale.
# For room- or street-scale clouds scale every length by the scene size (see lidar_robust.yaml).
# Object scans (a turntable scanner) are not in their scanner's frame: the free-space check has no
# sensor origin to look from and is skipped; the other verification signals run.
variant: point_to_plane
voxel_size: [0.03, 0.015, 0.005]
max_correspondence_distance: 0.01
trim_ratio: 0.7
kernel: cauchy
kernel_scale_min: 0.0002
max_iterations: 100
verify: {sensor_origin: none}
