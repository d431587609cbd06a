# The recommended 2D laser configuration (measured on the ACES relations, see README):
# point-to-line on kd-tree matches, Cauchy IRLS with a MAD-estimated scale, 0.5 m gate.
variant: point_to_line
correspondence: kdtree
max_correspondence_distance: 0.5
kernel: cauchy
kernel_scale_min: 0.005
normals: auto
max_iterations: 50
